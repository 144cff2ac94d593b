//! The all-agent job (`Session::predict_batch`, `predict_all`): every scene
//! of a batch runs in one batched forward, and each result must be bit for
//! bit the one the scene gets alone, on 1 and 2 threads, on real dense
//! ETH-UCY frames (uncapped and capped at 16 neighbours, many groups of
//! scenes), with scenes larger than a group, and with visual cues.

mod common;

use common::*;
use std::collections::BTreeMap;
use transmotion::{Model, Scene};
use transmotion_cli::eth_ucy::{load_keyed, NeighbourCaps};

fn bits(out: &[[f64; 2]]) -> Vec<u64> {
    out.iter().flatten().map(|v| v.to_bits()).collect()
}

/// Each scene alone through `predict`, then all through `predict_batch`:
/// the same bits, scene by scene.
fn check_batch(model: &Model, scenes: &[Scene], label: &str) {
    let t_pred = model.config().t_pred;
    let max_n = scenes.iter().map(Scene::agents).max().unwrap();
    // Sessions sized for exactly these scenes, and for many more agents
    // (buffers sized for long sequences serve these shorter ones).
    let large = model.config().person_rows.min(400).max(max_n);
    for (max_agents, threads) in [(max_n, 1), (max_n, 2), (large, 2)] {
        let mut session = model.session_with_threads(max_agents, threads).unwrap();
        let mut batch = vec![[f64::NAN; 2]; scenes.len() * t_pred];
        session.predict_batch(scenes, &mut batch).unwrap();
        for (i, scene) in scenes.iter().enumerate() {
            let mut alone = vec![[f64::NAN; 2]; t_pred];
            session.predict(scene, &mut alone).unwrap();
            assert_eq!(
                bits(&batch[i * t_pred..(i + 1) * t_pred]),
                bits(&alone),
                "{label}, {threads} threads, session of {max_agents}: scene {i} of {} ({} agents) differs from alone",
                scenes.len(),
                scene.agents()
            );
        }
    }
}

/// The scenes of the frame of `file` with the most primaries (eval's samples).
fn densest_frame(model: &Model, file: &str, caps: NeighbourCaps) -> Vec<Scene> {
    let c = model.config();
    let path = root().join("../shared/data/eth-ucy").join(file);
    let samples = load_keyed(&path, c.t_obs, c.t_pred, c.person_rows, caps).unwrap();
    let mut frames: BTreeMap<u64, Vec<Scene>> = BTreeMap::new();
    for (key, sample) in &samples {
        let mut scene = Scene::for_config(c);
        sample.fill_scene(&mut scene).unwrap();
        frames.entry(key.frame as u64).or_default().push(scene);
    }
    frames.into_values().max_by_key(Vec::len).unwrap()
}

#[test]
fn densest_univ_frame_batched_has_the_bits_of_each_scene_alone() {
    let model = Model::load(root().join("weights/eth-ucy-univ.safetensors")).unwrap();
    for (caps, label) in [
        (NeighbourCaps::default(), "uncapped"),
        (
            NeighbourCaps {
                nearest: Some(16),
                radius: None,
            },
            "16 nearest",
        ),
    ] {
        let scenes = densest_frame(&model, "univ/test/students001.txt", caps);
        let agents: usize = scenes.iter().map(Scene::agents).sum();
        // Many groups of scenes, so the batch crosses group boundaries.
        assert!(
            scenes.len() >= 40 && agents > 4 * 64,
            "{label}: {} scenes, {agents} agents",
            scenes.len()
        );
        check_batch(&model, &scenes, &format!("students001 {label}"));
    }
}

/// A line of `n` walkers, some frames missing.
fn walkers(model: &Model, n: usize, seed: usize) -> Scene {
    let c = model.config();
    let mut s = Scene::for_config(c);
    for a in 0..n {
        s.add_agent(&format!("w{a}"));
        for t in 0..c.t_obs {
            if a > 0 && t + 1 < c.t_obs && (a * 7 + t + seed).is_multiple_of(5) {
                continue;
            }
            let x = (a % 17) as f64 * 0.9 + 0.4 * t as f64 + seed as f64 * 0.1;
            let y = (a / 17) as f64 * 1.1 - 0.03 * t as f64;
            s.set_position(a, t, [x, y]).unwrap();
        }
    }
    s
}

#[test]
fn a_scene_larger_than_a_group_and_small_ones_batched() {
    // 300 agents alone exceed the 64-agent groups: a group of its own,
    // between groups of small scenes.
    let model = Model::load(root().join("weights/eth-ucy-univ.safetensors")).unwrap();
    let scenes: Vec<Scene> = [3, 300, 1, 40, 300, 7]
        .iter()
        .enumerate()
        .map(|(k, &n)| walkers(&model, n, k))
        .collect();
    check_batch(&model, &scenes, "large and small scenes");
}

#[test]
fn predict_all_has_the_bits_of_each_agent_alone() {
    for name in ["jrdb-full", "jta-tiny"] {
        let model =
            Model::load(fixtures_dir().join(format!("{name}.weights.safetensors"))).unwrap();
        let t_pred = model.config().t_pred;
        let n = 9.min(model.config().person_rows);
        let scene = walkers(&model, n, 1);
        for threads in [1, 2] {
            let mut session = model.session_with_threads(n, threads).unwrap();
            let mut all = vec![[f64::NAN; 2]; n * t_pred];
            session.predict_all(&scene, &mut all).unwrap();
            for a in 0..n {
                let mut alone = vec![[f64::NAN; 2]; t_pred];
                session.predict_agent(&scene, a, &mut alone).unwrap();
                assert_eq!(
                    bits(&all[a * t_pred..(a + 1) * t_pred]),
                    bits(&alone),
                    "{name}, {threads} threads: agent {a}"
                );
            }
        }
    }
}
