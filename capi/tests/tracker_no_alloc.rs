//! `tm_tracker_observe`, `_observe_boxes`, `_observe_cues` and `tm_tracker_predict`
//! allocate nothing once the tracker and the session exist: frame after
//! frame, tracks coming and going, uncapped and capped neighbours, under a
//! counting global allocator (its own test binary: a global allocator is per
//! binary). Only a refused call allocates: the message of its error.

use std::ffi::CString;
use std::ptr::{null, null_mut};
use transmotion_capi::tm_status::*;
use transmotion_capi::*;

// The root suite's counting allocator (a global allocator is per binary).
#[path = "../../tests/common/counting.rs"]
mod counting;
use counting::{allocations, Counting};

#[global_allocator]
static GLOBAL: Counting = Counting;

fn weights(name: &str) -> CString {
    CString::new(format!(
        "{}/../tests/fixtures/{name}.weights.safetensors",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
}

/// One frame of the feed: ids, xy, boxes, box presence, poses, joint presence.
type Frame = (Vec<u64>, Vec<f64>, Vec<f64>, Vec<u8>, Vec<f64>, Vec<u8>);

#[test]
fn observing_and_predicting_frames_do_not_allocate() {
    // 0: positions (tm_tracker_observe); 1: 2D boxes (_observe_boxes);
    // 2: boxes and poses (_observe_cues).
    for (name, mode) in [("traj-tiny", 0), ("jrdb-tiny", 1), ("jta-tiny", 2)] {
        unsafe {
            let mut m = null_mut();
            assert_eq!(tm_model_load(weights(name).as_ptr(), &mut m), TM_OK);
            let mut info = tm_model_info::default();
            assert_eq!(tm_model_info_get(m, &mut info), TM_OK);
            let t_pred = info.t_pred;
            let tracks = 12;
            let mut tr = null_mut();
            // Twice per step: frames at dt / 2.
            assert_eq!(tm_tracker_new_at_rate(m, tracks, 2, 8, &mut tr), TM_OK);
            let mut sess = null_mut();
            assert_eq!(tm_session_new(m, 8, &mut sess), TM_OK);
            let mut dt = 0.0;
            assert_eq!(tm_tracker_dt(tr, &mut dt), TM_OK);

            // The feed, made before counting: 10 pedestrians, each away for
            // 20 frames in every 60.
            let frames = 150;
            let feed: Vec<Frame> = (0..frames)
                .map(|f| {
                    let present: Vec<usize> = (0..10).filter(|p| (f / 20 + p) % 3 != 0).collect();
                    let ids = present.iter().map(|&p| 1000 + 37 * p as u64).collect();
                    let xy = present
                        .iter()
                        .flat_map(|&p| {
                            let s = f as f64 * 0.05 + p as f64;
                            [s.cos() * 3.0 + p as f64, s * 0.5]
                        })
                        .collect();
                    let b = present
                        .iter()
                        .flat_map(|&p| [100.0 + p as f64, 50.0, 40.0, 90.0 + f as f64])
                        .collect();
                    let mask = present
                        .iter()
                        .map(|&p| u8::from((p + f) % 4 != 0))
                        .collect();
                    let joints = info.joints;
                    let pose = present
                        .iter()
                        .flat_map(|&p| {
                            (0..joints).flat_map(move |j| [j as f64 * 0.1, p as f64, 1.0])
                        })
                        .collect();
                    let pose_mask = (0..present.len() * joints)
                        .map(|q| u8::from((q + f) % 5 != 0))
                        .collect();
                    (ids, xy, b, mask, pose, pose_mask)
                })
                .collect();
            let mut out_ids = vec![0u64; tracks];
            let mut out = vec![0f64; tracks * t_pred * 2];

            let (mut predicted, mut most) = (0, 0);
            let counted = allocations(|| {
                for (f, (ids, xy, b, mask, pose, pose_mask)) in feed.iter().enumerate() {
                    let t = f as f64 * dt / 2.0;
                    let cues = tm_frame_cues {
                        box_3d: b.as_ptr(),
                        box_3d_present: null(),
                        box_2d: b.as_ptr(),
                        box_2d_present: mask.as_ptr(),
                        pose_3d: pose.as_ptr(),
                        pose_3d_present: pose_mask.as_ptr(),
                        pose_2d: if f % 2 == 0 { pose.as_ptr() } else { null() },
                        pose_2d_present: null(),
                    };
                    let status = if mode == 2 {
                        tm_tracker_observe_cues(tr, t, ids.len(), ids.as_ptr(), xy.as_ptr(), &cues)
                    } else if mode == 1 {
                        tm_tracker_observe_boxes(
                            tr,
                            t,
                            ids.len(),
                            ids.as_ptr(),
                            xy.as_ptr(),
                            null(),
                            null(),
                            b.as_ptr(),
                            mask.as_ptr(),
                        )
                    } else {
                        tm_tracker_observe(tr, t, ids.len(), ids.as_ptr(), xy.as_ptr())
                    };
                    assert_eq!(status, TM_OK);
                    let (nearest, radius) = match f % 3 {
                        0 => (TM_NEIGHBOURS_ALL, f64::INFINITY),
                        1 => (3, f64::INFINITY),
                        _ => (TM_NEIGHBOURS_ALL, 2.0),
                    };
                    let mut n = 0;
                    let status = tm_tracker_predict(
                        tr,
                        sess,
                        nearest,
                        radius,
                        out_ids.as_mut_ptr(),
                        out_ids.len(),
                        out.as_mut_ptr(),
                        out.len(),
                        &mut n,
                    );
                    assert_eq!(status, TM_OK);
                    assert_eq!(out_ids[..n], ids[..]);
                    predicted += n;
                    most = most.max(n);
                }
            });
            assert_eq!(
                counted, 0,
                "{name}: {counted} allocations in {frames} frames"
            );
            assert!(
                predicted > 500 && most >= 6,
                "{name}: {predicted} predicted, {most} at most"
            );
            println!("{name}: {frames} frames, {predicted} predictions (up to {most} a frame), {counted} allocations");

            tm_session_free(sess);
            tm_tracker_free(tr);
            tm_model_free(m);
        }
    }
}
