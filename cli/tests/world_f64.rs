//! `transmotion predict` at map scale: a real scene moved by (5e5, 5e6) m in
//! its JSON file predicts, as printed, the unmoved prediction plus the shift
//! to within 1e-5 m (the writer prints float64, shortest round trip, as JSON
//! numbers), every agent with a last position as the primary (one scene per
//! line of a .jsonl).

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::tmp;

const SHIFT: [f64; 2] = [5e5, 5e6];
const TOLERANCE: f64 = 1e-5;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// One scene per primary (every agent whose last position is given), each
/// position moved by `shift`, as JSONL.
fn scenes_jsonl(scene: &Value, shift: [f64; 2]) -> String {
    let mut scene = scene.clone();
    for agent in scene["agents"].as_array_mut().unwrap() {
        for p in agent["trajectory"].as_array_mut().unwrap() {
            if let Some(xy) = p.as_array_mut() {
                for (v, s) in xy.iter_mut().zip(shift) {
                    *v = Value::from(v.as_f64().unwrap() + s);
                }
            }
        }
    }
    let agents = scene["agents"].as_array().unwrap().clone();
    let mut out = String::new();
    for (a, agent) in agents.iter().enumerate() {
        if agent["trajectory"]
            .as_array()
            .unwrap()
            .last()
            .unwrap()
            .is_null()
        {
            continue;
        }
        scene["primary"] = Value::from(a);
        out.push_str(&scene.to_string());
        out.push('\n');
    }
    out
}

/// Every printed coordinate of `transmotion predict` on the JSONL `text`.
fn predict(weights: &Path, name: &str, text: &str) -> Vec<f64> {
    let input = tmp(name);
    std::fs::write(&input, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_transmotion"))
        .arg("predict")
        .arg("--weights")
        .arg(weights)
        .arg("--input")
        .arg(&input)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    let mut values = Vec::new();
    for line in stdout.lines() {
        let v: Value = serde_json::from_str(line).expect("each line is JSON");
        for p in v["predictions"].as_array().unwrap() {
            for xy in p["trajectory"].as_array().unwrap() {
                values.extend(xy.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()));
            }
        }
    }
    values
}

#[test]
fn predict_on_a_map_scale_scene_prints_the_shifted_prediction() {
    for (weights, scene_file) in [
        (
            "weights/eth-ucy-eth.safetensors",
            "examples/eth-354-ped-126.json",
        ),
        (
            "weights/eth-ucy-zara1.safetensors",
            "examples/zara1-36-ped-8.json",
        ),
    ] {
        let weights = root().join(weights);
        let text = std::fs::read_to_string(root().join(scene_file)).unwrap();
        let scene: Value = serde_json::from_str(&text).unwrap();
        let stem = Path::new(scene_file).file_stem().unwrap().to_str().unwrap();
        let base = predict(
            &weights,
            &format!("{stem}.jsonl"),
            &scenes_jsonl(&scene, [0.0; 2]),
        );
        let far = predict(
            &weights,
            &format!("{stem}-far.jsonl"),
            &scenes_jsonl(&scene, SHIFT),
        );
        assert_eq!(base.len(), far.len());
        assert!(
            base.len() >= 2 * 12 * 2,
            "{scene_file}: {} values",
            base.len()
        );
        let error = |got: &[f64]| {
            got.iter()
                .zip(&base)
                .enumerate()
                .map(|(i, (g, b))| (g - (b + SHIFT[i % 2])).abs())
                .fold(0.0, f64::max)
        };
        let worst = error(&far);
        // What a float32 writer would have printed.
        let rounded: Vec<f64> = far.iter().map(|&v| v as f32 as f64).collect();
        let worst_f32 = error(&rounded);
        println!(
            "{scene_file}: transmotion predict, {} primaries shifted by {SHIFT:?} m: largest error \
             {worst:.3e} m ({worst_f32:.3e} m with the output rounded to float32)",
            base.len() / 24
        );
        assert!(worst <= TOLERANCE, "{scene_file}: {worst:e} m");
        assert!(worst_f32 > TOLERANCE, "{scene_file}: {worst_f32:e} m");
    }
}
