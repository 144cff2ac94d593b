//! The C ABI's contract, called from Rust through the rlib: NULL checks,
//! status codes with a per-thread message, outputs untouched on failure,
//! a model shared by threads and outliving its `tm_model_free`.

use std::ffi::{CStr, CString};
use std::ptr::{null, null_mut};
use transmotion_capi::tm_status::*;
use transmotion_capi::*;

fn weights(name: &str) -> CString {
    let p = format!(
        "{}/../tests/fixtures/{name}.weights.safetensors",
        env!("CARGO_MANIFEST_DIR")
    );
    CString::new(p).unwrap()
}

fn last_error() -> String {
    unsafe { CStr::from_ptr(tm_last_error()) }
        .to_str()
        .unwrap()
        .to_string()
}

unsafe fn load(name: &str) -> *mut tm_model {
    let mut m = null_mut();
    assert_eq!(tm_model_load(weights(name).as_ptr(), &mut m), TM_OK);
    m
}

unsafe fn info(m: *const tm_model) -> tm_model_info {
    let mut i = tm_model_info::default();
    assert_eq!(tm_model_info_get(m, &mut i), TM_OK);
    i
}

/// Two agents walking; agent 1 misses frame 0.
unsafe fn scene(m: *const tm_model) -> *mut tm_scene {
    let i = info(m);
    let mut s = null_mut();
    assert_eq!(tm_scene_new(m, &mut s), TM_OK);
    for a in 0..2 {
        let mut index = 99;
        assert_eq!(tm_scene_add_agent(s, null(), &mut index), TM_OK);
        assert_eq!(index, a);
        let xy: Vec<f32> = (0..i.t_obs)
            .flat_map(|t| [t as f32 * 0.4, a as f32])
            .collect();
        let present: Vec<u8> = (0..i.t_obs).map(|t| (a == 0 || t > 0) as u8).collect();
        assert_eq!(
            tm_scene_set_trajectory(s, a, xy.as_ptr(), present.as_ptr()),
            TM_OK
        );
    }
    s
}

#[test]
fn null_pointers_are_refused_with_a_message() {
    unsafe {
        let mut m = null_mut();
        assert_eq!(tm_model_load(null(), &mut m), TM_ERR_NULL);
        assert!(last_error().contains("path"), "{}", last_error());
        assert_eq!(
            tm_model_load(weights("jrdb-tiny").as_ptr(), null_mut()),
            TM_ERR_NULL
        );
        assert!(m.is_null());
        let m = load("jrdb-tiny");
        let s = scene(m);
        let mut sess = null_mut();
        assert_eq!(tm_session_new(m, 4, &mut sess), TM_OK);
        let mut out = [0f32; 24];
        assert_eq!(tm_predict(null_mut(), s, out.as_mut_ptr(), 24), TM_ERR_NULL);
        assert_eq!(tm_predict(sess, null(), out.as_mut_ptr(), 24), TM_ERR_NULL);
        assert_eq!(tm_predict(sess, s, null_mut(), 24), TM_ERR_NULL);
        assert!(last_error().contains("out"));
        assert_eq!(tm_scene_set_trajectory(s, 0, null(), null()), TM_ERR_NULL);
        assert_eq!(tm_model_info_get(null(), null_mut()), TM_ERR_NULL);
        // *_free accept NULL
        tm_model_free(null_mut());
        tm_session_free(null_mut());
        tm_scene_free(null_mut());
        tm_attention_free(null_mut());
        tm_scene_free(s);
        tm_session_free(sess);
        tm_model_free(m);
    }
}

#[test]
fn errors_have_statuses_and_leave_outputs_alone() {
    unsafe {
        let mut m = null_mut();
        let missing = CString::new("/nonexistent/w.safetensors").unwrap();
        assert_eq!(tm_model_load(missing.as_ptr(), &mut m), TM_ERR_IO);
        assert!(last_error().contains("/nonexistent/w.safetensors"));
        let bad = CString::new(format!(
            "{}/../tests/fixtures/bad/format_version_2.weights.safetensors",
            env!("CARGO_MANIFEST_DIR")
        ))
        .unwrap();
        assert_eq!(
            tm_model_load(bad.as_ptr(), &mut m),
            TM_ERR_UNSUPPORTED_VERSION
        );
        assert!(m.is_null());

        let m = load("jrdb-tiny");
        let i = info(m);
        assert_eq!((i.t_obs, i.t_pred, i.joints), (9, 12, 22));
        assert_eq!(i.cues, 1 << 0 | 1 << 2, "traj + box_2d");
        let s = scene(m);
        let mut sess = null_mut();
        assert_eq!(tm_session_new(m, 0, &mut sess), TM_ERR_INVALID_ARGUMENT);
        assert_eq!(tm_session_new(m, 1, &mut sess), TM_OK);
        let mut out = [7f32; 24];
        assert_eq!(
            tm_predict(sess, s, out.as_mut_ptr(), 24),
            TM_ERR_TOO_MANY_AGENTS
        );
        assert!(last_error().contains("2 agents"), "{}", last_error());
        assert!(out.iter().all(|&v| v == 7.0));
        tm_session_free(sess);
        assert_eq!(tm_session_new(m, 2, &mut sess), TM_OK);
        assert_eq!(
            tm_predict(sess, s, out.as_mut_ptr(), 23),
            TM_ERR_INVALID_ARGUMENT
        );
        assert_eq!(tm_predict(sess, s, out.as_mut_ptr(), 24), TM_OK);
        let mut all = [0f32; 48];
        assert_eq!(
            tm_predict_all(sess, s, all.as_mut_ptr(), 47),
            TM_ERR_INVALID_ARGUMENT
        );
        assert_eq!(tm_predict_all(sess, s, all.as_mut_ptr(), 48), TM_OK);
        assert_eq!(all[..24], out[..]);
        assert_eq!(
            tm_predict_agent(sess, s, 2, out.as_mut_ptr(), 24),
            TM_ERR_SCENE
        );

        // a cue the model lacks, a second set, a non-finite value, an agent out of range
        let v = vec![0f32; 9 * 22 * 3];
        assert_eq!(tm_scene_set_box_3d(s, 0, v.as_ptr(), null()), TM_ERR_SCENE);
        assert!(last_error().contains("box_3d"));
        let xy = [1f32; 18];
        assert_eq!(
            tm_scene_set_trajectory(s, 0, xy.as_ptr(), null()),
            TM_ERR_INVALID_ARGUMENT
        );
        assert!(last_error().contains("already set"));
        let mut boxes = [1f32; 36];
        boxes[13] = f32::NAN;
        assert_eq!(
            tm_scene_set_box_2d(s, 1, boxes.as_ptr(), null()),
            TM_ERR_SCENE
        );
        assert!(last_error().contains("frame 3"), "{}", last_error());
        // the failed call changed nothing: the box can still be set, and a
        // missing point's NaN is ignored
        let mut present = [1u8; 9];
        present[3] = 0;
        assert_eq!(
            tm_scene_set_box_2d(s, 1, boxes.as_ptr(), present.as_ptr()),
            TM_OK
        );
        assert_eq!(
            tm_scene_set_box_2d(s, 5, boxes.as_ptr(), null()),
            TM_ERR_INVALID_ARGUMENT
        );
        assert_eq!(tm_scene_set_primary(s, 2), TM_ERR_SCENE);
        let id = CString::new(vec![0xffu8]).unwrap();
        assert_eq!(
            tm_scene_add_agent(s, id.as_ptr(), null_mut()),
            TM_ERR_INVALID_ARGUMENT
        );

        // tm_scene_clear refills
        assert_eq!(tm_scene_clear(s), TM_OK);
        let mut n = 9;
        assert_eq!(tm_scene_agents(s, &mut n), TM_OK);
        assert_eq!(n, 0);
        assert_eq!(tm_predict(sess, s, out.as_mut_ptr(), 24), TM_ERR_SCENE);

        assert_eq!(
            CStr::from_ptr(tm_status_name(6)).to_str(),
            Ok("TM_ERR_SCENE")
        );
        assert_eq!(
            CStr::from_ptr(tm_status_name(-3)).to_str(),
            Ok("TM_UNKNOWN_STATUS")
        );
        assert!(!CStr::from_ptr(tm_version()).to_bytes().is_empty());
        tm_scene_free(s);
        tm_session_free(sess);
        tm_model_free(m);
    }
}

#[test]
fn last_error_is_per_thread() {
    unsafe {
        let mut m = null_mut();
        assert_eq!(tm_model_load(null(), &mut m), TM_ERR_NULL);
        let here = last_error();
        let other = std::thread::spawn(last_error).join().unwrap();
        assert_eq!(other, "");
        assert_eq!(last_error(), here);
    }
}

struct SendPtr(*mut tm_model);
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

#[test]
fn a_model_is_shared_by_threads_and_sessions_outlive_it() {
    unsafe {
        let m = load("jta-tiny");
        let s = scene(m);
        let mut sess = null_mut();
        assert_eq!(tm_session_new(m, 2, &mut sess), TM_OK);
        let mut want = [0f32; 24];
        assert_eq!(tm_predict(sess, s, want.as_mut_ptr(), 24), TM_OK);

        let shared = SendPtr(m);
        let shared = &shared;
        std::thread::scope(|scope| {
            for _ in 0..4 {
                scope.spawn(move || {
                    let m = shared.0;
                    let s = scene(m);
                    let mut sess = null_mut();
                    assert_eq!(tm_session_new(m, 2, &mut sess), TM_OK);
                    for _ in 0..10 {
                        let mut out = [0f32; 24];
                        assert_eq!(tm_predict(sess, s, out.as_mut_ptr(), 24), TM_OK);
                        assert_eq!(out, want);
                    }
                    tm_session_free(sess);
                    tm_scene_free(s);
                });
            }
        });

        // A session with worker threads gives the same bits.
        let mut pooled = null_mut();
        assert_eq!(
            tm_session_new_threads(m, 2, 0, &mut pooled),
            TM_ERR_INVALID_ARGUMENT
        );
        assert_eq!(tm_session_new_threads(m, 2, 2, &mut pooled), TM_OK);
        let mut out = [0f32; 24];
        assert_eq!(tm_predict(pooled, s, out.as_mut_ptr(), 24), TM_OK);
        assert_eq!(out, want);
        tm_session_free(pooled);

        // Pinned workers (Linux): the same bits; an impossible CPU is a clear error.
        #[cfg(target_os = "linux")]
        {
            let allowed = transmotion::allowed_cpus().unwrap();
            let cpus = [allowed[0], allowed[allowed.len() - 1]];
            let mut pinned = null_mut();
            assert_eq!(
                tm_session_new_pinned(m, 2, cpus.as_ptr(), 2, &mut pinned),
                TM_OK
            );
            let mut out = [0f32; 24];
            assert_eq!(tm_predict(pinned, s, out.as_mut_ptr(), 24), TM_OK);
            assert_eq!(out, want);
            tm_session_free(pinned);
            let bad = [allowed[0], 4000];
            assert_eq!(
                tm_session_new_pinned(m, 2, bad.as_ptr(), 2, &mut pinned),
                TM_ERR_INVALID_ARGUMENT
            );
            assert!(last_error().contains("CPU 4000"), "{}", last_error());
            assert_eq!(
                tm_session_new_pinned(m, 2, null(), 2, &mut pinned),
                TM_ERR_NULL
            );
            assert_eq!(tm_pin_current_thread(5000), TM_ERR_INVALID_ARGUMENT);
        }

        // The session keeps the weights alive after the model handle is freed.
        tm_model_free(m);
        let mut again = [0f32; 24];
        assert_eq!(tm_predict(sess, s, again.as_mut_ptr(), 24), TM_OK);
        assert_eq!(again, want);
        tm_session_free(sess);
        tm_scene_free(s);
    }
}

#[test]
fn attention_through_the_abi() {
    unsafe {
        let m = load("jrdb-tiny");
        let i = info(m);
        let s = scene(m);
        let mut sess = null_mut();
        assert_eq!(tm_session_new(m, 2, &mut sess), TM_OK);
        let mut att = null_mut();
        assert_eq!(tm_attention_new(m, 1, &mut att), TM_OK);
        let mut map = null();
        assert_eq!(
            tm_attention_cmt(att, 0, 0, &mut map),
            TM_ERR_INVALID_ARGUMENT
        );
        assert!(last_error().contains("no prediction yet"));
        let mut out = [0f32; 24];
        assert_eq!(
            tm_predict_with_attention(sess, s, 0, out.as_mut_ptr(), 24, att),
            TM_ERR_TOO_MANY_AGENTS
        );
        tm_attention_free(att);
        assert_eq!(tm_attention_new(m, 2, &mut att), TM_OK);
        assert_eq!(
            tm_predict_with_attention(sess, s, 1, out.as_mut_ptr(), 24, att),
            TM_OK
        );
        let mut want = [0f32; 24];
        assert_eq!(tm_predict_agent(sess, s, 1, want.as_mut_ptr(), 24), TM_OK);
        assert_eq!(out, want);

        let mut shape = tm_attention_shape::default();
        assert_eq!(tm_attention_shape_get(att, &mut shape), TM_OK);
        assert_eq!(
            (
                shape.rows,
                shape.t_obs,
                shape.seq_len,
                shape.agents,
                shape.primary
            ),
            (21, 9, 30, 2, 1)
        );
        assert_eq!(
            (shape.layers_cmt, shape.layers_st, shape.heads),
            (i.layers_cmt, i.layers_st, 2)
        );
        for layer in 0..shape.layers_cmt {
            for head in 0..shape.heads {
                assert_eq!(tm_attention_cmt(att, layer, head, &mut map), TM_OK);
                let rows = std::slice::from_raw_parts(map, shape.rows * shape.seq_len);
                for row in rows.chunks(shape.seq_len) {
                    assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5);
                }
            }
        }
        assert_eq!(
            tm_attention_cmt(att, shape.layers_cmt, 0, &mut map),
            TM_ERR_INVALID_ARGUMENT
        );
        assert_eq!(
            tm_attention_st(att, 0, shape.heads, &mut map),
            TM_ERR_INVALID_ARGUMENT
        );
        assert_eq!(tm_attention_st_agents(att, 0, 1, &mut map), TM_OK);
        let (mut start, mut count) = (0, 0);
        assert_eq!(
            tm_attention_cue_tokens(att, 2, &mut start, &mut count),
            TM_OK
        );
        assert_eq!((start, count), (21, 9));
        assert_eq!(
            tm_attention_cue_tokens(att, 3, &mut start, &mut count),
            TM_ERR_INVALID_ARGUMENT
        );
        assert_eq!(
            tm_attention_cue_tokens(att, 17, &mut start, &mut count),
            TM_ERR_INVALID_ARGUMENT
        );
        let mut temporal = [0f32; 9];
        assert_eq!(
            tm_attention_temporal(att, 1, temporal.as_mut_ptr(), 8),
            TM_ERR_INVALID_ARGUMENT
        );
        assert_eq!(
            tm_attention_temporal(att, 1, temporal.as_mut_ptr(), 9),
            TM_OK
        );
        assert!(temporal.iter().all(|&v| v > 0.0 && v < 1.0));
        tm_attention_free(att);
        tm_session_free(sess);
        tm_scene_free(s);
        tm_model_free(m);
    }
}
