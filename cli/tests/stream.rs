//! `transmotion stream` (interfaces.md): on the Hotel fold's test file with
//! its shipped model, the last line's ade/fde/samples are `eval`'s digit for
//! digit (uncapped and `--neighbours 2`), a (frame, track)'s prediction is
//! `predict`'s on the scene eval builds for that window, and the same
//! recording as `.jsonl` gives the same predictions; hand-made JSONL at the
//! model rate and at twice it; bad lines are one error naming the line, a
//! non-zero exit and no output file.

use serde_json::Value;
use std::path::{Path, PathBuf};
use transmotion_cli::eth_ucy::{self, NeighbourCaps};

mod common;
use common::{run, tmp};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        out.status.success(),
        "transmotion {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn last_line(text: &str) -> &str {
    text.trim_end().lines().last().unwrap_or_default()
}

/// `ade=.. fde=.. samples=..` of a last line.
fn scores(line: &str) -> String {
    let at = line
        .find("ade=")
        .unwrap_or_else(|| panic!("no ade= in {line:?}"));
    line[at..].to_string()
}

/// The frame lines: (frame, [(id, trajectory)]).
fn frames(text: &str) -> Vec<(Value, Vec<(String, Value)>)> {
    let lines: Vec<&str> = text.trim_end().lines().collect();
    lines[..lines.len() - 1]
        .iter()
        .map(|l| {
            let v: Value = serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}"));
            assert!(v["us"].as_f64().unwrap() >= 0.0, "{l}");
            let preds = v["predictions"]
                .as_array()
                .unwrap()
                .iter()
                .map(|p| {
                    (
                        p["id"].as_str().unwrap().to_string(),
                        p["trajectory"].clone(),
                    )
                })
                .collect();
            (v["frame"].clone(), preds)
        })
        .collect()
}

/// `frames=<n> max_tracks=<n> median_us=<f> p99_us=<f> max_us=<f> ade=<f> fde=<f> samples=<n>`.
fn check_last_line(line: &str, frames: usize, max_tracks: usize) {
    let keys = [
        "frames",
        "max_tracks",
        "median_us",
        "p99_us",
        "max_us",
        "ade",
        "fde",
        "samples",
    ];
    let parts: Vec<&str> = line.split(' ').collect();
    assert_eq!(parts.len(), keys.len(), "{line:?}");
    for (p, k) in parts.iter().zip(keys) {
        let v = p
            .strip_prefix(&format!("{k}="))
            .unwrap_or_else(|| panic!("{k}= expected in {line:?}"));
        assert!(v.parse::<f64>().is_ok(), "{k} in {line:?}");
    }
    assert!(
        line.starts_with(&format!("frames={frames} max_tracks={max_tracks} ")),
        "{line}"
    );
}

fn hotel() -> Option<(PathBuf, PathBuf)> {
    let data = root().join("../shared/data/eth-ucy/hotel/test/biwi_hotel.txt");
    let weights = root().join("weights/eth-ucy-hotel.safetensors");
    if !data.is_file() || !weights.is_file() {
        eprintln!(
            "skipped: {} or {} is missing",
            data.display(),
            weights.display()
        );
        return None;
    }
    Some((data, weights))
}

/// A sample as scene JSON for `predict` (missing frames `null`).
fn scene_json(s: &eth_ucy::Sample, t_obs: usize) -> String {
    let agents: Vec<Value> = (0..s.agents)
        .map(|a| {
            let traj: Vec<Value> = (0..t_obs)
                .map(|t| {
                    if s.present[a * t_obs + t] {
                        let p = s.trajectory[a * t_obs + t];
                        serde_json::json!([p[0], p[1]])
                    } else {
                        Value::Null
                    }
                })
                .collect();
            serde_json::json!({ "id": format!("a{a}"), "trajectory": traj })
        })
        .collect();
    serde_json::json!({ "agents": agents }).to_string()
}

#[test]
fn hotel_matches_eval_and_predict() {
    let Some((data, weights)) = hotel() else {
        return;
    };
    let (d, w) = (data.to_str().unwrap(), weights.to_str().unwrap());
    for extra in [&[][..], &["--neighbours", "2"][..]] {
        let stream = ok(&[&["stream", "--weights", w, "--input", d][..], extra].concat());
        let eval = ok(&[&["eval", "--weights", w, "--data", d][..], extra].concat());
        let last = last_line(&stream);
        assert_eq!(scores(last), last_line(&eval), "{extra:?}: {last}");
        let lines = frames(&stream);
        check_last_line(
            last,
            lines.len(),
            lines.iter().map(|f| f.1.len()).max().unwrap(),
        );

        // Some of eval's samples, through `predict` on the scene eval builds.
        let caps = NeighbourCaps {
            nearest: extra.get(1).map(|k| k.parse().unwrap()),
            radius: None,
        };
        let samples = eth_ucy::load_keyed(&data, 8, 12, 1000, caps).unwrap();
        for i in [0, samples.len() / 3, samples.len() - 1] {
            let (key, sample) = &samples[i];
            let scene = tmp(&format!("scene-{i}.json"));
            std::fs::write(&scene, scene_json(sample, 8)).unwrap();
            let out = ok(&[
                "predict",
                "--weights",
                w,
                "--input",
                scene.to_str().unwrap(),
            ]);
            let predicted: Value = serde_json::from_str(&out).unwrap();
            let want = &predicted["predictions"][0]["trajectory"];
            let frame = lines
                .iter()
                .find(|f| f.0.as_f64() == Some(key.frame))
                .unwrap_or_else(|| panic!("no frame {}", key.frame));
            let got = frame
                .1
                .iter()
                .find(|p| p.0 == format!("{}", key.ped))
                .unwrap_or_else(|| panic!("no pedestrian {} in frame {}", key.ped, key.frame));
            assert_eq!(&got.1, want, "{extra:?} sample {i}: {key:?}");
        }

        // The same recording as FRAMES.jsonl at the model rate (0.4 s).
        if !extra.is_empty() {
            let text = std::fs::read_to_string(&data).unwrap();
            let mut by_frame: Vec<(f64, Vec<Value>)> = Vec::new();
            for row in text.lines().filter(|l| !l.trim().is_empty()) {
                let v: Vec<f64> = row.split_whitespace().map(|x| x.parse().unwrap()).collect();
                if by_frame.last().is_none_or(|f| f.0 != v[0]) {
                    by_frame.push((v[0], Vec::new()));
                }
                let id = format!("{}", v[1]);
                by_frame
                    .last_mut()
                    .unwrap()
                    .1
                    .push(serde_json::json!({"id": id, "xy": [v[2], v[3]]}));
            }
            let jsonl: String = by_frame
                .iter()
                .enumerate()
                .map(|(i, (_, tracks))| {
                    format!(
                        "{}\n",
                        serde_json::json!({"t": i as f64 * 0.4, "tracks": tracks})
                    )
                })
                .collect();
            let input = tmp("hotel.jsonl");
            std::fs::write(&input, jsonl).unwrap();
            let replay = ok(&[
                &["stream", "--weights", w, "--input", input.to_str().unwrap()][..],
                extra,
            ]
            .concat());
            let replay_lines = frames(&replay);
            assert_eq!(replay_lines.len(), lines.len());
            for (a, b) in replay_lines.iter().zip(&lines) {
                assert_eq!(a.1, b.1, "frame {}", b.0);
            }
            assert!(last_line(&replay).ends_with(" ade=nan fde=nan samples=0"));
        }
    }
}

/// Three walkers, 10 frames `step` s apart; "late" joins at frame 4.
fn walkers(step: f64) -> String {
    let mut text = String::new();
    for i in 0..10 {
        let t = 100.0 + i as f64 * step;
        let mut tracks = vec![
            serde_json::json!({"id": "17", "xy": [1.0 + 1.3 * t, 2.0]}),
            serde_json::json!({"id": "ped-b", "xy": [5.0, 3.0 - 1.1 * t], "box_2d": null}),
        ];
        if i >= 4 {
            tracks.push(serde_json::json!({"id": "late", "xy": [0.5 * t, 0.25 * t]}));
        }
        text.push_str(&serde_json::json!({"t": t, "tracks": tracks}).to_string());
        text.push('\n');
    }
    text
}

#[test]
fn jsonl_at_the_model_rate_and_twice_it() {
    for (name, step) in [("rate1.jsonl", 0.4), ("rate2.jsonl", 0.2)] {
        let input = tmp(name);
        std::fs::write(&input, walkers(step)).unwrap();
        let out = ok(&[
            "stream",
            "--input",
            input.to_str().unwrap(),
            "--threads",
            "2",
        ]);
        assert_eq!(out.lines().count(), 11, "{out}");
        let last = last_line(&out);
        check_last_line(last, 10, 3);
        assert!(last.ends_with(" ade=nan fde=nan samples=0"), "{last}");
        for (i, (frame, preds)) in frames(&out).iter().enumerate() {
            let t = 100.0 + i as f64 * step;
            assert_eq!(frame.as_f64(), Some(t));
            let ids: Vec<&str> = preds.iter().map(|p| p.0.as_str()).collect();
            let want: &[&str] = if i >= 4 {
                &["17", "late", "ped-b"]
            } else {
                &["17", "ped-b"]
            };
            assert_eq!(ids, want, "frame {i}");
            for (_, traj) in preds {
                let traj = traj.as_array().unwrap();
                assert_eq!(traj.len(), 12);
                assert!(traj.iter().all(|p| p[0].as_f64().unwrap().is_finite()));
            }
        }
        // --output: the same text, the last line also on stdout
        let file = tmp(&format!("{name}.out"));
        let shown = ok(&[
            "stream",
            "--input",
            input.to_str().unwrap(),
            "--output",
            file.to_str().unwrap(),
        ]);
        let written = std::fs::read_to_string(&file).unwrap();
        assert_eq!(written.lines().count(), 11);
        assert_eq!(shown.trim_end(), last_line(&written));
    }
}

#[test]
fn bad_lines_are_one_error_naming_the_line() {
    let good = [
        r#"{"t": 0.0, "tracks": [{"id": "1", "xy": [0, 0]}, {"id": "2", "xy": [1, 1]}]}"#,
        r#"{"t": 0.4, "tracks": [{"id": "1", "xy": [0.1, 0]}]}"#,
    ];
    let jsonl = [
        (
            "malformed JSON",
            r#"{"t": 0.8, "tracks": [{"id": "1", "xy": [0.2, 0]}"#,
        ),
        ("time going backwards", r#"{"t": 0.3, "tracks": []}"#),
        ("the same time", r#"{"t": 0.4, "tracks": []}"#),
        (
            "duplicate id",
            r#"{"t": 0.8, "tracks": [{"id": "2", "xy": [0, 0]}, {"id": "2", "xy": [1, 0]}]}"#,
        ),
        (
            "an infinite number",
            r#"{"t": 0.8, "tracks": [{"id": "1", "xy": [1e999, 0]}]}"#,
        ),
        (
            "beyond float32",
            r#"{"t": 0.8, "tracks": [{"id": "1", "xy": [1e300, 0]}]}"#,
        ),
        ("an infinite time", r#"{"t": 1e999, "tracks": []}"#),
        (
            "a numeric id",
            r#"{"t": 0.8, "tracks": [{"id": 1, "xy": [0, 0]}]}"#,
        ),
        (
            "a cue the model lacks",
            r#"{"t": 0.8, "tracks": [{"id": "1", "xy": [0, 0], "box_2d": [1, 2, 3, 4]}]}"#,
        ),
        ("an unknown key", r#"{"t": 0.8, "tracks": [], "extra": 1}"#),
    ];
    let txt = [
        (
            "frames going backwards",
            "1 1 0.0 0.0\n2 1 0.1 0.0\n1 2 0.2 0.0\n",
        ),
        (
            "duplicate pedestrian",
            "1 1 0.0 0.0\n2 1 0.1 0.0\n2 1 0.2 0.0\n",
        ),
        (
            "a non-finite number",
            "1 1 0.0 0.0\n2 1 0.1 0.0\n3 1 inf 0.0\n",
        ),
        ("not a row", "1 1 0.0 0.0\n2 1 0.1 0.0\n3 1 x\n"),
    ];
    let cases = jsonl
        .iter()
        .map(|(what, line)| {
            (
                *what,
                "bad.jsonl",
                format!("{}\n{}\n{line}\n{}\n", good[0], good[1], good[1]),
            )
        })
        .chain(
            txt.iter()
                .map(|(what, text)| (*what, "bad.txt", text.to_string())),
        );
    for (what, name, text) in cases {
        let input = tmp(name);
        std::fs::write(&input, text).unwrap();
        let output = tmp("never-written.jsonl");
        let _ = std::fs::remove_file(&output);
        let out = run(&[
            "stream",
            "--input",
            input.to_str().unwrap(),
            "--output",
            output.to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{what}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{what}: {stderr}");
        assert!(
            stderr.contains(&format!("{name}:3: ")),
            "{what}: the line is not named: {stderr}"
        );
        assert!(out.stdout.is_empty(), "{what}");
        assert!(!output.exists(), "{what}: the output was written");
    }
    // usage errors
    let out = run(&["stream", "--input", "x.csv"]);
    assert_eq!(out.status.code(), Some(2));
    let out = run(&["stream"]);
    assert_eq!(out.status.code(), Some(2));
}

/// A stream whose frames come microseconds apart would need a history of
/// thousands of observations per track; with a thousand tracks and every cue
/// of jta that is gigabytes. It is one clear error line, not an aborted
/// allocation (it once asked for 54 GB and the process died).
#[test]
fn a_stream_needing_a_huge_tracker_is_refused_cleanly() {
    let weights = root().join("tests/fixtures/jta-tiny.weights.safetensors");
    let mut text = String::new();
    let ids: Vec<String> = (0..1024)
        .map(|i| format!(r#"{{"id": "{i}", "xy": [{i}, 0]}}"#))
        .collect();
    text.push_str(&format!(r#"{{"t": 0.0, "tracks": [{}]}}"#, ids.join(", ")));
    text.push('\n');
    for k in 1..6000 {
        text.push_str(&format!(
            r#"{{"t": {}, "tracks": [{{"id": "0", "xy": [0, 0]}}]}}"#,
            k as f64 * 1e-4
        ));
        text.push('\n');
    }
    let input = tmp("huge.jsonl");
    std::fs::write(&input, text).unwrap();
    let out = run(&[
        "stream",
        "--weights",
        weights.to_str().unwrap(),
        "--input",
        input.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "refused");
    assert_eq!(
        out.status.code(),
        Some(1),
        "an error exit, not a crash: {stderr}"
    );
    assert_eq!(stderr.lines().count(), 1, "one line: {stderr}");
    assert!(
        stderr.contains("tracker capacity of 1024 tracks")
            && stderr.contains("more than the 4096 MiB"),
        "{stderr}"
    );
    assert!(out.stdout.is_empty(), "nothing written");
}
