//! The `transmotion` command line as a user runs it: scene JSON in, world
//! trajectories out, and one clear stderr line plus a non-zero exit on errors.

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

/// A walking scene for a model with 9 observed frames and 2D boxes (jrdb).
fn jrdb_scene(agents: usize) -> Value {
    let agents: Vec<Value> = (0..agents)
        .map(|a| {
            let traj: Vec<Value> = (0..9)
                .map(|t| json!([1.0 + 0.4 * t as f64, 2.0 * a as f64 - 0.1 * t as f64]))
                .collect();
            let boxes: Vec<Value> = (0..9)
                .map(|t| json!([300.0 + 5.0 * t as f64, 200.0, 60.0, 150.0 + t as f64]))
                .collect();
            json!({"id": format!("ped-{a}"), "trajectory": traj, "box_2d": boxes})
        })
        .collect();
    json!({ "agents": agents })
}

fn predictions(out: &Output) -> Vec<(String, Vec<[f64; 2]>)> {
    let v: Value = serde_json::from_slice(&out.stdout).expect("stdout is JSON");
    v["predictions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let traj = p["trajectory"]
                .as_array()
                .unwrap()
                .iter()
                .map(|xy| [xy[0].as_f64().unwrap(), xy[1].as_f64().unwrap()])
                .collect();
            (p["id"].as_str().unwrap().to_string(), traj)
        })
        .collect()
}

#[test]
fn predict_writes_the_primary_and_all_agents() {
    let scene = tmp("scene.json");
    std::fs::write(&scene, jrdb_scene(3).to_string()).unwrap();
    let out = run(&[
        "predict",
        "--weights",
        &weights("jrdb-tiny"),
        "--input",
        scene.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let p = predictions(&out);
    assert_eq!(p.len(), 1);
    assert_eq!(p[0].0, "ped-0");
    assert_eq!(p[0].1.len(), 12);

    let out = run(&[
        "predict",
        "--weights",
        &weights("jrdb-tiny"),
        "--input",
        scene.to_str().unwrap(),
        "--all",
    ]);
    assert!(out.status.success());
    let all = predictions(&out);
    assert_eq!(
        all.iter().map(|p| p.0.as_str()).collect::<Vec<_>>(),
        ["ped-0", "ped-1", "ped-2"]
    );
    assert_eq!(
        all[0].1, p[0].1,
        "--all's primary row equals the plain prediction"
    );
}

#[test]
fn primary_choice_and_output_file() {
    let mut v = jrdb_scene(3);
    v["primary"] = json!(2);
    let scene = tmp("primary.json");
    std::fs::write(&scene, v.to_string()).unwrap();
    let output = tmp("primary.out.json");
    let out = run(&[
        "predict",
        "--weights",
        &weights("jrdb-tiny"),
        "--input",
        scene.to_str().unwrap(),
        "--output",
        output.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.stdout.is_empty());
    let written: Value = serde_json::from_str(&std::fs::read_to_string(&output).unwrap()).unwrap();
    assert_eq!(written["predictions"][0]["id"], "ped-2");
}

#[test]
fn jsonl_gives_one_line_per_scene_and_reports_the_bad_line() {
    let input = tmp("scenes.jsonl");
    let lines = [
        jrdb_scene(1).to_string(),
        "{not json".to_string(),
        jrdb_scene(4).to_string(),
    ];
    std::fs::write(&input, lines.join("\n")).unwrap();
    let out = run(&[
        "predict",
        "--weights",
        &weights("jrdb-tiny"),
        "--input",
        input.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(stderr.contains("line 2"), "{stderr}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let rows: Vec<Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 3);
    assert_eq!(rows[0]["predictions"].as_array().unwrap().len(), 1);
    assert_eq!(rows[1]["line"], 2);
    assert!(rows[1]["error"].is_string());
    assert_eq!(rows[2]["predictions"][0]["id"], "ped-0");
}

#[test]
fn errors_are_one_line_and_nonzero() {
    let bad = tmp("bad.json");
    let output = tmp("never.json");
    for (content, needle) in [
        ("not json", "not valid JSON"),
        (r#"{"agents": []}"#, "empty"),
        (
            r#"{"agents": [{"trajectory": [[1,2]]}]}"#,
            "expected 9 frames",
        ),
        (
            r#"{"agents": [{"trajectory": [[1,2],[1,2],[1,2],[1,2],[1,2],[1,2],[1,2],[1,2],[1e39,2]]}]}"#,
            "overflows float32",
        ),
        (
            r#"{"agents": [{"trajectory": [[1,2],[1,2],[1,2],[1,2],[1,2],[1,2],[1,2],[1,2],null]}]}"#,
            "last observed position",
        ),
        (
            r#"{"agents": [{"trajectory": [[1,2],[1,2],[1,2],[1,2],[1,2],[1,2],[1,2],[1,2],[1,2]], "pose_3d": []}]}"#,
            "no pose_3d cue",
        ),
    ] {
        std::fs::write(&bad, content).unwrap();
        let out = run(&[
            "predict",
            "--weights",
            &weights("jrdb-tiny"),
            "--input",
            bad.to_str().unwrap(),
            "--output",
            output.to_str().unwrap(),
        ]);
        assert!(!out.status.success(), "{content}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(stderr.trim().lines().count(), 1, "{content}: {stderr}");
        assert!(stderr.contains(needle), "{content}: {stderr}");
        assert!(
            !output.exists(),
            "{content}: output written despite the error"
        );
    }
    let out = run(&[
        "predict",
        "--weights",
        "/nonexistent.safetensors",
        "--input",
        bad.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent.safetensors"));
    let out = run(&["predict"]);
    assert_eq!(out.status.code(), Some(2));
    let out = run(&["frobnicate"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn missing_default_weights_is_a_clear_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_transmotion"))
        .args(["inspect"])
        .env("TRANSMOTION_WEIGHTS", "/nonexistent/default.safetensors")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("/nonexistent/default.safetensors"),
        "{stderr}"
    );
}

#[test]
fn inspect_and_bench() {
    let out = run(&["inspect", "--weights", &weights("jta-tiny")]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("preset            jta"), "{text}");
    assert!(
        text.contains("pose3d_encoder.learned_encoding.weight"),
        "{text}"
    );

    let out = run(&[
        "bench",
        "--weights",
        &weights("jrdb-tiny"),
        "--agents",
        "4",
        "--iters",
        "20",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let last = text.trim_end().lines().last().unwrap();
    let parts: Vec<&str> = last.split(' ').collect();
    assert_eq!(parts.len(), 2, "{last}");
    assert!(
        parts[0]
            .strip_prefix("median_us=")
            .unwrap()
            .parse::<f64>()
            .is_ok(),
        "{last}"
    );
    assert!(
        parts[1]
            .strip_prefix("p99_us=")
            .unwrap()
            .parse::<f64>()
            .is_ok(),
        "{last}"
    );

    let out = run(&[
        "bench",
        "--weights",
        &weights("jrdb-tiny"),
        "--agents",
        "2",
        "--cues",
        "traj,pose_3d",
    ]);
    assert!(!out.status.success());
}
