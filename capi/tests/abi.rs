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

// ---------------------------------------------------------------- tracker

/// The tracker tests' feed: six pedestrians (ids 100, 107, ...) walking, each
/// away for 8 frames in every 32 (dropped, then back as a new track), frame
/// `k` at `k·dt`: (id, xy, box_2d) per present pedestrian.
fn feed_frame(k: usize) -> Vec<(u64, [f64; 2], [f64; 4])> {
    (0..6usize)
        .filter(|&p| !(k / 8 + p).is_multiple_of(4))
        .map(|p| {
            let (pf, kf) = (p as f64, k as f64);
            let xy = [
                0.75 * pf + 0.125 * kf * (1 + p % 3) as f64,
                2.0 - 0.5 * pf + 0.0625 * kf,
            ];
            let b = [
                300.0 + 4.0 * kf + 50.0 * pf,
                200.0 + pf,
                60.0,
                160.0 - 0.25 * kf,
            ];
            (100 + 7 * p as u64, xy, b)
        })
        .collect()
}

/// Every track of the tracker's latest frame predicted through the Rust
/// API (one `predict` per primary), with the C API's neighbour caps.
fn rust_frame(
    tracker: &transmotion::Tracker,
    session: &mut transmotion::Session,
    caps: transmotion::Neighbours,
    scene: &mut transmotion::Scene,
    t_pred: usize,
) -> (Vec<u64>, Vec<u64>) {
    let ids = tracker.frame_tracks().to_vec();
    let mut bits = Vec::new();
    let mut future = vec![[0f64; 2]; t_pred];
    for &id in &ids {
        tracker.fill_scene_with(id, caps, scene).unwrap();
        session.predict(scene, &mut future).unwrap();
        bits.extend(future.iter().flatten().map(|v| v.to_bits()));
    }
    (ids, bits)
}

/// The tracker's frames through the C API equal the Rust tracker's scenes
/// predicted one by one, bit for bit, uncapped and with either cap, for a
/// model of positions only (fed by `tm_tracker_observe`) and one with 2D
/// boxes (`tm_tracker_observe_boxes`, some boxes missing).
#[test]
fn tracker_predicts_every_track_as_the_rust_tracker_and_session_do() {
    use transmotion::{Model, Neighbours, Observation, Tracker, TrackerCapacity};
    for (name, boxes) in [("traj-tiny", false), ("jrdb-tiny", true)] {
        unsafe {
            let m = load(name);
            let i = info(m);
            let t_pred = i.t_pred;
            let mut tr = null_mut();
            let max_agents = 5;
            assert_eq!(tm_tracker_new_at_rate(m, 8, 1, max_agents, &mut tr), TM_OK);
            let mut sess = null_mut();
            assert_eq!(tm_session_new(m, max_agents, &mut sess), TM_OK);
            let mut dt = 0.0;
            assert_eq!(tm_tracker_dt(tr, &mut dt), TM_OK);
            let mut n = 99;
            assert_eq!(tm_tracker_frame_tracks(tr, &mut n), TM_OK);
            assert_eq!(n, 0);

            let model = Model::load(weights(name).to_str().unwrap()).unwrap();
            let c = model.config();
            assert_eq!(dt, c.dt);
            let mut rust = Tracker::new(c, TrackerCapacity::at_rate(c, 8, 1)).unwrap();
            let mut session = model.session(max_agents).unwrap();
            let mut scene = rust.scene();

            let (mut ids, mut out) = (vec![0u64; 8], vec![0f64; 8 * t_pred * 2]);
            let mut predicted = 0;
            for k in 0..48 {
                let frame = feed_frame(k);
                let t = k as f64 * dt;
                let id: Vec<u64> = frame.iter().map(|f| f.0).collect();
                let xy: Vec<f64> = frame.iter().flat_map(|f| f.1).collect();
                let b: Vec<f64> = frame.iter().flat_map(|f| f.2).collect();
                let present: Vec<u8> = id
                    .iter()
                    .map(|&i| !(i + k as u64).is_multiple_of(5))
                    .map(u8::from)
                    .collect();
                let status = if boxes {
                    tm_tracker_observe_boxes(
                        tr,
                        t,
                        frame.len(),
                        id.as_ptr(),
                        xy.as_ptr(),
                        null(),
                        null(),
                        b.as_ptr(),
                        present.as_ptr(),
                    )
                } else {
                    tm_tracker_observe(tr, t, frame.len(), id.as_ptr(), xy.as_ptr())
                };
                assert_eq!(status, TM_OK, "frame {k}: {}", last_error());
                let obs: Vec<Observation> = frame
                    .iter()
                    .zip(&present)
                    .map(|(f, &p)| {
                        let o = Observation::new(f.0, f.1);
                        if boxes && p != 0 {
                            o.with_box_2d(f.2)
                        } else {
                            o
                        }
                    })
                    .collect();
                rust.observe(t, &obs).unwrap();

                let (nearest, radius, caps) = match k % 3 {
                    0 => (
                        TM_NEIGHBOURS_ALL,
                        f64::INFINITY,
                        Neighbours {
                            nearest: Some(max_agents - 1),
                            radius: None,
                        },
                    ),
                    1 => (
                        2,
                        f64::INFINITY,
                        Neighbours {
                            nearest: Some(2),
                            radius: None,
                        },
                    ),
                    _ => (
                        TM_NEIGHBOURS_ALL,
                        1.5,
                        Neighbours {
                            nearest: Some(max_agents - 1),
                            radius: Some(1.5),
                        },
                    ),
                };
                let mut got_n = 99;
                assert_eq!(
                    tm_tracker_predict(
                        tr,
                        sess,
                        nearest,
                        radius,
                        ids.as_mut_ptr(),
                        ids.len(),
                        out.as_mut_ptr(),
                        out.len(),
                        &mut got_n,
                    ),
                    TM_OK,
                    "frame {k}: {}",
                    last_error()
                );
                let (want_ids, want) = rust_frame(&rust, &mut session, caps, &mut scene, t_pred);
                assert_eq!(got_n, want_ids.len());
                assert_eq!(&ids[..got_n], &want_ids[..], "{name} frame {k}");
                let got: Vec<u64> = out[..got_n * t_pred * 2]
                    .iter()
                    .map(|v| v.to_bits())
                    .collect();
                assert_eq!(got, want, "{name} frame {k}");
                let mut frame_n = 0;
                assert_eq!(tm_tracker_frame_tracks(tr, &mut frame_n), TM_OK);
                assert_eq!(frame_n, got_n);
                predicted += got_n;
            }
            assert!(predicted > 100, "{predicted}");

            // tm_tracker_clear forgets everything.
            assert_eq!(tm_tracker_clear(tr), TM_OK);
            assert_eq!(tm_tracker_frame_tracks(tr, &mut n), TM_OK);
            assert_eq!(n, 0);
            let mut got_n = 99;
            assert_eq!(
                tm_tracker_predict(
                    tr,
                    sess,
                    TM_NEIGHBOURS_ALL,
                    f64::INFINITY,
                    ids.as_mut_ptr(),
                    0,
                    out.as_mut_ptr(),
                    0,
                    &mut got_n
                ),
                TM_OK
            );
            assert_eq!(got_n, 0);
            // Time may start over after a clear.
            assert_eq!(tm_tracker_observe(tr, 0.0, 0, null(), null()), TM_OK);

            tm_session_free(sess);
            tm_tracker_free(tr);
            tm_model_free(m);
        }
    }
}

/// Null pointers, bad lengths and every refused frame: a status and a
/// message, outputs untouched, the tracker unchanged.
#[test]
fn tracker_errors_are_statuses_and_change_nothing() {
    unsafe {
        let m = load("traj-tiny");
        let i = info(m);
        let t_pred = i.t_pred;
        let mut tr = null_mut();
        assert_eq!(tm_tracker_new(null(), 4, 9, 4, &mut tr), TM_ERR_NULL);
        assert_eq!(tm_tracker_new(m, 4, 9, 4, null_mut()), TM_ERR_NULL);
        assert_eq!(tm_tracker_new(m, 0, 9, 4, &mut tr), TM_ERR_INVALID_ARGUMENT);
        assert!(last_error().contains("capacity"), "{}", last_error());
        assert_eq!(tm_tracker_new(m, 4, 0, 4, &mut tr), TM_ERR_INVALID_ARGUMENT);
        assert_eq!(tm_tracker_new(m, 4, 9, 0, &mut tr), TM_ERR_INVALID_ARGUMENT);
        assert_eq!(
            tm_tracker_new(m, 4, 9, i.max_agents + 1, &mut tr),
            TM_ERR_INVALID_ARGUMENT
        );
        assert!(last_error().contains("max_agents"), "{}", last_error());
        assert_eq!(
            tm_tracker_new(m, usize::MAX, usize::MAX, 4, &mut tr),
            TM_ERR_INVALID_ARGUMENT
        );
        assert!(tr.is_null());
        // History t_obs + 1 and capacity 3 tracks.
        assert_eq!(tm_tracker_new_at_rate(m, 3, 1, 4, &mut tr), TM_OK);
        let mut sess = null_mut();
        assert_eq!(tm_session_new(m, 4, &mut sess), TM_OK);
        let mut dt = 0.0;
        assert_eq!(tm_tracker_dt(tr, &mut dt), TM_OK);
        assert_eq!(tm_tracker_dt(null(), &mut dt), TM_ERR_NULL);
        assert_eq!(tm_tracker_dt(tr, null_mut()), TM_ERR_NULL);
        assert_eq!(tm_tracker_clear(null_mut()), TM_ERR_NULL);
        let mut n = 0;
        assert_eq!(tm_tracker_frame_tracks(null(), &mut n), TM_ERR_NULL);
        assert_eq!(tm_tracker_frame_tracks(tr, null_mut()), TM_ERR_NULL);
        tm_tracker_free(null_mut());

        let ids = [1u64, 2];
        let xy = [0.0, 0.0, 1.0, 1.0];
        for k in 0..9 {
            let t = k as f64 * dt;
            let moved = [0.25 * k as f64, 0.0, 1.0, 1.0 + 0.25 * k as f64];
            assert_eq!(
                tm_tracker_observe(tr, t, 2, ids.as_ptr(), moved.as_ptr()),
                TM_OK
            );
        }
        let t_last = 8.0 * dt;
        let len = 2 * t_pred * 2;
        let predict = |ids_len: usize, out_len: usize| {
            let mut out_ids = [7u64; 4];
            let mut out = vec![7f64; 4 * t_pred * 2];
            let mut n = 99;
            let s = tm_tracker_predict(
                tr,
                sess,
                TM_NEIGHBOURS_ALL,
                f64::INFINITY,
                out_ids.as_mut_ptr(),
                ids_len,
                out.as_mut_ptr(),
                out_len,
                &mut n,
            );
            (s, out_ids, out, n)
        };
        let (status, want_ids, want, want_n) = predict(2, len);
        assert_eq!(status, TM_OK);
        assert_eq!((want_n, &want_ids[..2]), (2, &ids[..]));

        // Bad lengths and NULLs: nothing written.
        for (ids_len, out_len) in [(1, len), (2, len - 1), (0, 0)] {
            let (status, out_ids, out, n) = predict(ids_len, out_len);
            assert_eq!(status, TM_ERR_INVALID_ARGUMENT, "{ids_len} {out_len}");
            assert!(last_error().contains("2 tracks"), "{}", last_error());
            assert!(out_ids.iter().all(|&v| v == 7) && out.iter().all(|&v| v == 7.0) && n == 99);
        }
        let (mut oi, mut o, mut on) = ([0u64; 2], vec![0f64; len], 0usize);
        let p = |tr: *mut tm_tracker,
                 sess: *mut tm_session,
                 oi: *mut u64,
                 o: *mut f64,
                 on: *mut usize,
                 radius: f64| {
            tm_tracker_predict(tr, sess, TM_NEIGHBOURS_ALL, radius, oi, 2, o, len, on)
        };
        assert_eq!(
            p(
                null_mut(),
                sess,
                oi.as_mut_ptr(),
                o.as_mut_ptr(),
                &mut on,
                f64::INFINITY
            ),
            TM_ERR_NULL
        );
        assert_eq!(
            p(
                tr,
                null_mut(),
                oi.as_mut_ptr(),
                o.as_mut_ptr(),
                &mut on,
                f64::INFINITY
            ),
            TM_ERR_NULL
        );
        assert_eq!(
            p(tr, sess, null_mut(), o.as_mut_ptr(), &mut on, f64::INFINITY),
            TM_ERR_NULL
        );
        assert_eq!(
            p(
                tr,
                sess,
                oi.as_mut_ptr(),
                null_mut(),
                &mut on,
                f64::INFINITY
            ),
            TM_ERR_NULL
        );
        assert_eq!(
            p(
                tr,
                sess,
                oi.as_mut_ptr(),
                o.as_mut_ptr(),
                null_mut(),
                f64::INFINITY
            ),
            TM_ERR_NULL
        );
        for radius in [-1.0, f64::NAN, f64::NEG_INFINITY] {
            assert_eq!(
                p(tr, sess, oi.as_mut_ptr(), o.as_mut_ptr(), &mut on, radius),
                TM_ERR_INVALID_ARGUMENT
            );
            assert!(last_error().contains("radius"), "{}", last_error());
        }
        // A session too small for the scenes: the engine's error.
        let mut small = null_mut();
        assert_eq!(tm_session_new(m, 1, &mut small), TM_OK);
        assert_eq!(
            p(
                tr,
                small,
                oi.as_mut_ptr(),
                o.as_mut_ptr(),
                &mut on,
                f64::INFINITY
            ),
            TM_OK
        );
        tm_session_free(small);

        // Refused frames: each a status and a message; the tracker unchanged.
        let later = t_last + dt;
        let four = [1u64, 2, 3, 4];
        let xy3 = [0.0; 6];
        let xy4 = [0.0; 8];
        let mut nan = xy;
        nan[3] = f64::NAN;
        let mut huge = xy;
        huge[0] = 1e39;
        let boxes = [0.0; 8];
        let cases: Vec<(&str, tm_status)> = vec![
            (
                "not after",
                tm_tracker_observe(tr, t_last, 2, ids.as_ptr(), xy.as_ptr()),
            ),
            (
                "not finite",
                tm_tracker_observe(tr, f64::NAN, 2, ids.as_ptr(), xy.as_ptr()),
            ),
            (
                "not finite",
                tm_tracker_observe(tr, later, 2, ids.as_ptr(), nan.as_ptr()),
            ),
            (
                "overflows float32",
                tm_tracker_observe(tr, later, 2, ids.as_ptr(), huge.as_ptr()),
            ),
            (
                "more than once",
                tm_tracker_observe(tr, later, 2, [5u64, 5].as_ptr(), xy.as_ptr()),
            ),
            (
                "capacity",
                tm_tracker_observe(tr, later, 3, [5u64, 6, 7].as_ptr(), xy3.as_ptr()),
            ),
            (
                "at most 3",
                tm_tracker_observe(tr, later, 4, four.as_ptr(), xy4.as_ptr()),
            ),
            (
                "box_2d",
                tm_tracker_observe_boxes(
                    tr,
                    later,
                    2,
                    ids.as_ptr(),
                    xy.as_ptr(),
                    null(),
                    null(),
                    boxes.as_ptr(),
                    null(),
                ),
            ),
            (
                "box_3d",
                tm_tracker_observe_boxes(
                    tr,
                    later,
                    2,
                    ids.as_ptr(),
                    xy.as_ptr(),
                    boxes.as_ptr(),
                    [0u8, 1].as_ptr(),
                    null(),
                    null(),
                ),
            ),
            (
                "`ids`",
                tm_tracker_observe(tr, later, 2, null(), xy.as_ptr()),
            ),
            (
                "`xy`",
                tm_tracker_observe(tr, later, 2, ids.as_ptr(), null()),
            ),
            (
                "`tracker`",
                tm_tracker_observe(null_mut(), later, 2, ids.as_ptr(), xy.as_ptr()),
            ),
        ];
        for (what, status) in cases {
            let want_status = if what.starts_with('`') {
                TM_ERR_NULL
            } else {
                TM_ERR_INVALID_ARGUMENT
            };
            assert_eq!(status, want_status, "{what}: {}", last_error());
            let (status, out_ids, out, n) = predict(2, len);
            assert_eq!(status, TM_OK);
            assert_eq!(
                (n, out_ids, out.clone()),
                (want_n, want_ids, want.clone()),
                "{what}: the tracker changed"
            );
        }
        // The box cases' messages name the cue the model lacks.
        assert_eq!(
            tm_tracker_observe_boxes(
                tr,
                later,
                2,
                ids.as_ptr(),
                xy.as_ptr(),
                null(),
                null(),
                boxes.as_ptr(),
                null()
            ),
            TM_ERR_INVALID_ARGUMENT
        );
        assert!(
            last_error().contains("box_2d") && last_error().contains("does not have"),
            "{}",
            last_error()
        );

        // A full history: observed three times per step, a history of t_obs + 1 overflows.
        let mut ok = 0;
        let mut status = TM_OK;
        for k in 1..=3 * i.t_obs {
            status = tm_tracker_observe(
                tr,
                t_last + k as f64 * dt / 3.0,
                2,
                ids.as_ptr(),
                xy.as_ptr(),
            );
            if status != TM_OK {
                break;
            }
            ok += 1;
        }
        assert_eq!(status, TM_ERR_INVALID_ARGUMENT, "{ok} frames");
        assert!(last_error().contains("history"), "{}", last_error());

        tm_session_free(sess);
        tm_tracker_free(tr);
        tm_model_free(m);
    }
}

/// Every cue through `tm_tracker_observe_cues` (jta-tiny: both boxes and
/// both poses, some boxes and joints missing, one frame without 2D poses)
/// equals the Rust tracker fed the same observations, bit for bit; a pose
/// for a model without one, or a non-finite joint, is refused.
#[test]
fn tracker_takes_every_cue() {
    use transmotion::{Model, Neighbours, Observation, Tracker, TrackerCapacity};
    unsafe {
        let m = load("jta-tiny");
        let i = info(m);
        let (t_pred, joints) = (i.t_pred, i.joints);
        let max_agents = 6;
        let mut tr = null_mut();
        assert_eq!(tm_tracker_new_at_rate(m, 8, 1, max_agents, &mut tr), TM_OK);
        let mut sess = null_mut();
        assert_eq!(tm_session_new(m, max_agents, &mut sess), TM_OK);
        let model = Model::load(weights("jta-tiny").to_str().unwrap()).unwrap();
        let c = model.config();
        let mut rust = Tracker::new(c, TrackerCapacity::at_rate(c, 8, 1)).unwrap();
        let mut session = model.session(max_agents).unwrap();
        let mut scene = rust.scene();
        let caps = Neighbours {
            nearest: Some(max_agents - 1),
            radius: None,
        };
        let (mut ids, mut out) = (vec![0u64; 8], vec![0f64; 8 * t_pred * 2]);
        for k in 0..30 {
            let frame = feed_frame(k);
            let n = frame.len();
            let t = k as f64 * c.dt;
            let id: Vec<u64> = frame.iter().map(|f| f.0).collect();
            let xy: Vec<f64> = frame.iter().flat_map(|f| f.1).collect();
            let b2: Vec<f64> = frame.iter().flat_map(|f| f.2).collect();
            let b3: Vec<f64> = frame
                .iter()
                .flat_map(|f| [1.75, 0.625, 0.5, 0.125 * f.1[0]])
                .collect();
            let b3_present: Vec<u8> = (0..n).map(|o| u8::from((o + k) % 3 != 0)).collect();
            let joint = |o: usize, j: usize| {
                let p = frame[o].1;
                [
                    p[0] + 0.03125 * j as f64,
                    p[1] - 0.0625 * j as f64,
                    0.078125 * j as f64,
                ]
            };
            let p3: Vec<f64> = (0..n)
                .flat_map(|o| (0..joints).flat_map(move |j| joint(o, j)))
                .collect();
            let p3_present: Vec<u8> = (0..n * joints)
                .map(|p| u8::from((p + k) % 7 != 0))
                .collect();
            let p2: Vec<f64> = (0..n)
                .flat_map(|o| {
                    (0..joints).flat_map(move |j| [300.0 + j as f64 + o as f64, 200.0 - k as f64])
                })
                .collect();
            let with_2d = k % 4 != 1;
            let cues = tm_frame_cues {
                box_3d: b3.as_ptr(),
                box_3d_present: b3_present.as_ptr(),
                box_2d: b2.as_ptr(),
                box_2d_present: null(),
                pose_3d: p3.as_ptr(),
                pose_3d_present: p3_present.as_ptr(),
                pose_2d: if with_2d { p2.as_ptr() } else { null() },
                pose_2d_present: null(),
            };
            assert_eq!(
                tm_tracker_observe_cues(tr, t, n, id.as_ptr(), xy.as_ptr(), &cues),
                TM_OK,
                "frame {k}: {}",
                last_error()
            );
            let poses_3d: Vec<Vec<Option<[f64; 3]>>> = (0..n)
                .map(|o| {
                    (0..joints)
                        .map(|j| (p3_present[o * joints + j] != 0).then(|| joint(o, j)))
                        .collect()
                })
                .collect();
            let poses_2d: Vec<Vec<Option<[f64; 2]>>> = (0..n)
                .map(|o| {
                    (0..joints)
                        .map(|j| Some([p2[(o * joints + j) * 2], p2[(o * joints + j) * 2 + 1]]))
                        .collect()
                })
                .collect();
            let obs: Vec<Observation> = (0..n)
                .map(|o| {
                    let mut ob = Observation::new(id[o], frame[o].1)
                        .with_box_2d(frame[o].2)
                        .with_pose_3d(&poses_3d[o]);
                    if b3_present[o] != 0 {
                        ob = ob.with_box_3d([
                            b3[4 * o],
                            b3[4 * o + 1],
                            b3[4 * o + 2],
                            b3[4 * o + 3],
                        ]);
                    }
                    if with_2d {
                        ob = ob.with_pose_2d(&poses_2d[o]);
                    }
                    ob
                })
                .collect();
            rust.observe(t, &obs).unwrap();
            let mut got_n = 0;
            assert_eq!(
                tm_tracker_predict(
                    tr,
                    sess,
                    TM_NEIGHBOURS_ALL,
                    f64::INFINITY,
                    ids.as_mut_ptr(),
                    ids.len(),
                    out.as_mut_ptr(),
                    out.len(),
                    &mut got_n,
                ),
                TM_OK
            );
            let (want_ids, want) = rust_frame(&rust, &mut session, caps, &mut scene, t_pred);
            assert_eq!(&ids[..got_n], &want_ids[..]);
            let got: Vec<u64> = out[..got_n * t_pred * 2]
                .iter()
                .map(|v| v.to_bits())
                .collect();
            assert_eq!(got, want, "jta-tiny frame {k}");
        }
        // A non-finite joint: refused, naming the joint.
        let later = 30.0 * 0.4 + 1.0;
        let id = [100u64];
        let xy = [0.0, 0.0];
        let mut pose = vec![0.0; joints * 3];
        pose[3 * 4 + 1] = f64::NAN;
        let cues = tm_frame_cues {
            pose_3d: pose.as_ptr(),
            ..no_cues()
        };
        assert_eq!(
            tm_tracker_observe_cues(tr, later, 1, id.as_ptr(), xy.as_ptr(), &cues),
            TM_ERR_INVALID_ARGUMENT
        );
        assert!(last_error().contains("pose_3d joint 4"), "{}", last_error());
        assert_eq!(
            tm_tracker_observe_cues(tr, later, 1, id.as_ptr(), xy.as_ptr(), null()),
            TM_OK
        );
        tm_session_free(sess);
        tm_tracker_free(tr);
        tm_model_free(m);

        // A pose for a model without poses: refused, the tracker unchanged.
        let m = load("traj-tiny");
        let mut tr = null_mut();
        assert_eq!(tm_tracker_new_at_rate(m, 4, 1, 4, &mut tr), TM_OK);
        let pose = vec![0.0; joints * 3];
        let cues = tm_frame_cues {
            pose_3d: pose.as_ptr(),
            ..no_cues()
        };
        assert_eq!(
            tm_tracker_observe_cues(tr, 0.0, 1, id.as_ptr(), xy.as_ptr(), &cues),
            TM_ERR_INVALID_ARGUMENT
        );
        assert!(
            last_error().contains("pose_3d") && last_error().contains("does not have"),
            "{}",
            last_error()
        );
        let mut n = 9;
        assert_eq!(tm_tracker_frame_tracks(tr, &mut n), TM_OK);
        assert_eq!(n, 0);
        let cues = tm_frame_cues {
            pose_2d: pose.as_ptr(),
            ..no_cues()
        };
        assert_eq!(
            tm_tracker_observe_cues(tr, 0.0, 1, id.as_ptr(), xy.as_ptr(), &cues),
            TM_ERR_INVALID_ARGUMENT
        );
        assert!(last_error().contains("pose_2d"), "{}", last_error());
        tm_tracker_free(tr);
        tm_model_free(m);
    }
}

fn no_cues() -> tm_frame_cues {
    tm_frame_cues {
        box_3d: null(),
        box_3d_present: null(),
        box_2d: null(),
        box_2d_present: null(),
        pose_3d: null(),
        pose_3d_present: null(),
        pose_2d: null(),
        pose_2d_present: null(),
    }
}
