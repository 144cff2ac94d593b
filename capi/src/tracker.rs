//! `tm_tracker_*`: the engine's [`Tracker`] behind the C ABI (the header's
//! TRACKER section). A `tm_tracker` is fed one frame at a time
//! (`tm_tracker_observe`) and predicts every track of the latest frame in one
//! call (`tm_tracker_predict`): one preallocated [`Scene`] per primary, filled
//! with eval's neighbour rule (`Tracker::fill_scene_with`), then one
//! `Session::predict_batch` over them. Every buffer is allocated in
//! `tm_tracker_new*`; observing and predicting never allocate
//! (`tests/tracker_no_alloc.rs`), except for the message of an error.

use crate::{boundary, invalid, non_null, ptr_mut, ptr_ref, tm_model, tm_session, tm_status, Fail};
use transmotion::{Config, Cue, Error, Neighbours, Observation, Scene, Tracker, TrackerCapacity};

/// `nearest` for no cap on the neighbour count (`TM_NEIGHBOURS_ALL` in the header).
pub const TM_NEIGHBOURS_ALL: usize = usize::MAX;

/// The longest decimal track id (`u64::MAX`): what each preallocated scene
/// agent's id is grown to.
const LONGEST_ID: &str = "18446744073709551615";

/// A tracker, with everything one frame's predictions use.
pub struct tm_tracker {
    tracker: Tracker,
    /// `[tracks]` scenes, one per possible primary of a frame, each grown to
    /// `scene_agents` agents with every cue: refilling them never allocates.
    scenes: Vec<Scene>,
    /// The most agents in one scene: the primary and its neighbours.
    scene_agents: usize,
    t_pred: usize,
    /// The frame being observed, `[tracks]` (kept empty between calls: its
    /// memory is lent to each call's observations, [`recycle`]).
    observations: Vec<Observation<'static>>,
    /// Joints per pose.
    joints: usize,
    /// `[tracks × joints]` the frame's 3D and 2D poses, per observation.
    pose_3d: Vec<Option<[f64; 3]>>,
    pose_2d: Vec<Option<[f64; 2]>>,
    /// `[tracks × t_pred]` the predictions, copied out only on success.
    world: Vec<[f64; 2]>,
}

/// A scene of `config`'s shape grown to `agents` agents, then cleared.
fn grown_scene(config: &Config, agents: usize) -> Scene {
    let mut scene = Scene::for_config(config);
    for _ in 0..agents {
        scene.add_agent(LONGEST_ID);
    }
    scene.clear();
    scene
}

unsafe fn new_tracker(
    model: *const tm_model,
    capacity: impl FnOnce(&Config) -> TrackerCapacity,
    max_agents: usize,
    out: *mut *mut tm_tracker,
) -> tm_status {
    boundary(|| {
        let model = ptr_ref(model, "model")?;
        let out = ptr_mut(out, "out")?;
        let config = model.model.config();
        if max_agents == 0 || max_agents > config.person_rows {
            return Err(invalid(format!(
                "max_agents must be 1..={} (the model's person table), got {max_agents}",
                config.person_rows
            )));
        }
        let capacity = capacity(config);
        let tracker = Tracker::new(config, capacity)?;
        let tracks = capacity.tracks;
        let scene_agents = max_agents.min(tracks);
        let t_pred = config.t_pred;
        let world = tracks
            .checked_mul(t_pred)
            .ok_or_else(|| invalid(format!("tracker capacity of {tracks} tracks is too large")))?;
        // Poses are kept for models that have them.
        let poses = |cue| {
            if config.has_cue(cue) {
                tracks * config.joints
            } else {
                0
            }
        };
        let (pose_3d, pose_2d) = (poses(Cue::Pose3d), poses(Cue::Pose2d));
        let scenes = (0..tracks)
            .map(|_| grown_scene(config, scene_agents))
            .collect();
        *out = Box::into_raw(Box::new(tm_tracker {
            tracker,
            scenes,
            scene_agents,
            t_pred,
            observations: Vec::with_capacity(tracks),
            joints: config.joints,
            pose_3d: vec![None; pose_3d],
            pose_2d: vec![None; pose_2d],
            world: vec![[0.0; 2]; world],
        }));
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_tracker_new(
    model: *const tm_model,
    tracks: usize,
    history: usize,
    max_agents: usize,
    out: *mut *mut tm_tracker,
) -> tm_status {
    new_tracker(
        model,
        |_| TrackerCapacity { tracks, history },
        max_agents,
        out,
    )
}

#[no_mangle]
pub unsafe extern "C" fn tm_tracker_new_at_rate(
    model: *const tm_model,
    tracks: usize,
    per_step: usize,
    max_agents: usize,
    out: *mut *mut tm_tracker,
) -> tm_status {
    new_tracker(
        model,
        |c| TrackerCapacity::at_rate(c, tracks, per_step),
        max_agents,
        out,
    )
}

#[no_mangle]
pub unsafe extern "C" fn tm_tracker_free(tracker: *mut tm_tracker) {
    if !tracker.is_null() {
        // SAFETY: a non-null `tracker` came from `tm_tracker_new*`
        // (Box::into_raw) and is freed once, as the header requires.
        let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            drop(Box::from_raw(tracker))
        }));
    }
}

#[no_mangle]
pub unsafe extern "C" fn tm_tracker_clear(tracker: *mut tm_tracker) -> tm_status {
    boundary(|| {
        ptr_mut(tracker, "tracker")?.tracker.clear();
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_tracker_dt(tracker: *const tm_tracker, out: *mut f64) -> tm_status {
    boundary(|| {
        let tracker = ptr_ref(tracker, "tracker")?;
        *ptr_mut(out, "out")? = tracker.tracker.dt();
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_tracker_frame_tracks(
    tracker: *const tm_tracker,
    out: *mut usize,
) -> tm_status {
    boundary(|| {
        let tracker = ptr_ref(tracker, "tracker")?;
        *ptr_mut(out, "out")? = tracker.tracker.frame_tracks().len();
        Ok(())
    })
}

/// `n` elements at `p`, or None where `p` is NULL.
///
/// SAFETY (of the caller): a non-null `p` points to `n` readable `T`s, not
/// written during the call.
unsafe fn optional<'a, T>(p: *const T, n: usize) -> Option<&'a [T]> {
    // SAFETY: as the caller promises; NULL is handled here.
    (!p.is_null()).then(|| unsafe { std::slice::from_raw_parts(p, n) })
}

/// The optional cues of one frame's `n` observations (`tm_frame_cues` in
/// the header): each array NULL when the frame gives none of that cue; each
/// mask NULL when every box (every joint) the array holds is present.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct tm_frame_cues {
    pub box_3d: *const f64,
    pub box_3d_present: *const u8,
    pub box_2d: *const f64,
    pub box_2d_present: *const u8,
    pub pose_3d: *const f64,
    pub pose_3d_present: *const u8,
    pub pose_2d: *const f64,
    pub pose_2d_present: *const u8,
}

const NO_CUES: tm_frame_cues = tm_frame_cues {
    box_3d: std::ptr::null(),
    box_3d_present: std::ptr::null(),
    box_2d: std::ptr::null(),
    box_2d_present: std::ptr::null(),
    pose_3d: std::ptr::null(),
    pose_3d_present: std::ptr::null(),
    pose_2d: std::ptr::null(),
    pose_2d_present: std::ptr::null(),
};

/// One cue of a frame's observations: `[n × points × C]` values and
/// `[n × points]` presence flags (None: all present).
struct Values<'a> {
    values: &'a [f64],
    present: Option<&'a [u8]>,
}

impl Values<'_> {
    /// Point `p` (observation × points + joint) as `C` values, or None where missing.
    fn get<const C: usize>(&self, p: usize) -> Option<[f64; C]> {
        if self.present.is_some_and(|m| m[p] == 0) {
            return None;
        }
        let mut v = [0.0; C];
        v.copy_from_slice(&self.values[C * p..C * (p + 1)]);
        Some(v)
    }
}

/// A cue's values and mask for `points` points of `channels` values, where given.
///
/// SAFETY (of the caller): a non-null `values` points to `points × channels`
/// readable doubles and a non-null `present` to `points` flags.
unsafe fn values<'a>(
    values: *const f64,
    present: *const u8,
    points: usize,
    channels: usize,
) -> Option<Values<'a>> {
    // SAFETY: as the caller promises.
    unsafe {
        optional(values, points * channels).map(|values| Values {
            values,
            present: optional(present, points),
        })
    }
}

/// The vector's memory for observations of another lifetime (empty):
/// collecting a `vec::IntoIter` in place reuses its allocation, so lending
/// the tracker's one buffer to each frame allocates nothing
/// (`tests/tracker_no_alloc.rs` checks).
fn recycle<'a>(mut v: Vec<Observation<'_>>) -> Vec<Observation<'a>> {
    v.clear();
    v.into_iter()
        .map(|_| unreachable!("the vector is empty"))
        .collect()
}

/// Takes a frame of `n` observations with the cues of `cues`.
unsafe fn observe_frame(
    tracker: *mut tm_tracker,
    t: f64,
    n: usize,
    ids: *const u64,
    xy: *const f64,
    cues: &tm_frame_cues,
) -> tm_status {
    boundary(|| {
        let tr = ptr_mut(tracker, "tracker")?;
        if n > 0 {
            non_null(ids, "ids")?;
            non_null(xy, "xy")?;
        }
        let tracks = tr.tracker.capacity().tracks;
        if n > tracks {
            return Err(invalid(format!(
                "the frame has {n} observations, the tracker holds at most {tracks} tracks"
            )));
        }
        let joints = tr.joints;
        // Every size below is at most tracks × joints × 3, which the
        // tracker's own buffers bound.
        //
        // SAFETY: the caller passes `n` ids and `2n` coordinates at `ids` and
        // `xy` (non-null when n > 0, checked), and at each non-null cue
        // pointer of `cues` the values and flags the header documents.
        let (ids, xy, box_3d, box_2d, pose_3d, pose_2d) = unsafe {
            (
                optional(ids, n).unwrap_or(&[]),
                optional(xy, 2 * n).unwrap_or(&[]),
                values(cues.box_3d, cues.box_3d_present, n, 4),
                values(cues.box_2d, cues.box_2d_present, n, 4),
                values(cues.pose_3d, cues.pose_3d_present, n * joints, 3),
                values(cues.pose_2d, cues.pose_2d_present, n * joints, 2),
            )
        };
        let tm_tracker {
            tracker,
            observations,
            pose_3d: pose_3d_buffer,
            pose_2d: pose_2d_buffer,
            ..
        } = tr;
        if let Some(pose) = &pose_3d {
            for (p, slot) in pose_3d_buffer.iter_mut().take(n * joints).enumerate() {
                *slot = pose.get::<3>(p);
            }
        }
        if let Some(pose) = &pose_2d {
            for (p, slot) in pose_2d_buffer.iter_mut().take(n * joints).enumerate() {
                *slot = pose.get::<2>(p);
            }
        }
        // A pose the model has no cue for has no buffer: it is given as an
        // empty pose, which the tracker refuses (`CueNotInModel`).
        let (refuse_3d, refuse_2d) = (pose_3d_buffer.is_empty(), pose_2d_buffer.is_empty());
        let mut frame = recycle(std::mem::take(observations));
        frame.extend((0..n).map(|i| Observation {
            id: ids[i],
            xy: [xy[2 * i], xy[2 * i + 1]],
            box_3d: box_3d.as_ref().and_then(|b| b.get::<4>(i)),
            box_2d: box_2d.as_ref().and_then(|b| b.get::<4>(i)),
            pose_3d: pose_3d.as_ref().map(|_| {
                if refuse_3d {
                    &[][..]
                } else {
                    &pose_3d_buffer[i * joints..(i + 1) * joints]
                }
            }),
            pose_2d: pose_2d.as_ref().map(|_| {
                if refuse_2d {
                    &[][..]
                } else {
                    &pose_2d_buffer[i * joints..(i + 1) * joints]
                }
            }),
        }));
        // All or nothing: a refused frame leaves the tracker as it was.
        let result = tracker.observe(t, &frame);
        *observations = recycle(frame);
        result.map_err(|e| Fail::from(Error::from(e)))
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_tracker_observe(
    tracker: *mut tm_tracker,
    t: f64,
    n: usize,
    ids: *const u64,
    xy: *const f64,
) -> tm_status {
    observe_frame(tracker, t, n, ids, xy, &NO_CUES)
}

#[no_mangle]
pub unsafe extern "C" fn tm_tracker_observe_boxes(
    tracker: *mut tm_tracker,
    t: f64,
    n: usize,
    ids: *const u64,
    xy: *const f64,
    box_3d: *const f64,
    box_3d_present: *const u8,
    box_2d: *const f64,
    box_2d_present: *const u8,
) -> tm_status {
    let cues = tm_frame_cues {
        box_3d,
        box_3d_present,
        box_2d,
        box_2d_present,
        ..NO_CUES
    };
    observe_frame(tracker, t, n, ids, xy, &cues)
}

#[no_mangle]
pub unsafe extern "C" fn tm_tracker_observe_cues(
    tracker: *mut tm_tracker,
    t: f64,
    n: usize,
    ids: *const u64,
    xy: *const f64,
    cues: *const tm_frame_cues,
) -> tm_status {
    // SAFETY: a non-null `cues` points to a readable tm_frame_cues (header).
    match unsafe { cues.as_ref() } {
        Some(cues) => observe_frame(tracker, t, n, ids, xy, cues),
        None => observe_frame(tracker, t, n, ids, xy, &NO_CUES),
    }
}

/// eval's neighbour caps from C: `nearest` (`usize::MAX`: none) and
/// `radius` (+infinity: none; NaN or negative is the tracker's error).
fn neighbours(nearest: usize, radius: f64, most_agents: usize) -> Neighbours {
    // Capped at the agents a scene may hold, as eval caps at the person table.
    let table = most_agents.saturating_sub(1);
    Neighbours {
        nearest: Some(nearest.min(table)),
        radius: (radius != f64::INFINITY).then_some(radius),
    }
}

#[no_mangle]
pub unsafe extern "C" fn tm_tracker_predict(
    tracker: *mut tm_tracker,
    session: *mut tm_session,
    nearest: usize,
    radius: f64,
    out_ids: *mut u64,
    ids_len: usize,
    out: *mut f64,
    out_len: usize,
    out_n: *mut usize,
) -> tm_status {
    boundary(|| {
        let tr = ptr_mut(tracker, "tracker")?;
        let session = &mut ptr_mut(session, "session")?.session;
        non_null(out_ids, "out_ids")?;
        non_null(out, "out")?;
        let out_n = ptr_mut(out_n, "out_n")?;
        let frame = tr.tracker.frame_tracks();
        let n = frame.len();
        let need = n * tr.t_pred;
        if ids_len < n || out_len < need * 2 {
            return Err(invalid(format!(
                "the frame has {n} tracks: out_ids needs {n} (got {ids_len}), out needs {} doubles (got {out_len})",
                need * 2
            )));
        }
        if session.model().config().t_pred != tr.t_pred {
            return Err(invalid(format!(
                "the session's model predicts {} frames, the tracker's {}",
                session.model().config().t_pred,
                tr.t_pred
            )));
        }
        let most = tr
            .scene_agents
            .min(session.max_agents())
            .min(session.model().config().person_rows);
        let caps = neighbours(nearest, radius, most);
        for (&id, scene) in frame.iter().zip(&mut tr.scenes) {
            tr.tracker
                .fill_scene_with(id, caps, scene)
                .map_err(Error::from)?;
        }
        session.predict_batch(&tr.scenes[..n], &mut tr.world[..need])?;
        // Success: only now are the caller's buffers written.
        // SAFETY: the caller passes `ids_len >= n` writable ids at `out_ids`
        // and `out_len >= 2·need` writable doubles at `out` (both checked
        // non-null and long enough above), not aliased during the call.
        let (ids, positions) = unsafe {
            (
                std::slice::from_raw_parts_mut(out_ids, n),
                std::slice::from_raw_parts_mut(out, need * 2),
            )
        };
        ids.copy_from_slice(frame);
        for (o, w) in positions.chunks_exact_mut(2).zip(&tr.world[..need]) {
            o.copy_from_slice(w);
        }
        *out_n = n;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn caps_are_eval_s_rule_within_the_table() {
        let all = neighbours(usize::MAX, f64::INFINITY, 64);
        assert_eq!((all.nearest, all.radius), (Some(63), None));
        let capped = neighbours(4, 2.5, 64);
        assert_eq!((capped.nearest, capped.radius), (Some(4), Some(2.5)));
        assert_eq!(neighbours(100, -1.0, 8).nearest, Some(7));
        assert_eq!(neighbours(3, f64::NAN, 1).nearest, Some(0));
    }
}
