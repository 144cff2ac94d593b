//! The same scene gives bit-identical predictions however it is run: again,
//! in a new session, in a session sized for more agents, after other scenes,
//! in a batch with any companions, mapped or in-memory weights, built through
//! the API or parsed from JSON, into a buffer holding anything. A recording
//! fed through the tracker gives bit-identical scenes and predictions fed
//! twice, into two trackers, with 1 or 2 session threads.
//! (Agent order is not in the list: the person encodings depend on it by design.)

mod common;

use common::*;
use transmotion::{
    json, Cue, LoadMode, Model, Neighbours, Observation, Scene, Session, Tracker, TrackerCapacity,
};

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

// ---------------------------------------------------------------- the tracker

/// A recording: per frame its time and each track's id and position (a
/// model with visual cues also gets a 3D box, a 2D box and a 3D pose made
/// from them, see `replay`).
type Recording = Vec<(f64, Vec<(u64, [f64; 2])>)>;

/// The first `max_frames` frames of an ETH-UCY file, the i-th distinct frame
/// id at `i·dt` (as `transmotion stream` feeds a `.txt`); None where the data
/// is not there.
fn eth_ucy(file: &str, dt: f64, max_frames: usize) -> Option<Recording> {
    let root = std::env::var_os("TRANSMOTION_ETH_UCY").map_or_else(
        || root().join("../shared/data/eth-ucy"),
        std::path::PathBuf::from,
    );
    let text = std::fs::read_to_string(root.join(file)).ok()?;
    let mut frames: Recording = Vec::new();
    let mut last = f64::NAN;
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect();
        if v[0] != last {
            if frames.len() == max_frames {
                break;
            }
            frames.push((frames.len() as f64 * dt, Vec::new()));
            last = v[0];
        }
        frames
            .last_mut()
            .unwrap()
            .1
            .push((v[1] as u64, [v[2], v[3]]));
    }
    Some(frames)
}

/// What one replay gives: every filled scene (`Debug`, exact for f64) and
/// every prediction's bits, in order.
#[derive(PartialEq)]
struct Replay {
    scenes: Vec<String>,
    predictions: Vec<u64>,
}

/// Feeds `frames` to `tracker`, fills a scene for every track of each frame
/// and predicts them all in one `predict_batch` (every `predict_every`-th frame).
fn replay(
    frames: &Recording,
    tracker: &mut Tracker,
    session: &mut Session,
    neighbours: Neighbours,
    predict_every: usize,
) -> Replay {
    let c = session.model().config().clone();
    let joints = c.joints;
    let cued = c.cues.len() > 1;
    let mut scenes: Vec<Scene> = (0..tracker.capacity().tracks)
        .map(|_| tracker.scene())
        .collect();
    let mut out = vec![[0f64; 2]; scenes.len() * c.t_pred];
    let mut r = Replay {
        scenes: Vec::new(),
        predictions: Vec::new(),
    };
    let poses: Vec<Vec<Option<[f64; 3]>>> = frames
        .iter()
        .map(|(t, _)| {
            (0..joints)
                .map(|j| (j % 5 != 1).then_some([j as f64 * 0.1, t.sin(), 1.0]))
                .collect()
        })
        .collect();
    for (f, (t, tracks)) in frames.iter().enumerate() {
        let obs: Vec<Observation> = tracks
            .iter()
            .map(|&(id, xy)| {
                let o = Observation::new(id, xy);
                if !cued {
                    return o;
                }
                o.with_box_3d([1.7, 0.5, 0.3, xy[0] * 0.1])
                    .with_box_2d([100.0 + xy[0], 50.0 + xy[1], 40.0, 90.0])
                    .with_pose_3d(&poses[f])
            })
            .collect();
        tracker.observe(*t, &obs).unwrap();
        let n = tracker.frame_tracks().len();
        for (k, &id) in tracker.frame_tracks().iter().enumerate() {
            tracker
                .fill_scene_with(id, neighbours, &mut scenes[k])
                .unwrap();
            r.scenes.push(format!("{:?}", scenes[k]));
        }
        if f % predict_every == 0 {
            session.predict_batch(&scenes[..n], &mut out).unwrap();
            r.predictions.extend(bits(&out[..n * c.t_pred]));
        }
    }
    r
}

/// The replay of `frames` again after `clear`, into a second tracker, and
/// with a 2-thread session, against the first (1 thread).
fn check_replays(what: &str, m: &Model, frames: &Recording, tracks: usize, predict_every: usize) {
    let c = m.config();
    let capacity = TrackerCapacity::at_rate(c, tracks, 3);
    let max_agents = tracks.min(c.person_rows);
    let all = Neighbours::ALL;
    let capped = Neighbours {
        nearest: Some(max_agents.min(5) - 1),
        radius: Some(6.0),
    };
    let mut a = Tracker::new(c, capacity).unwrap();
    let mut one = m.session_with_threads(max_agents, 1).unwrap();
    let mut two = m.session_with_threads(max_agents, 2).unwrap();
    let first = replay(frames, &mut a, &mut one, all, predict_every);
    let predicted = first.predictions.len() / (2 * c.t_pred);
    eprintln!(
        "{what}: {} scenes, {predicted} predicted",
        first.scenes.len()
    );
    assert!(predicted > 100, "{what}: {predicted} predictions");
    a.clear();
    assert!(
        replay(frames, &mut a, &mut one, all, predict_every) == first,
        "{what}: fed twice"
    );
    let mut b = Tracker::new(c, capacity).unwrap();
    assert!(
        replay(frames, &mut b, &mut two, all, predict_every) == first,
        "{what}: a second tracker, 2 threads"
    );
    // the capped neighbours: the same across trackers and thread counts too
    a.clear();
    b.clear();
    let capped_first = replay(frames, &mut a, &mut one, capped, predict_every);
    assert!(
        capped_first.scenes != first.scenes,
        "{what}: the cap changed nothing"
    );
    assert!(
        replay(frames, &mut b, &mut two, capped, predict_every) == capped_first,
        "{what}: capped"
    );
}

#[test]
fn tracker_replays_of_a_recording_are_bit_identical() {
    let m = Model::load(root().join("weights/eth-ucy-hotel.safetensors")).unwrap();
    match eth_ucy("hotel/test/biwi_hotel.txt", m.config().dt, 200) {
        Some(frames) => check_replays("biwi_hotel", &m, &frames, 64, 1),
        None => eprintln!("skipped biwi_hotel: ../shared/data/eth-ucy is not there"),
    }
    // Always: a synthetic feed with every cue, at irregular times about
    // twice per step (interpolated frames), tracks coming and going.
    let m = model("jta-tiny", LoadMode::Map);
    let dt = m.config().dt;
    let frames: Recording = (0..120)
        .map(|f| {
            let t = f as f64 * dt / 2.0 + 0.1 * dt * (f as f64).sin();
            let tracks = (0..8u64)
                .filter(|k| !(f / 15 + *k as usize).is_multiple_of(4))
                .map(|k| {
                    let s = t + k as f64;
                    (100 + 7 * k, [s.cos() * 3.0 + k as f64, s * 0.5])
                })
                .collect();
            (t, tracks)
        })
        .collect();
    check_replays("synthetic jta", &m, &frames, 8, 3);
}
