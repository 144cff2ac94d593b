//! World coordinates in float64 through the C API: a real scene moved to map
//! scale (5e5, 5e6) m and given with `tm_scene_set_trajectory_f64` predicts,
//! through every `tm_predict*_f64`, its unmoved prediction plus the shift to
//! within 1e-5 m. The float variants are shown for contrast (documented as
//! lossy: no threshold), and near the origin the float variants give the
//! double ones rounded to float, bit for bit.

use std::ffi::CString;
use std::path::PathBuf;
use std::ptr::{null, null_mut};
use transmotion::{json, Cue, Model, Scene};
use transmotion_capi::tm_status::*;
use transmotion_capi::*;

const SHIFT: [f64; 2] = [5e5, 5e6];
const TOLERANCE: f64 = 1e-5;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

const CASES: [(&str, &str); 2] = [
    (
        "weights/eth-ucy-eth.safetensors",
        "examples/eth-354-ped-126.json",
    ),
    (
        "weights/eth-ucy-zara1.safetensors",
        "examples/zara1-36-ped-8.json",
    ),
];

unsafe fn load(path: &str) -> *mut tm_model {
    let p = CString::new(root().join(path).to_str().unwrap()).unwrap();
    let mut m = null_mut();
    assert_eq!(tm_model_load(p.as_ptr(), &mut m), TM_OK);
    m
}

/// `scene` rebuilt as a `tm_scene`, every position moved by `shift`, given
/// in double or (`float`) in float.
unsafe fn c_scene(
    m: *const tm_model,
    scene: &Scene,
    shift: [f64; 2],
    float: bool,
) -> *mut tm_scene {
    let mut s = null_mut();
    assert_eq!(tm_scene_new(m, &mut s), TM_OK);
    let t_obs = scene.t_obs();
    for a in 0..scene.agents() {
        let id = CString::new(scene.id(a)).unwrap();
        let mut index = 0;
        assert_eq!(tm_scene_add_agent(s, id.as_ptr(), &mut index), TM_OK);
        let mut xy = vec![0f64; t_obs * 2];
        let mut present = vec![0u8; t_obs];
        for t in 0..t_obs {
            if let Some(v) = scene.get(Cue::Trajectory, a, t, 0) {
                xy[2 * t] = v[0] + shift[0];
                xy[2 * t + 1] = v[1] + shift[1];
                present[t] = 1;
            }
        }
        let status = if float {
            let xy: Vec<f32> = xy.iter().map(|&v| v as f32).collect();
            tm_scene_set_trajectory(s, index, xy.as_ptr(), present.as_ptr())
        } else {
            tm_scene_set_trajectory_f64(s, index, xy.as_ptr(), present.as_ptr())
        };
        assert_eq!(status, TM_OK);
    }
    assert_eq!(tm_scene_set_primary(s, scene.primary()), TM_OK);
    s
}

fn worst(got: &[f64], base: &[f64], shift: [f64; 2]) -> f64 {
    got.iter()
        .zip(base)
        .enumerate()
        .map(|(i, (g, b))| (g - (b + shift[i % 2])).abs())
        .fold(0.0, f64::max)
}

#[test]
fn map_scale_scenes_through_the_double_variants() {
    unsafe {
        for (weights, scene_file) in CASES {
            let model = Model::load(root().join(weights)).unwrap();
            let c = model.config();
            let mut scene = Scene::for_config(c);
            let text = std::fs::read_to_string(root().join(scene_file)).unwrap();
            json::parse_scene(&text, c, &mut scene).unwrap();
            let (n, t_pred) = (scene.agents(), c.t_pred);
            let len = t_pred * 2;

            let m = load(weights);
            let mut sess = null_mut();
            assert_eq!(tm_session_new(m, n, &mut sess), TM_OK);
            let near = c_scene(m, &scene, [0.0; 2], false);
            let far = c_scene(m, &scene, SHIFT, false);
            let far_float = c_scene(m, &scene, SHIFT, true);

            let primaries: Vec<usize> = (0..n).filter(|&a| scene.has_last_position(a)).collect();
            let (mut base, mut got) = (vec![0f64; len], vec![0f64; len]);
            let mut rust = vec![[0f64; 2]; t_pred];
            let mut session = model.session(n).unwrap();
            let (mut worst_f64, mut worst_float) = (0f64, 0f64);
            let mut attention = null_mut();
            assert_eq!(tm_attention_new(m, n, &mut attention), TM_OK);
            for &a in &primaries {
                assert_eq!(
                    tm_predict_agent_f64(sess, near, a, base.as_mut_ptr(), len),
                    TM_OK
                );
                // The unmoved double prediction is the Rust API's, bit for bit.
                session.predict_agent(&scene, a, &mut rust).unwrap();
                let flat: Vec<f64> = rust.iter().flatten().copied().collect();
                assert_eq!(base, flat, "{scene_file}: agent {a}");
                // ... and the float one is it rounded to float.
                let mut float = vec![0f32; len];
                assert_eq!(
                    tm_predict_agent(sess, near, a, float.as_mut_ptr(), len),
                    TM_OK
                );
                let rounded: Vec<f32> = base.iter().map(|&v| v as f32).collect();
                assert_eq!(float, rounded, "{scene_file}: agent {a} float");

                assert_eq!(
                    tm_predict_agent_f64(sess, far, a, got.as_mut_ptr(), len),
                    TM_OK
                );
                worst_f64 = worst_f64.max(worst(&got, &base, SHIFT));
                got.fill(0.0);
                assert_eq!(
                    tm_predict_with_attention_f64(sess, far, a, got.as_mut_ptr(), len, attention),
                    TM_OK
                );
                worst_f64 = worst_f64.max(worst(&got, &base, SHIFT));

                // The float variants, in and out: lossy at this scale.
                assert_eq!(
                    tm_predict_agent(sess, far_float, a, float.as_mut_ptr(), len),
                    TM_OK
                );
                let widened: Vec<f64> = float.iter().map(|&v| v as f64).collect();
                worst_float = worst_float.max(worst(&widened, &base, SHIFT));
            }
            // tm_predict_f64: the scene's primary.
            let p = scene.primary();
            assert_eq!(
                tm_predict_agent_f64(sess, near, p, base.as_mut_ptr(), len),
                TM_OK
            );
            assert_eq!(tm_predict_f64(sess, far, got.as_mut_ptr(), len), TM_OK);
            worst_f64 = worst_f64.max(worst(&got, &base, SHIFT));
            // tm_predict_all_f64 where every agent can be a primary.
            if primaries.len() == n {
                let (mut all, mut all_far) = (vec![0f64; n * len], vec![0f64; n * len]);
                assert_eq!(
                    tm_predict_all_f64(sess, near, all.as_mut_ptr(), n * len),
                    TM_OK
                );
                assert_eq!(
                    tm_predict_all_f64(sess, far, all_far.as_mut_ptr(), n * len),
                    TM_OK
                );
                worst_f64 = worst_f64.max(worst(&all_far, &all, SHIFT));
            }
            println!(
                "{scene_file}: C API, shift {SHIFT:?} m: largest error {worst_f64:.3e} m \
                 (double setters and outputs), {worst_float:.3e} m (float setters and outputs)"
            );
            assert!(worst_f64 <= TOLERANCE, "{scene_file}: {worst_f64:e} m");
            // Not a contract, a demonstration: the float path cannot hold it.
            assert!(worst_float > TOLERANCE, "{scene_file}: {worst_float:e} m");

            tm_attention_free(attention);
            tm_scene_free(near);
            tm_scene_free(far);
            tm_scene_free(far_float);
            tm_session_free(sess);
            tm_model_free(m);
        }
    }
}

#[test]
fn double_setters_check_values_and_outputs_stay_alone_on_failure() {
    unsafe {
        let (weights, _) = CASES[0];
        let m = load(weights);
        let mut info = tm_model_info::default();
        assert_eq!(tm_model_info_get(m, &mut info), TM_OK);
        let t_obs = info.t_obs;
        let mut s = null_mut();
        assert_eq!(tm_scene_new(m, &mut s), TM_OK);
        assert_eq!(tm_scene_add_agent(s, null(), null_mut()), TM_OK);
        assert_eq!(
            tm_scene_set_trajectory_f64(s, 0, null(), null()),
            TM_ERR_NULL
        );
        // Finite but beyond float range: refused before anything is stored.
        let mut xy = vec![1.0f64; t_obs * 2];
        xy[5] = 1e39;
        assert_eq!(
            tm_scene_set_trajectory_f64(s, 0, xy.as_ptr(), null()),
            TM_ERR_SCENE
        );
        assert!(std::ffi::CStr::from_ptr(tm_last_error())
            .to_str()
            .unwrap()
            .contains("overflows float32"));
        xy[5] = f64::NAN;
        assert_eq!(
            tm_scene_set_trajectory_f64(s, 0, xy.as_ptr(), null()),
            TM_ERR_SCENE
        );
        xy[5] = 5e6 + 0.125;
        assert_eq!(
            tm_scene_set_trajectory_f64(s, 0, xy.as_ptr(), null()),
            TM_OK
        );
        // The model has no 3D pose: the double setter says so.
        let pose = vec![0f64; t_obs * info.joints * 3];
        assert_eq!(
            tm_scene_set_pose_3d_f64(s, 0, pose.as_ptr(), null()),
            TM_ERR_SCENE
        );

        let mut sess = null_mut();
        assert_eq!(tm_session_new(m, 1, &mut sess), TM_OK);
        let len = info.t_pred * 2;
        let mut out = vec![7f64; len];
        assert_eq!(
            tm_predict_f64(sess, s, out.as_mut_ptr(), len - 1),
            TM_ERR_INVALID_ARGUMENT
        );
        assert!(out.iter().all(|&v| v == 7.0));
        assert_eq!(tm_predict_f64(sess, s, null_mut(), len), TM_ERR_NULL);
        assert_eq!(
            tm_predict_agent_f64(sess, s, 1, out.as_mut_ptr(), len),
            TM_ERR_SCENE
        );
        assert!(out.iter().all(|&v| v == 7.0));
        assert_eq!(tm_predict_f64(sess, s, out.as_mut_ptr(), len), TM_OK);
        assert!(out.iter().all(|&v| v != 7.0));
        assert_eq!(tm_scene_add_agent(s, null(), null_mut()), TM_OK);
        let mut all = vec![7f64; 2 * len];
        assert_eq!(
            tm_predict_all_f64(sess, s, all.as_mut_ptr(), 2 * len),
            TM_ERR_TOO_MANY_AGENTS
        );
        assert!(all.iter().all(|&v| v == 7.0));
        tm_session_free(sess);
        tm_scene_free(s);
        tm_model_free(m);
    }
}

/// 3D poses given in world coordinates: the double setter keeps them.
#[test]
fn pose_3d_at_map_scale() {
    unsafe {
        let w = "tests/fixtures/jta-tiny.weights.safetensors";
        let m = load(w);
        let mut info = tm_model_info::default();
        assert_eq!(tm_model_info_get(m, &mut info), TM_OK);
        let (t_obs, joints, t_pred) = (info.t_obs, info.joints, info.t_pred);
        let build = |shift: [f64; 2]| {
            let mut s = null_mut();
            assert_eq!(tm_scene_new(m, &mut s), TM_OK);
            for a in 0..2usize {
                assert_eq!(tm_scene_add_agent(s, null(), null_mut()), TM_OK);
                let pos = |t: usize| [0.37 * t as f64 + a as f64, 1.3 - 0.11 * t as f64 * a as f64];
                let xy: Vec<f64> = (0..t_obs)
                    .flat_map(|t| [pos(t)[0] + shift[0], pos(t)[1] + shift[1]])
                    .collect();
                assert_eq!(
                    tm_scene_set_trajectory_f64(s, a, xy.as_ptr(), null()),
                    TM_OK
                );
                let pose: Vec<f64> = (0..t_obs)
                    .flat_map(|t| {
                        (0..joints).flat_map(move |j| {
                            let p = pos(t);
                            let j = j as f64;
                            [
                                p[0] + 0.031 * j + shift[0],
                                p[1] - 0.017 * j + shift[1],
                                0.07 * j,
                            ]
                        })
                    })
                    .collect();
                assert_eq!(tm_scene_set_pose_3d_f64(s, a, pose.as_ptr(), null()), TM_OK);
            }
            s
        };
        let (near, far) = (build([0.0; 2]), build(SHIFT));
        let mut sess = null_mut();
        assert_eq!(tm_session_new(m, 2, &mut sess), TM_OK);
        let len = 2 * t_pred * 2;
        let (mut base, mut got) = (vec![0f64; len], vec![0f64; len]);
        assert_eq!(
            tm_predict_all_f64(sess, near, base.as_mut_ptr(), len),
            TM_OK
        );
        assert_eq!(tm_predict_all_f64(sess, far, got.as_mut_ptr(), len), TM_OK);
        let w = worst(&got, &base, SHIFT);
        println!("jta-tiny with 3D poses, shift {SHIFT:?} m: largest error {w:.3e} m");
        assert!(w <= TOLERANCE, "{w:e} m");
        tm_scene_free(near);
        tm_scene_free(far);
        tm_session_free(sess);
        tm_model_free(m);
    }
}
