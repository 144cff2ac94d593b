//! Nothing allocates once the tracker, its scene and the session exist:
//! `Tracker::observe` (accepted and refused frames), `fill_scene*` and
//! `Session::predict`, frame after frame, under a counting global allocator
//! (`tests/common/counting.rs`, in its own test binary: a global allocator is
//! per binary); and the whole replay loop with `predict_batch` once per frame.

mod common;

use common::counting::{self, allocations};
use common::*;
use transmotion::{
    Cue, Model, Neighbours, Observation, Scene, Tracker, TrackerCapacity, TrackerError,
};

#[global_allocator]
static GLOBAL: counting::Counting = counting::Counting;

/// Every cue, tracks coming and going (gone for 10 steps, back under the
/// same id), frames about twice per step at jittered times, capped and
/// uncapped neighbours, a refused frame now and then.
#[test]
fn tracking_filling_and_predicting_with_every_cue_do_not_allocate() {
    let model = Model::load(fixtures_dir().join("jta-tiny.weights.safetensors")).unwrap();
    let c = model.config();
    let (dt, joints) = (c.dt, c.joints);
    let ids: Vec<u64> = (0..12).map(|k| 1000 + 37 * k).collect();
    let frames = 160;
    // The inputs, made before counting: per frame, per track, its poses.
    let pose_3d: Vec<Vec<Option<[f64; 3]>>> = (0..frames * ids.len())
        .map(|i| {
            (0..joints)
                .map(|j| ((i + j) % 5 != 0).then_some([j as f64 * 0.1, i as f64 * 0.01, 1.0]))
                .collect()
        })
        .collect();
    let pose_2d: Vec<Vec<Option<[f64; 2]>>> = (0..frames * ids.len())
        .map(|i| {
            (0..joints)
                .map(|j| Some([300.0 + j as f64, i as f64]))
                .collect()
        })
        .collect();
    let feed: Vec<(f64, Vec<Observation>)> = (0..frames)
        .map(|f| {
            let t = f as f64 * dt / 2.0 + 0.1 * dt * (f as f64).sin();
            let obs = ids
                .iter()
                .enumerate()
                .filter(|&(k, _)| (f / 20 + k) % 3 != 0)
                .map(|(k, &id)| {
                    let i = f * ids.len() + k;
                    let s = t + k as f64;
                    let mut o = Observation::new(id, [s.cos() * 3.0 + k as f64, s * 0.5])
                        .with_box_3d([1.7, 0.5, 0.3, 0.1 * s])
                        .with_box_2d([100.0 + s, 50.0, 40.0, 90.0])
                        .with_pose_3d(&pose_3d[i]);
                    if f % 2 == 0 {
                        o = o.with_pose_2d(&pose_2d[i]);
                    }
                    o
                })
                .collect();
            (t, obs)
        })
        .collect();
    let duplicate = [
        Observation::new(5, [0.0, 0.0]),
        Observation::new(5, [1.0, 1.0]),
    ];

    let capacity = TrackerCapacity::at_rate(c, 16, 3);
    let mut tracker = Tracker::new(c, capacity).unwrap();
    let mut scene = tracker.scene();
    let mut session = model.session(capacity.tracks).unwrap();
    let mut future = vec![[0f64; 2]; c.t_pred];
    let (mut predicted, mut refused, mut most, mut cues) = (0, 0, 0, 0);
    let counted = allocations(|| {
        for (f, (t, obs)) in feed.iter().enumerate() {
            tracker.observe(*t, obs).unwrap();
            for (i, &id) in tracker.frame_tracks().iter().enumerate() {
                let neighbours = match i % 3 {
                    0 => Neighbours::ALL,
                    1 => Neighbours {
                        nearest: Some(3),
                        radius: None,
                    },
                    _ => Neighbours {
                        nearest: Some(5),
                        radius: Some(4.0),
                    },
                };
                tracker.fill_scene_with(id, neighbours, &mut scene).unwrap();
                most = most.max(scene.agents());
                cues = cues.max(scene.given_cues().count());
                session.predict(&scene, &mut future).unwrap();
                predicted += 1;
            }
            if f % 50 == 49 {
                let e = tracker.observe(*t + dt / 4.0, &duplicate);
                assert!(e == Err(TrackerError::DuplicateId { id: 5 }));
                let e = tracker.fill_scene(7, &mut scene);
                assert!(e == Err(TrackerError::UnknownTrack { id: 7 }));
                refused += 2;
            }
        }
    });
    assert_eq!(counted, 0, "allocations while tracking");
    assert!(
        predicted > 1000 && refused == 6 && most >= 8,
        "{predicted} {most}"
    );
    assert_eq!(cues, Cue::VISUAL.len(), "every cue reached a scene");
}

/// A real recording at the model rate with the shipped model.
#[test]
fn replaying_eth_ucy_hotel_does_not_allocate() {
    let file = std::env::var_os("TRANSMOTION_ETH_UCY")
        .map_or_else(
            || root().join("../shared/data/eth-ucy"),
            std::path::PathBuf::from,
        )
        .join("hotel/test/biwi_hotel.txt");
    let Ok(text) = std::fs::read_to_string(&file) else {
        eprintln!("skipped: {} is not there", file.display());
        return;
    };
    let model = Model::load(root().join("weights/eth-ucy-hotel.safetensors")).unwrap();
    let c = model.config();
    let mut frames: Vec<(f64, Vec<Observation>)> = Vec::new();
    let mut last = f64::NAN;
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect();
        if v[0] != last {
            frames.push((frames.len() as f64 * c.dt, Vec::new()));
            last = v[0];
        }
        frames
            .last_mut()
            .unwrap()
            .1
            .push(Observation::new(v[1] as u64, [v[2], v[3]]));
    }
    let capacity = TrackerCapacity::at_rate(c, 256, 1);
    let mut tracker = Tracker::new(c, capacity).unwrap();
    let mut scene = tracker.scene();
    let mut session = model.session(capacity.tracks).unwrap();
    let mut future = vec![[0f64; 2]; c.t_pred];
    let mut predicted = 0;
    let counted = allocations(|| {
        for (f, (t, obs)) in frames.iter().enumerate() {
            tracker.observe(*t, obs).unwrap();
            for &id in tracker.frame_tracks() {
                tracker.fill_scene(id, &mut scene).unwrap();
                if f % 5 == 0 {
                    session.predict(&scene, &mut future).unwrap();
                    predicted += 1;
                }
            }
        }
    });
    assert_eq!(counted, 0, "allocations while replaying {}", file.display());
    assert!(frames.len() > 1000 && predicted > 500, "{predicted}");
}

/// The vehicle loop, frame after frame: `observe` the frame, fill a scene for
/// every track of it into preallocated scenes, and predict them all with one
/// `predict_batch`. After a warm-up of `warm` frames, nothing allocates.
fn replay_loop_allocations(
    model: &Model,
    feed: &[(f64, Vec<Observation>)],
    capacity: TrackerCapacity,
    neighbours: Neighbours,
    warm: usize,
) -> (usize, usize) {
    let c = model.config();
    let mut tracker = Tracker::new(c, capacity).unwrap();
    let mut scenes: Vec<Scene> = (0..capacity.tracks).map(|_| tracker.scene()).collect();
    let max_agents = capacity.tracks.min(c.person_rows);
    let mut session = model.session(max_agents).unwrap();
    let mut out = vec![[0f64; 2]; capacity.tracks * c.t_pred];
    let mut predicted = 0;
    let mut step = |t: f64, obs: &[Observation], predicted: &mut usize| {
        tracker.observe(t, obs).unwrap();
        let n = tracker.frame_tracks().len();
        for (k, &id) in tracker.frame_tracks().iter().enumerate() {
            tracker
                .fill_scene_with(id, neighbours, &mut scenes[k])
                .unwrap();
        }
        session.predict_batch(&scenes[..n], &mut out).unwrap();
        *predicted += n;
    };
    for (t, obs) in &feed[..warm] {
        step(*t, obs, &mut predicted);
    }
    let counted = allocations(|| {
        for (t, obs) in &feed[warm..] {
            step(*t, obs, &mut predicted);
        }
    });
    (counted, predicted)
}

/// The loop on the Hotel recording with its shipped model (first 400 frames),
/// every neighbour and the nearest 7 within 5 m; and on a synthetic feed
/// with every cue at about twice the model rate (jta-tiny).
#[test]
fn a_replay_loop_with_predict_batch_does_not_allocate() {
    let file = std::env::var_os("TRANSMOTION_ETH_UCY")
        .map_or_else(
            || root().join("../shared/data/eth-ucy"),
            std::path::PathBuf::from,
        )
        .join("hotel/test/biwi_hotel.txt");
    if let Ok(text) = std::fs::read_to_string(&file) {
        let model = Model::load(root().join("weights/eth-ucy-hotel.safetensors")).unwrap();
        let dt = model.config().dt;
        let mut frames: Vec<(f64, Vec<Observation>)> = Vec::new();
        let mut last = f64::NAN;
        for line in text.lines().filter(|l| !l.trim().is_empty()) {
            let v: Vec<f64> = line
                .split_whitespace()
                .map(|x| x.parse().unwrap())
                .collect();
            if v[0] != last {
                if frames.len() == 400 {
                    break;
                }
                frames.push((frames.len() as f64 * dt, Vec::new()));
                last = v[0];
            }
            let obs = Observation::new(v[1] as u64, [v[2], v[3]]);
            frames.last_mut().unwrap().1.push(obs);
        }
        let capacity = TrackerCapacity::at_rate(model.config(), 64, 1);
        for neighbours in [
            Neighbours::ALL,
            Neighbours {
                nearest: Some(7),
                radius: Some(5.0),
            },
        ] {
            let (counted, predicted) =
                replay_loop_allocations(&model, &frames, capacity, neighbours, 10);
            assert_eq!(
                counted,
                0,
                "allocations in the replay loop ({neighbours:?}, {})",
                file.display()
            );
            assert!(predicted > 1500, "{predicted}");
        }
    } else {
        eprintln!("skipped the Hotel loop: {} is not there", file.display());
    }

    let model = Model::load(fixtures_dir().join("jta-tiny.weights.safetensors")).unwrap();
    let c = model.config();
    let joints = c.joints;
    let pose: Vec<Option<[f64; 3]>> = (0..joints)
        .map(|j| (j % 4 != 0).then_some([j as f64 * 0.1, 0.5, 1.0]))
        .collect();
    let pose_2d: Vec<Option<[f64; 2]>> = (0..joints).map(|j| Some([j as f64, 9.0])).collect();
    let feed: Vec<(f64, Vec<Observation>)> = (0..120)
        .map(|f| {
            let t = f as f64 * c.dt / 2.0 + 0.1 * c.dt * (f as f64).sin();
            let obs = (0..10u64)
                .filter(|k| !(f / 20 + *k as usize).is_multiple_of(3))
                .map(|k| {
                    let s = t + k as f64;
                    Observation::new(500 + k, [s.cos() * 3.0 + k as f64, s * 0.5])
                        .with_box_3d([1.7, 0.5, 0.3, 0.1 * s])
                        .with_box_2d([100.0 + s, 50.0, 40.0, 90.0])
                        .with_pose_3d(&pose)
                        .with_pose_2d(&pose_2d)
                })
                .collect();
            (t, obs)
        })
        .collect();
    let capacity = TrackerCapacity::at_rate(c, 12, 3);
    let (counted, predicted) = replay_loop_allocations(&model, &feed, capacity, Neighbours::ALL, 5);
    assert_eq!(counted, 0, "allocations in the synthetic replay loop");
    assert!(predicted > 500, "{predicted}");
}
