//! Nothing allocates on the prediction path once the session exists: a
//! counting global allocator around every entry point.

mod common;

use common::counting::{self, allocations};
use common::*;
use transmotion::{Model, Scene};

#[global_allocator]
static GLOBAL: counting::Counting = counting::Counting;

fn scene_for(model: &Model, n: usize) -> Scene {
    let c = model.config();
    let mut scene = Scene::for_config(c);
    for a in 0..n {
        scene.add_agent(&format!("p{a}"));
        for t in 0..c.t_obs {
            scene
                .set_position(a, t, [a as f64 * 0.5 + 0.4 * t as f64, 0.3 * a as f64])
                .unwrap();
            if c.has_cue(transmotion::Cue::Box2d) {
                scene
                    .set_box_2d(a, t, [300.0 + t as f64, 200.0, 50.0, 150.0])
                    .unwrap();
            }
            if c.has_cue(transmotion::Cue::Pose3d) {
                for j in 0..c.joints {
                    scene
                        .set_joint_3d(a, t, j, [j as f64 * 0.1, 0.2, 1.0])
                        .unwrap();
                }
            }
        }
    }
    scene
}

#[test]
fn prediction_entry_points_do_not_allocate() {
    for name in ["jrdb-tiny", "jta-tiny", "jrdb-full"] {
        let path = fixtures_dir().join(format!("{name}.weights.safetensors"));
        let model = Model::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let t_pred = model.config().t_pred;
        let n = 5;
        let scenes = [scene_for(&model, n), scene_for(&model, 2)];
        let mut session = model.session(n).unwrap();
        let mut one = vec![[0f64; 2]; t_pred];
        let mut all = vec![[0f64; 2]; n * t_pred];
        let mut batch = vec![[0f64; 2]; 2 * t_pred];
        // Warm-up outside the count (nothing should need it, but a lazily
        // initialised library would be caught by the second round anyway).
        session.predict(&scenes[0], &mut one).unwrap();
        assert_eq!(
            allocations(|| session.predict(&scenes[0], &mut one).unwrap()),
            0,
            "{name}: predict"
        );
        assert_eq!(
            allocations(|| session.predict_agent(&scenes[0], 3, &mut one).unwrap()),
            0,
            "{name}: predict_agent"
        );
        assert_eq!(
            allocations(|| session.predict_all(&scenes[0], &mut all).unwrap()),
            0,
            "{name}: predict_all"
        );
        assert_eq!(
            allocations(|| session.predict_batch(&scenes, &mut batch).unwrap()),
            0,
            "{name}: predict_batch"
        );
        // Attention maps come out of the same forward pass, into buffers the
        // maps object made up front, on one thread and on two.
        let mut maps = transmotion::AttentionMaps::new(&model, n).unwrap();
        for threads in [1, 2] {
            let mut s = model.session_with_threads(n, threads).unwrap();
            s.predict_with_attention(&scenes[0], 1, &mut one, &mut maps)
                .unwrap();
            assert_eq!(
                allocations(|| s
                    .predict_with_attention(&scenes[0], 2, &mut one, &mut maps)
                    .unwrap()),
                0,
                "{name}: predict_with_attention, {threads} threads"
            );
        }
        // Refilling a scene that has reached its size does not allocate either.
        let mut scene = scene_for(&model, n);
        assert_eq!(
            allocations(|| {
                scene.clear();
                for a in 0..n {
                    scene.add_agent("x");
                    for t in 0..model.config().t_obs {
                        scene.set_position(a, t, [t as f64, a as f64]).unwrap();
                    }
                }
                session.predict(&scene, &mut one).unwrap();
            }),
            0,
            "{name}: refilled scene"
        );
    }
}
