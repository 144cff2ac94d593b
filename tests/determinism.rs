//! The same scene gives bit-identical predictions however it is run: again,
//! in a new session, in a session sized for more agents, after other scenes,
//! in a batch with any companions, mapped or in-memory weights, built through
//! the API or parsed from JSON, into a buffer holding anything.
//! (Agent order is not in the list: the person encodings depend on it by design.)

mod common;

use common::*;
use transmotion::{json, Cue, LoadMode, Model, Scene};

fn model(name: &str, mode: LoadMode) -> Model {
    Model::load_with(
        fixtures_dir().join(format!("{name}.weights.safetensors")),
        mode,
    )
    .unwrap()
}

/// A scene of `n` agents with every cue of the model, some values missing, `seed` varying it.
fn scene(model: &Model, n: usize, seed: u32) -> Scene {
    let c = model.config();
    let mut s = Scene::for_config(c);
    let f = |a: usize, t: usize, k: usize| {
        let h = (a as u32 * 7919 + t as u32 * 104_729 + k as u32 * 31 + seed * 65_537) % 1000;
        h as f64 / 250.0 - 2.0
    };
    for a in 0..n {
        s.add_agent(&format!("a{a}"));
        for t in 0..c.t_obs {
            if a > 0 && t + 1 < c.t_obs && (a + t) % 5 == 0 {
                continue; // missing frame
            }
            s.set_position(a, t, [a as f64 + 0.4 * t as f64 + f(a, t, 0), f(a, t, 1)])
                .unwrap();
            for &cue in &c.cues {
                if cue == Cue::Trajectory {
                    continue;
                }
                let joints = if cue.is_pose() { c.joints } else { 1 };
                for j in 0..joints {
                    if (a + t + j) % 7 == 3 {
                        continue; // missing box / joint
                    }
                    let v: Vec<f64> = (0..cue.channels())
                        .map(|ch| f(a, t, 2 + j * 4 + ch))
                        .collect();
                    s.set(cue, a, t, j, &v).unwrap();
                }
            }
        }
    }
    s
}

fn bits(out: &[[f64; 2]]) -> Vec<u64> {
    out.iter().flatten().map(|v| v.to_bits()).collect()
}

fn predict(model: &Model, max_agents: usize, s: &Scene) -> Vec<u64> {
    let mut out = vec![[0f64; 2]; model.config().t_pred];
    model
        .session(max_agents)
        .unwrap()
        .predict(s, &mut out)
        .unwrap();
    bits(&out)
}

const MODELS: [&str; 4] = ["jrdb-tiny", "jta-tiny", "traj-tiny", "jrdb-full"];

#[test]
fn repeated_runs_sessions_and_workspace_sizes_agree() {
    for name in MODELS {
        let m = model(name, LoadMode::Map);
        let t_pred = m.config().t_pred;
        let s = scene(&m, 5, 1);
        let reference = predict(&m, 5, &s);
        let mut session = m.session(5).unwrap();
        let mut out = vec![[f64::NAN; 2]; t_pred];
        for _ in 0..3 {
            session.predict(&s, &mut out).unwrap();
            assert_eq!(bits(&out), reference, "{name}: same session again");
        }
        assert_eq!(predict(&m, 5, &s), reference, "{name}: new session");
        assert_eq!(predict(&m, 64, &s), reference, "{name}: larger workspace");
        // Other scenes (larger and smaller) in between leave nothing behind.
        let big = scene(&m, 9, 2);
        let small = scene(&m, 1, 3);
        let mut session = m.session(9).unwrap();
        session.predict(&big, &mut out).unwrap();
        session.predict(&s, &mut out).unwrap();
        assert_eq!(bits(&out), reference, "{name}: after a larger scene");
        session.predict(&small, &mut out).unwrap();
        out.fill([f64::INFINITY; 2]);
        session.predict(&s, &mut out).unwrap();
        assert_eq!(bits(&out), reference, "{name}: after a smaller scene");
    }
}

#[test]
fn batch_company_does_not_change_a_result() {
    for name in MODELS {
        let m = model(name, LoadMode::Map);
        let t_pred = m.config().t_pred;
        let s = scene(&m, 4, 7);
        let reference = predict(&m, 8, &s);
        let companions = [scene(&m, 1, 8), scene(&m, 8, 9), scene(&m, 3, 10)];
        let batches: Vec<Vec<Scene>> = vec![
            vec![s.clone()],
            vec![companions[0].clone(), s.clone()],
            vec![s.clone(), companions[1].clone(), companions[2].clone()],
            vec![
                companions[1].clone(),
                s.clone(),
                s.clone(),
                companions[0].clone(),
            ],
        ];
        let mut session = m.session(8).unwrap();
        for batch in &batches {
            let mut out = vec![[0f64; 2]; batch.len() * t_pred];
            session.predict_batch(batch, &mut out).unwrap();
            for (k, member) in batch.iter().enumerate() {
                let got = bits(&out[k * t_pred..(k + 1) * t_pred]);
                let alone = predict(&m, 8, member);
                assert_eq!(
                    got, alone,
                    "{name}: batch member {k} differs from running alone"
                );
            }
            let k = batch.iter().position(|b| b.agents() == 4).unwrap();
            assert_eq!(bits(&out[k * t_pred..(k + 1) * t_pred]), reference);
        }
    }
}

#[test]
fn predict_all_rows_equal_each_agent_as_primary() {
    for name in MODELS {
        let m = model(name, LoadMode::Map);
        let t_pred = m.config().t_pred;
        let s = scene(&m, 4, 11);
        let mut session = m.session(4).unwrap();
        let mut all = vec![[0f64; 2]; 4 * t_pred];
        session.predict_all(&s, &mut all).unwrap();
        for agent in 0..4 {
            if !s.has_last_position(agent) {
                continue;
            }
            let mut one = vec![[0f64; 2]; t_pred];
            session.predict_agent(&s, agent, &mut one).unwrap();
            assert_eq!(bits(&all[agent * t_pred..(agent + 1) * t_pred]), bits(&one));
            let mut primary = s.clone();
            primary.set_primary(agent).unwrap();
            assert_eq!(
                predict(&m, 4, &primary),
                bits(&one),
                "{name}: set_primary({agent})"
            );
        }
    }
}

#[test]
fn load_modes_and_input_paths_agree() {
    // A JSON scene, and the same float64 values set through the API.
    let text = r#"{"agents": [
        {"id": "a", "trajectory": [[0.1, 0.2], [0.5, 0.25], null, [1.3, 0.35], [1.7, 0.4], [2.1, 0.45], [2.5, 0.5], [2.9, 0.55], [3.3, 0.6]]},
        {"id": "b", "trajectory": [[5.0, 1.0], [4.6, 1.1], [4.2, 1.2], [3.8, 1.3], [3.4, 1.4], [3.0, 1.5], [2.6, 1.6], [2.2, 1.7], [1.8, 1.8]]}
    ], "primary": 1}"#;
    let literals: serde_json::Value = serde_json::from_str(text).unwrap();
    for name in MODELS {
        let mapped = model(name, LoadMode::Map);
        let memory = model(name, LoadMode::Memory);
        let s = scene(&mapped, 3, 12);
        assert_eq!(predict(&mapped, 3, &s), predict(&memory, 3, &s), "{name}");

        let c = mapped.config();
        if c.t_obs != 9 {
            continue;
        }
        let mut parsed = Scene::for_config(c);
        json::parse_scene(text, c, &mut parsed).unwrap();
        let mut built = Scene::for_config(c);
        for a in 0..2 {
            built.add_agent(["a", "b"][a]);
            for t in 0..9 {
                let p = &literals["agents"][a]["trajectory"][t];
                if !p.is_null() {
                    let xy = [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()];
                    built.set_position(a, t, xy).unwrap();
                }
            }
        }
        built.set_primary(1).unwrap();
        let reference = predict(&mapped, 2, &built);
        assert_eq!(
            predict(&mapped, 2, &parsed),
            reference,
            "{name}: JSON vs API"
        );
        // A used scene cleared and refilled by the parser predicts the same.
        let mut reused = scene(&mapped, 6, 13);
        json::parse_scene(text, c, &mut reused).unwrap();
        assert_eq!(
            predict(&mapped, 2, &reused),
            reference,
            "{name}: refilled scene"
        );
    }
}
