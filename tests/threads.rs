//! Results are bit-identical whatever the thread count: every layer is split
//! into row blocks (the CMT's agents stacked), or, with at most 64 query rows
//! (N = 1), into column blocks and heads; the split depends on the shapes,
//! never on the thread count, and each element is computed by one task.

mod common;

use common::*;
use transmotion::{Model, NoTrace, Scene};

fn scene(model: &Model, n: usize) -> Scene {
    let c = model.config();
    let mut scene = Scene::for_config(c);
    for a in 0..n {
        scene.add_agent(&format!("p{a}"));
        for t in 0..c.t_obs {
            if (a + t) % 7 == 3 && t != c.t_obs - 1 {
                continue; // a few missing frames
            }
            let (x, y) = (
                a as f64 * 0.8 + 0.45 * t as f64,
                (a % 4) as f64 - 0.1 * t as f64,
            );
            scene.set_position(a, t, [x, y]).unwrap();
            for cue in c
                .cues
                .iter()
                .copied()
                .filter(|c| *c != transmotion::Cue::Trajectory)
            {
                let joints = if cue.is_pose() { c.joints } else { 1 };
                for j in 0..joints {
                    let v = [x + 0.01 * j as f64, y + 300.0, 1.0 + 0.1 * t as f64, 160.0];
                    scene.set(cue, a, t, j, &v[..cue.channels()]).unwrap();
                }
            }
        }
    }
    scene
}

#[test]
fn one_two_and_three_threads_give_the_same_bits() {
    for (name, sizes) in [
        ("jrdb-tiny", &[1usize, 2, 5, 40][..]),
        ("jta-tiny", &[1, 3, 12][..]),
        ("jrdb-full", &[1, 4, 16][..]),
        ("jta-full", &[1, 3][..]),
        ("traj-full", &[1, 8, 32][..]),
    ] {
        let model =
            Model::load(fixtures_dir().join(format!("{name}.weights.safetensors"))).unwrap();
        let t_pred = model.config().t_pred;
        let max = *sizes.iter().max().unwrap();
        let mut sessions: Vec<_> = (1..=3)
            .map(|t| model.session_with_threads(max, t).unwrap())
            .collect();
        for &n in sizes {
            let scene = scene(&model, n);
            // Every agent as primary for the tiny models; the primary only for the full ones.
            let agents = if name.ends_with("tiny") { n } else { 1 };
            let mut reference = vec![[0f64; 2]; n * t_pred];
            let run = |s: &mut transmotion::Session, out: &mut [[f64; 2]]| {
                for (a, chunk) in out.chunks_exact_mut(t_pred).take(agents).enumerate() {
                    s.predict_agent(&scene, a, chunk).unwrap();
                }
            };
            run(&mut sessions[0], &mut reference);
            for s in &mut sessions[1..] {
                let mut out = vec![[0f64; 2]; n * t_pred];
                run(s, &mut out);
                assert_eq!(
                    out,
                    reference,
                    "{name} N={n}: {} threads differ from 1",
                    s.threads()
                );
                // The traced path (agents one at a time, rows over threads) too.
                let mut traced = vec![[0f64; 2]; t_pred];
                s.predict_traced(&scene, 0, &mut traced, &mut Collect::default())
                    .unwrap();
                assert_eq!(
                    traced[..],
                    reference[..t_pred],
                    "{name} N={n}: traced path differs"
                );
                s.predict_traced(&scene, 0, &mut traced, &mut NoTrace)
                    .unwrap();
                assert_eq!(traced[..], reference[..t_pred], "{name} N={n}");
            }
        }
    }
}

#[test]
fn multi_threaded_sessions_still_match_the_reference() {
    // The golden cases through a two-thread session.
    for path in case_files(|name| name.contains("-full.")) {
        let f = CaseFile::read(&path);
        let model = Model::load(fixtures_dir().join(f.weights_name())).unwrap();
        let config = model.config().clone();
        let cases = f.cases();
        let mut session = model
            .session_with_threads(cases.iter().map(|c| c.agents).max().unwrap(), 2)
            .unwrap();
        let mut future = vec![[0f64; 2]; config.t_pred];
        for case in &cases {
            session
                .predict(&f.scene(case, &config), &mut future)
                .unwrap();
            let name = format!("{}.prediction", case.name);
            compare(&name, &flatten(&future), &f.expect(&name).1, PREDICTION_M).unwrap();
        }
    }
}

#[cfg(target_os = "linux")]
#[test]
fn pinned_sessions_give_the_same_bits_and_bad_cpus_are_clear_errors() {
    let model = Model::load(fixtures_dir().join("jrdb-full.weights.safetensors")).unwrap();
    let t_pred = model.config().t_pred;
    let allowed = transmotion::allowed_cpus().unwrap();
    let cpus: Vec<usize> = (0..2).map(|i| allowed[i % allowed.len()]).collect();
    let mut plain = model.session(4).unwrap();
    let mut pinned = model.session_pinned(4, &cpus).unwrap();
    assert_eq!(pinned.threads(), 2);
    for n in [1, 4] {
        let scene = scene(&model, n);
        let (mut a, mut b) = (vec![[0f64; 2]; t_pred], vec![[0f64; 2]; t_pred]);
        plain.predict(&scene, &mut a).unwrap();
        pinned.predict(&scene, &mut b).unwrap();
        assert_eq!(a, b, "N={n}: a pinned session differs");
    }
    for bad in [[allowed[0], 1000], [allowed[0], 1_000_000]] {
        let Err(err) = model.session_pinned(4, &bad) else {
            panic!("pinning to CPU {} worked", bad[1]);
        };
        let err = err.to_string();
        assert!(err.contains(&format!("CPU {}", bad[1])), "{err}");
    }
    assert!(model.session_pinned(4, &[]).is_err());
}

#[test]
fn predictions_after_idle_spells_give_the_same_bits() {
    // Between predictions far apart the worker falls asleep; a prediction
    // that starts before it is awake again runs its first steps on the
    // caller alone. The bits must not change.
    let model = Model::load(fixtures_dir().join("jrdb-full.weights.safetensors")).unwrap();
    let t_pred = model.config().t_pred;
    let mut one = model.session(4).unwrap();
    let mut two = model.session_with_threads(4, 2).unwrap();
    for (round, n) in [1usize, 4, 1, 4].into_iter().enumerate() {
        let scene = scene(&model, n);
        let (mut a, mut b) = (vec![[0f64; 2]; t_pred], vec![[0f64; 2]; t_pred]);
        one.predict(&scene, &mut a).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(30));
        two.predict(&scene, &mut b).unwrap();
        assert_eq!(a, b, "round {round}, N={n}: after an idle spell");
    }
}
