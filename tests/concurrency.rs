//! One `Model` shared by several threads, one `Session` each, many
//! predictions in parallel for a bounded time: every result must be
//! bit-identical to the single-threaded one.

mod common;

use common::*;
use std::time::{Duration, Instant};
use transmotion::{Cue, Model, Scene};

fn assert_send_sync<T: Send + Sync>() {}

fn scene(model: &Model, n: usize, seed: usize) -> Scene {
    let c = model.config();
    let mut s = Scene::for_config(c);
    for a in 0..n {
        s.add_agent(&format!("a{a}"));
        for t in 0..c.t_obs {
            if a > 0 && t + 1 < c.t_obs && (a + t + seed).is_multiple_of(4) {
                continue;
            }
            let x = a as f64 * 0.8 + 0.35 * t as f64 + seed as f64 * 0.01;
            s.set_position(a, t, [x, 0.3 * a as f64 - 0.05 * t as f64])
                .unwrap();
            for &cue in &c.cues {
                if cue == Cue::Trajectory {
                    continue;
                }
                let joints = if cue.is_pose() { c.joints } else { 1 };
                for j in 0..joints {
                    let v = [x + 0.01 * j as f64, 1.0 + seed as f64 * 0.1, 0.5, 0.2];
                    s.set(cue, a, t, j, &v[..cue.channels()]).unwrap();
                }
            }
        }
    }
    s
}

fn bits(out: &[[f64; 2]]) -> Vec<u64> {
    out.iter().flatten().map(|v| v.to_bits()).collect()
}

#[test]
fn one_model_many_threads_bit_identical() {
    assert_send_sync::<Model>();
    const THREADS: usize = 4;
    const BUDGET: Duration = Duration::from_millis(1000);
    const MAX_ROUNDS: usize = 200;
    for name in ["jrdb-tiny", "jta-tiny", "jrdb-full"] {
        let model =
            Model::load(fixtures_dir().join(format!("{name}.weights.safetensors"))).unwrap();
        let t_pred = model.config().t_pred;
        let scenes: Vec<Scene> = [1, 2, 3, 5]
            .iter()
            .enumerate()
            .map(|(k, &n)| scene(&model, n, k))
            .collect();
        let max_n = scenes.iter().map(Scene::agents).max().unwrap();
        // Single-threaded references: primary, every agent, and the batch.
        let mut session = model.session(max_n).unwrap();
        let primary: Vec<Vec<u64>> = scenes
            .iter()
            .map(|s| {
                let mut out = vec![[0f64; 2]; t_pred];
                session.predict(s, &mut out).unwrap();
                bits(&out)
            })
            .collect();
        let all: Vec<Vec<u64>> = scenes
            .iter()
            .map(|s| {
                let mut out = vec![[0f64; 2]; s.agents() * t_pred];
                session.predict_all(s, &mut out).unwrap();
                bits(&out)
            })
            .collect();
        let batch: Vec<u64> = primary.concat();
        drop(session);

        let start = Instant::now();
        let rounds: Vec<usize> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..THREADS)
                .map(|thread| {
                    let (model, scenes, primary, all, batch) =
                        (&model, &scenes, &primary, &all, &batch);
                    scope.spawn(move || {
                        let mut session = model.session(max_n).unwrap();
                        let mut out = vec![[0f64; 2]; max_n * t_pred];
                        let mut batch_out = vec![[0f64; 2]; scenes.len() * t_pred];
                        let mut rounds = 0;
                        while rounds < MAX_ROUNDS && (rounds == 0 || start.elapsed() < BUDGET) {
                            // Each thread walks the scenes in its own order.
                            for k in 0..scenes.len() {
                                let i = (k * (thread + 1) + rounds) % scenes.len();
                                let s = &scenes[i];
                                match (rounds + thread + k) % 3 {
                                    0 => {
                                        session.predict(s, &mut out[..t_pred]).unwrap();
                                        assert_eq!(
                                            bits(&out[..t_pred]),
                                            primary[i],
                                            "{name}: thread {thread} scene {i}"
                                        );
                                    }
                                    1 => {
                                        let n = s.agents() * t_pred;
                                        session.predict_all(s, &mut out[..n]).unwrap();
                                        assert_eq!(
                                            bits(&out[..n]),
                                            all[i],
                                            "{name}: thread {thread} all {i}"
                                        );
                                    }
                                    _ => {
                                        session.predict_batch(scenes, &mut batch_out).unwrap();
                                        assert_eq!(
                                            &bits(&batch_out),
                                            batch,
                                            "{name}: thread {thread} batch"
                                        );
                                    }
                                }
                            }
                            rounds += 1;
                        }
                        rounds
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert!(rounds.iter().all(|&r| r >= 1), "{rounds:?}");
        println!(
            "{name}: {THREADS} threads, rounds {rounds:?} in {:?}",
            start.elapsed()
        );
    }
}

/// Models loaded and dropped on several threads at once while others predict.
#[test]
fn concurrent_loads_and_drops() {
    let path = fixtures_dir().join("jrdb-tiny.weights.safetensors");
    let reference = {
        let m = Model::load(&path).unwrap();
        let mut out = vec![[0f64; 2]; m.config().t_pred];
        m.session(3)
            .unwrap()
            .predict(&scene(&m, 3, 0), &mut out)
            .unwrap();
        bits(&out)
    };
    std::thread::scope(|scope| {
        for thread in 0..4 {
            let (path, reference) = (&path, &reference);
            scope.spawn(move || {
                for i in 0..25 {
                    let mode = if (i + thread) % 2 == 0 {
                        transmotion::LoadMode::Map
                    } else {
                        transmotion::LoadMode::Memory
                    };
                    let m = Model::load_with(path, mode).unwrap();
                    let mut out = vec![[0f64; 2]; m.config().t_pred];
                    m.session(3)
                        .unwrap()
                        .predict(&scene(&m, 3, 0), &mut out)
                        .unwrap();
                    assert_eq!(&bits(&out), reference);
                }
            });
        }
    });
}
