//! The command line on bad inputs: every failure is exactly one line on
//! stderr (`transmotion: error: ...`) naming the file and the problem, a
//! non-zero exit, nothing on stdout and no `--output` file; a `.jsonl` keeps
//! the good lines' results and names the bad line.

use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::{run, tmp};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures")
}

fn weights(name: &str) -> String {
    fixtures()
        .join(format!("{name}.weights.safetensors"))
        .to_str()
        .unwrap()
        .to_string()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A walking scene for the 9-frame models; `box_2d` when `boxes`.
fn scene(agents: usize, boxes: bool) -> Value {
    let agents: Vec<Value> = (0..agents)
        .map(|a| {
            let traj: Vec<Value> = (0..9)
                .map(|t| json!([1.0 + 0.4 * t as f64, 2.0 * a as f64 - 0.1 * t as f64]))
                .collect();
            let mut v = json!({"id": format!("ped-{a}"), "trajectory": traj});
            if boxes {
                v["box_2d"] = json!((0..9)
                    .map(|t| json!([300.0 + 5.0 * t as f64, 200.0, 60.0, 150.0]))
                    .collect::<Vec<_>>());
            }
            v
        })
        .collect();
    json!({ "agents": agents })
}

/// Runs `predict` and checks the failure shape; returns the one stderr line.
#[track_caller]
fn predict_fails(weights: &str, input: &Path) -> String {
    let output = tmp("never-written.json");
    let _ = std::fs::remove_file(&output);
    let out = run(&[
        "predict",
        "--weights",
        weights,
        "--input",
        input.to_str().unwrap(),
        "--output",
        output.to_str().unwrap(),
    ]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        out.stdout.is_empty(),
        "stdout: {:?}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert_eq!(err.lines().count(), 1, "not one line: {err:?}");
    assert!(err.starts_with("transmotion: error: "), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!output.exists(), "--output written despite the error");
    err.trim_end().to_string()
}

#[test]
fn bad_weights_files_are_one_line_errors() {
    let input = tmp("ok.json");
    std::fs::write(&input, scene(2, true).to_string()).unwrap();
    let bad = |name: &str| {
        fixtures()
            .join(format!("bad/{name}.weights.safetensors"))
            .to_str()
            .unwrap()
            .to_string()
    };
    for (file, needle) in [
        (bad("empty"), "the file is empty (0 bytes)"),
        (bad("truncated"), "truncated or padded file"),
        (bad("header_only"), "data section holds 0 bytes"),
        (
            bad("f16_tensor"),
            "tensor `fc_out_traj.weight` has dtype F16, expected F32",
        ),
        (
            bad("missing_tensor"),
            "tensor `global_former.layers.1.linear2.weight` is missing",
        ),
        (
            bad("misshaped_tensor"),
            "tensor `fc_in_2dbb.weight` has shape [8, 3], expected [8, 4]",
        ),
        (
            bad("format_version_2"),
            "format version 2 is newer than this engine supports (1)",
        ),
        (bad("no_metadata"), "__metadata__"),
        ("/nonexistent/w.safetensors".to_string(), "No such file"),
        (
            std::env::temp_dir().to_str().unwrap().to_string(),
            "is a directory",
        ),
        ("/dev/null".to_string(), "not a regular file"),
    ] {
        let line = predict_fails(&file, &input);
        assert!(line.contains(&file), "{line}");
        assert!(line.contains(needle), "`{needle}` not in: {line}");
    }
    // inspect refuses the same way.
    let out = run(&["inspect", "--weights", &bad("truncated")]);
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(stderr(&out).lines().count(), 1);
}

#[test]
fn bad_scenes_are_one_line_errors_naming_the_place() {
    let mut too_many = scene(65, false);
    too_many["primary"] = json!(0);
    let mut dup = scene(2, false);
    dup["agents"][1]["id"] = json!("ped-0");
    let mut primary = scene(2, false);
    primary["primary"] = json!(2);
    let mut missing_last = scene(2, false);
    missing_last["agents"][0]["trajectory"][8] = Value::Null;
    let mut pose = scene(1, false);
    pose["agents"][0]["pose_3d"] = json!([]);
    let mut wrong_values = scene(1, true);
    wrong_values["agents"][0]["box_2d"][4] = json!([1, 2, 3]);
    let mut non_numeric = scene(1, false);
    non_numeric["agents"][0]["trajectory"][3][0] = json!("1.2");
    let base = scene(1, false).to_string();
    let cases: Vec<(String, &str)> = vec![
        ("not json".into(), "invalid scene: not valid JSON"),
        (String::new(), "invalid scene: not valid JSON"),
        (base.replacen("1.4", "NaN", 1), "not valid JSON"),
        (base.replacen("1.4", "1e400", 1), "not valid JSON"),
        (
            base.replacen("1.4", "1e39", 1),
            "agents[0].trajectory[1]: value 1e39 overflows float32",
        ),
        (r#"{"agents": []}"#.into(), "agents: the list is empty"),
        (
            too_many.to_string(),
            "scene has 65 agents, more than the 64 rows of the model's person table allows",
        ),
        (dup.to_string(), "agents[1].id: duplicate id `ped-0`"),
        (
            primary.to_string(),
            "primary: 2 is out of range for a scene of 2 agents",
        ),
        (
            missing_last.to_string(),
            "agents[0].trajectory[8]: the primary agent's last observed position is missing",
        ),
        (
            pose.to_string(),
            "agents[0].pose_3d: the model (jrdb preset) has no pose_3d cue",
        ),
        (
            wrong_values.to_string(),
            "agents[0].box_2d[4]: expected 4 values, found 3",
        ),
        (
            non_numeric.to_string(),
            "agents[0].trajectory[3]: expected a number, found \"1.2\"",
        ),
    ];
    let input = tmp("bad-scene.json");
    for (text, needle) in &cases {
        std::fs::write(&input, text).unwrap();
        let line = predict_fails(&weights("jrdb-tiny"), &input);
        assert!(line.contains(input.to_str().unwrap()), "{line}");
        assert!(line.contains(needle), "`{needle}` not in: {line}");
    }
    // A pose with the wrong joint count, for the model with poses.
    let mut v = scene(1, false);
    v["agents"][0]["pose_3d"] = json!(vec![vec![[0.0, 0.0, 0.0]; 21]; 9]);
    std::fs::write(&input, v.to_string()).unwrap();
    let line = predict_fails(&weights("jta-tiny"), &input);
    assert!(
        line.contains("agents[0].pose_3d[0]: expected 22 joints, found 21"),
        "{line}"
    );
}

#[test]
fn bad_input_files_are_one_line_errors() {
    let invalid_utf8 = tmp("latin1.json");
    std::fs::write(&invalid_utf8, b"{\"agents\": [{\"id\": \"caf\xe9\"}]}").unwrap();
    let line = predict_fails(&weights("jrdb-tiny"), &invalid_utf8);
    assert!(
        line.contains("cannot read") && line.contains("UTF-8"),
        "{line}"
    );
    let line = predict_fails(&weights("jrdb-tiny"), Path::new("/nonexistent/scene.json"));
    assert!(
        line.contains("cannot read /nonexistent/scene.json"),
        "{line}"
    );
    let line = predict_fails(&weights("jrdb-tiny"), &std::env::temp_dir());
    assert!(line.contains("cannot read"), "{line}");
}

#[test]
fn huge_inputs_give_finite_numbers_or_a_clear_error() {
    let input = tmp("huge.json");
    for magnitude in ["1e30", "3.4e38", "-3.4e38"] {
        let mut v = scene(3, true);
        v["agents"][1]["trajectory"][0] =
            serde_json::from_str(&format!("[{magnitude}, {magnitude}]")).unwrap();
        v["agents"][2]["box_2d"][8] =
            serde_json::from_str(&format!("[{magnitude}, 0, 0, {magnitude}]")).unwrap();
        std::fs::write(&input, v.to_string()).unwrap();
        let out = run(&[
            "predict",
            "--weights",
            &weights("jrdb-tiny"),
            "--input",
            input.to_str().unwrap(),
            "--all",
        ]);
        if out.status.success() {
            let text = String::from_utf8_lossy(&out.stdout);
            let parsed: Value = serde_json::from_str(&text).expect("finite numbers are valid JSON");
            for p in parsed["predictions"].as_array().unwrap() {
                for xy in p["trajectory"].as_array().unwrap() {
                    assert!(
                        xy[0].as_f64().unwrap().is_finite() && xy[1].as_f64().unwrap().is_finite()
                    );
                }
            }
        } else {
            let err = stderr(&out);
            assert_eq!(err.lines().count(), 1, "{err}");
            assert!(err.contains("is not finite"), "{err}");
            assert!(out.stdout.is_empty());
        }
    }
}

#[test]
fn jsonl_keeps_good_lines_and_names_the_bad_one() {
    let weights = weights("jrdb-tiny");
    let good = [scene(1, true), scene(3, false), scene(2, true)];
    // Each good scene alone, for comparison.
    let alone: Vec<Value> = good
        .iter()
        .map(|s| {
            let input = tmp("alone.json");
            std::fs::write(&input, s.to_string()).unwrap();
            let out = run(&[
                "predict",
                "--weights",
                &weights,
                "--input",
                input.to_str().unwrap(),
            ]);
            assert!(out.status.success(), "{}", stderr(&out));
            serde_json::from_slice(&out.stdout).unwrap()
        })
        .collect();
    let mut bad = scene(2, false);
    bad["agents"][1]["trajectory"] = json!([[1.0, 2.0]]);
    // CRLF line ends and a blank line: line numbers count every physical line.
    let text = format!(
        "{}\r\n\r\n{}\r\n{}\r\n{}\r\n",
        good[0], good[1], bad, good[2]
    );
    let input = tmp("scenes.jsonl");
    std::fs::write(&input, text).unwrap();
    let output = tmp("scenes.out.jsonl");
    let _ = std::fs::remove_file(&output);
    let out = run(&[
        "predict",
        "--weights",
        &weights,
        "--input",
        input.to_str().unwrap(),
        "--output",
        output.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("line 4: invalid scene: agents[1].trajectory: expected 9 frames"),
        "{err}"
    );
    let written = std::fs::read_to_string(&output).expect("the good lines' results are kept");
    let rows: Vec<Value> = written
        .lines()
        .filter(|l| !l.is_empty())
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 4, "{written}");
    assert_eq!(rows[0], alone[0]);
    assert_eq!(rows[1], alone[1]);
    assert_eq!(rows[2]["line"], 4);
    assert!(rows[2]["error"]
        .as_str()
        .unwrap()
        .contains("expected 9 frames"));
    assert_eq!(rows[3], alone[2]);
}

#[test]
fn two_runs_print_identical_bytes() {
    let input = tmp("twice.json");
    std::fs::write(&input, scene(4, true).to_string()).unwrap();
    let args = [
        "predict",
        "--weights",
        &weights("jrdb-tiny"),
        "--input",
        input.to_str().unwrap(),
        "--all",
    ];
    let (a, b) = (run(&args), run(&args));
    assert!(a.status.success() && b.status.success());
    assert_eq!(a.stdout, b.stdout);
}

/// `--output` naming something that is not a regular file (here a FIFO, as
/// `/dev/null` or a pipe would be) is written in place: never replaced by a
/// renamed temporary file (which, run as root on `/dev/null`, turned the
/// device into a regular file). Skipped where `mkfifo` is missing.
#[test]
fn output_to_a_fifo_writes_through_it() {
    use std::os::unix::fs::FileTypeExt;
    let fifo = tmp("out.fifo");
    let _ = std::fs::remove_file(&fifo);
    let made = Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success());
    if !made {
        eprintln!("mkfifo unavailable: skipped");
        return;
    }
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::read_to_string(&fifo).unwrap())
    };
    let input = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/eth-354-ped-126.json");
    let w = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/eth-ucy-eth.safetensors");
    let out = run(&[
        "predict",
        "--weights",
        w.to_str().unwrap(),
        "--input",
        input.to_str().unwrap(),
        "--output",
        fifo.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    // Checked before joining: a reader of a replaced FIFO never returns.
    let kind = std::fs::symlink_metadata(&fifo).unwrap().file_type();
    assert!(kind.is_fifo(), "the FIFO was replaced: {kind:?}");
    let text = reader.join().unwrap();
    assert!(text.contains("\"predictions\""), "{text}");
    std::fs::remove_file(&fifo).unwrap();
}
