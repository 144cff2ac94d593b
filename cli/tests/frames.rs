//! The bad-input table of `transmotion stream` (docs/reliability.md): every
//! bad JSONL line is refused by stream's parser (`transmotion_cli::frames`)
//! with its exact message naming `FILE:LINE`, and the CLI prints exactly
//! that message as its one stderr line (exit 1, nothing on stdout, no
//! output file); frames the parser takes but the tracker refuses (a time
//! beyond its range, more than 1024 live tracks) and bad `.txt` rows too.

use std::path::{Path, PathBuf};
use transmotion::{Config, Model};
use transmotion_cli::frames::read_jsonl;

mod common;
use common::{run, tmp};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn tiny(name: &str) -> PathBuf {
    root().join(format!("tests/fixtures/{name}.weights.safetensors"))
}

fn config(name: &str) -> Config {
    Model::load(tiny(name)).unwrap().config().clone()
}

/// `stream` on `text` (written to `name`) with the `model` fixture must fail
/// with exactly `transmotion: error: <path>:<message>` and nothing else.
fn stream_refuses(model: &str, name: &str, text: &str, message: &str) {
    let input = tmp(name);
    std::fs::write(&input, text).unwrap();
    let output = tmp("never-written.jsonl");
    let _ = std::fs::remove_file(&output);
    let out = run(&[
        "stream",
        "--weights",
        tiny(model).to_str().unwrap(),
        "--input",
        input.to_str().unwrap(),
        "--output",
        output.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        stderr,
        format!("transmotion: error: {}:{message}\n", input.display()),
        "{name}"
    );
    assert_eq!(out.status.code(), Some(1), "{name}");
    assert!(out.stdout.is_empty(), "{name}");
    assert!(!output.exists(), "{name}: the output was written");
}

const FIRST: &str = r#"{"t": 0.0, "tracks": [{"id": "1", "xy": [0, 0]}]}"#;

/// (the second line of a stream, the model, its error after `FILE:2: `).
const LINES: &[(&str, &str, &str)] = &[
    // not JSON
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0.2, 0]}"#,
        "jrdb-tiny",
        "malformed JSON at column 49: EOF while parsing a list",
    ),
    (
        "not json",
        "jrdb-tiny",
        "malformed JSON at column 2: expected ident",
    ),
    (
        r#"{"t": 0.4, "tracks": [], }"#,
        "jrdb-tiny",
        "malformed JSON at column 26: trailing comma",
    ),
    (
        r#"{"t": 1e999, "tracks": []}"#,
        "jrdb-tiny",
        "malformed JSON at column 11: number out of range",
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [1e999, 0]}]}"#,
        "jrdb-tiny",
        "malformed JSON at column 46: number out of range",
    ),
    // not a frame
    (
        "[1, 2]",
        "jrdb-tiny",
        r#"expected a frame object `{"t": ..., "tracks": [...]}`"#,
    ),
    (
        r#""frame""#,
        "jrdb-tiny",
        r#"expected a frame object `{"t": ..., "tracks": [...]}`"#,
    ),
    (
        r#"{"t": 0.4, "tracks": [], "extra": 1}"#,
        "jrdb-tiny",
        "unknown key `extra` (expected `t` and `tracks`)",
    ),
    // missing keys, `tracks` not a list
    (
        r#"{"tracks": []}"#,
        "jrdb-tiny",
        "missing `t` (the frame's time in seconds)",
    ),
    (
        r#"{"t": 0.4}"#,
        "jrdb-tiny",
        "missing `tracks` (a list of tracks)",
    ),
    (
        r#"{"t": 0.4, "tracks": {}}"#,
        "jrdb-tiny",
        "missing `tracks` (a list of tracks)",
    ),
    (
        r#"{"t": 0.4, "tracks": null}"#,
        "jrdb-tiny",
        "missing `tracks` (a list of tracks)",
    ),
    // the time
    (
        r#"{"t": "0.4", "tracks": []}"#,
        "jrdb-tiny",
        r#"`t`: expected a number, found "0.4""#,
    ),
    (
        r#"{"t": null, "tracks": []}"#,
        "jrdb-tiny",
        "`t`: expected a number, found null",
    ),
    (
        r#"{"t": 1e39, "tracks": []}"#,
        "jrdb-tiny",
        "`t`: 1e+39 is not a finite float32 number",
    ),
    (
        r#"{"t": 0.0, "tracks": []}"#,
        "jrdb-tiny",
        "time 0 s is not after the previous frame's 0 s (expected `t` strictly increasing)",
    ),
    (
        r#"{"t": -1, "tracks": []}"#,
        "jrdb-tiny",
        "time -1 s is not after the previous frame's 0 s (expected `t` strictly increasing)",
    ),
    // a track
    (
        r#"{"t": 0.4, "tracks": [5]}"#,
        "jrdb-tiny",
        "tracks[0]: expected a track object, found 5",
    ),
    (
        r#"{"t": 0.4, "tracks": [{"xy": [0, 0]}]}"#,
        "jrdb-tiny",
        "tracks[0]: missing `id` (a string)",
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": 1, "xy": [0, 0]}]}"#,
        "jrdb-tiny",
        "tracks[0]: `id` must be a string, found 1",
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": null, "xy": [0, 0]}]}"#,
        "jrdb-tiny",
        "tracks[0]: `id` must be a string, found null",
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0, 0]}, {"id": "1", "xy": [1, 0]}]}"#,
        "jrdb-tiny",
        r#"track id "1" appears more than once in the frame (expected each id at most once)"#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0, 0], "speed": 3}]}"#,
        "jrdb-tiny",
        r#"tracks[0]: track "1": `speed` is an unknown key (expected id, xy, box_3d, box_2d, pose_3d, pose_2d)"#,
    ),
    // its position
    (
        r#"{"t": 0.4, "tracks": [{"id": "1"}]}"#,
        "jrdb-tiny",
        r#"tracks[0]: track "1": `xy` is missing"#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": null}]}"#,
        "jrdb-tiny",
        r#"tracks[0]: track "1": `xy` expected a list of 2 numbers, found null"#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0]}]}"#,
        "jrdb-tiny",
        r#"tracks[0]: track "1": `xy` expected a list of 2 numbers, found [0]"#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0, 0, 0]}]}"#,
        "jrdb-tiny",
        r#"tracks[0]: track "1": `xy` expected a list of 2 numbers, found [0,0,0]"#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": ["0", 0]}]}"#,
        "jrdb-tiny",
        r#"tracks[0]: track "1": `xy` expected a number, found "0""#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0, true]}]}"#,
        "jrdb-tiny",
        r#"tracks[0]: track "1": `xy` expected a number, found true"#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [1e39, 0]}]}"#,
        "jrdb-tiny",
        r#"tracks[0]: track "1": `xy` 1e+39 is not a finite float32 number"#,
    ),
    // its cues
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0, 0], "box_3d": [1, 2, 3, 4]}]}"#,
        "jrdb-tiny",
        r#"tracks[0]: track "1": `box_3d` is a cue the model does not have"#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0, 0], "pose_3d": []}]}"#,
        "jrdb-tiny",
        r#"tracks[0]: track "1": `pose_3d` is a cue the model does not have"#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0, 0], "box_2d": [1, 2, 3]}]}"#,
        "jrdb-tiny",
        r#"tracks[0]: track "1": `box_2d` expected a list of 4 numbers, found [1,2,3]"#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0, 0], "box_2d": [1, 2, "3", 4]}]}"#,
        "jrdb-tiny",
        r#"tracks[0]: track "1": `box_2d` expected a number, found "3""#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0, 0], "box_2d": [1, 2, 1e39, 4]}]}"#,
        "jrdb-tiny",
        r#"tracks[0]: track "1": `box_2d` 1e+39 is not a finite float32 number"#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0, 0], "box_3d": [1, 2, 3, 1e39]}]}"#,
        "jta-tiny",
        r#"tracks[0]: track "1": `box_3d` 1e+39 is not a finite float32 number"#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0, 0], "pose_3d": 5}]}"#,
        "jta-tiny",
        r#"tracks[0]: track "1": `pose_3d` expected a list of 22 joints, found 5"#,
    ),
    (
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0, 0], "pose_3d": [null, null]}]}"#,
        "jta-tiny",
        r#"tracks[0]: track "1": `pose_3d` has 2 joints, the model has 22"#,
    ),
];

/// A pose of 22 joints: `first`, then 21 nulls.
fn pose(key: &str, first: &str) -> String {
    let nulls = vec!["null"; 21].join(", ");
    format!(r#"{{"t": 0.4, "tracks": [{{"id": "1", "xy": [0, 0], "{key}": [{first}, {nulls}]}}]}}"#)
}

fn all_lines() -> Vec<(String, &'static str, String)> {
    let mut lines: Vec<(String, &str, String)> = LINES
        .iter()
        .map(|&(l, m, e)| (l.to_string(), m, e.to_string()))
        .collect();
    for (line, error) in [
        (
            pose("pose_2d", "5"),
            "`pose_2d` joint 0: expected a list of 2 numbers, found 5",
        ),
        (
            pose("pose_2d", "[1, 2, 3]"),
            "`pose_2d` joint 0: expected a list of 2 numbers, found [1,2,3]",
        ),
        (
            pose("pose_3d", r#"[1, "2", 3]"#),
            r#"`pose_3d` joint 0: expected a number, found "2""#,
        ),
        (
            pose("pose_3d", "[1, 2, 1e39]"),
            "`pose_3d` joint 0: 1e+39 is not a finite float32 number",
        ),
    ] {
        lines.push((
            line,
            "jta-tiny",
            format!(r#"tracks[0]: track "1": {error}"#),
        ));
    }
    lines
}

#[test]
fn every_bad_jsonl_line_is_refused_with_its_exact_error() {
    let (jrdb, jta) = (config("jrdb-tiny"), config("jta-tiny"));
    let path = Path::new("bad.jsonl");
    for (line, model, error) in all_lines() {
        let c = if model == "jta-tiny" { &jta } else { &jrdb };
        // the bad line second, a good one after it
        let text = format!("{FIRST}\n{line}\n{FIRST}\n");
        let e = read_jsonl(path, &text, c).err();
        assert_eq!(e, Some(format!("bad.jsonl:2: {error}")), "{line}");
    }
    // The good lines parse, and values within float32 and absent / null cues are taken.
    for line in [
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [3.4e38, -3.4e38], "box_2d": null, "box_3d": null}]}"#,
        r#"{"t": 0.4, "tracks": []}"#,
    ] {
        let input = read_jsonl(path, &format!("{FIRST}\n{line}\n"), &jrdb).unwrap();
        assert_eq!(input.frames.len(), 2, "{line}");
    }
    // Blank lines are skipped but counted; CRLF is a line end.
    let e = read_jsonl(path, &format!("\r\n{FIRST}\r\n\r\n  \r\n[1]\r\n"), &jrdb).err();
    assert_eq!(
        e.as_deref(),
        Some(r#"bad.jsonl:5: expected a frame object `{"t": ..., "tracks": [...]}`"#)
    );
}

#[test]
fn stream_prints_the_parsers_error_and_nothing_else() {
    for (i, (line, model, error)) in all_lines().into_iter().enumerate() {
        let text = format!("{FIRST}\n{line}\n{FIRST}\n");
        stream_refuses(
            model,
            &format!("bad-{i}.jsonl"),
            &text,
            &format!("2: {error}"),
        );
    }
}

#[test]
fn stream_refuses_what_the_tracker_refuses_naming_the_line() {
    // A time the parser takes (a float32) but beyond the tracker's range.
    let limit = 1e11 * config("jrdb-tiny").dt;
    stream_refuses(
        "jrdb-tiny",
        "far.jsonl",
        &format!("{FIRST}\n{{\"t\": 1e12, \"tracks\": []}}\n"),
        &format!("2: frame time 1e12 s is beyond ±{limit:e} s, where float64 no longer resolves the model step"),
    );
    // More live tracks than stream's 1024.
    let many: Vec<String> = (0..1025)
        .map(|i| format!(r#"{{"id": "{i}", "xy": [{i}, 0]}}"#))
        .collect();
    stream_refuses(
        "jrdb-tiny",
        "many.jsonl",
        &format!("{{\"t\": 0.5, \"tracks\": [{}]}}\n", many.join(", ")),
        "1: the frame at 0.5 s would make 1025 live tracks, more than the tracker's capacity of 1024",
    );
    // ETH-UCY rows
    for (name, text, message) in [
        (
            "backwards.txt",
            "1 1 0.0 0.0\n2 1 0.1 0.0\n1 2 0.2 0.0\n",
            "3: frame 1 comes after frame 2 (time going backwards; expected frames in increasing order)",
        ),
        (
            "twice.txt",
            "1 1 0.0 0.0\n2 1 0.1 0.0\n2 1 0.2 0.0\n",
            "3: pedestrian 1 appears twice in frame 2 (expected each id at most once per frame)",
        ),
    ] {
        stream_refuses("traj-tiny", name, text, message);
    }
}
