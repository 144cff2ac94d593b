//! `tm_tracker_*`: the engine's [`Tracker`] behind the C ABI (the header's
//! TRACKER section). A `tm_tracker` is fed one frame at a time
//! (`tm_tracker_observe`) and predicts every track of the latest frame in one
//! call (`tm_tracker_predict`): one preallocated [`Scene`] per primary, filled
//! with eval's neighbour rule (`Tracker::fill_scene_with`), then one
//! `Session::predict_batch` over them. Every buffer is allocated in
//! `tm_tracker_new*`; observing and predicting never allocate
//! (`tests/tracker_no_alloc.rs`), except for the message of an error.

use crate::{boundary, invalid, non_null, ptr_mut, ptr_ref, tm_model, tm_session, tm_status, Fail};
use transmotion::{Config, Error, Neighbours, Observation, Scene, Tracker, TrackerCapacity};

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
    /// `[tracks]` the frame being observed (boxes are owned values, so the
    /// observations borrow nothing: `'static`).
    observations: Vec<Observation<'static>>,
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
        let scenes = (0..tracks)
            .map(|_| grown_scene(config, scene_agents))
            .collect();
        *out = Box::into_raw(Box::new(tm_tracker {
            tracker,
            scenes,
            scene_agents,
            t_pred,
            observations: Vec::with_capacity(tracks),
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

/// One frame's boxes of one kind: `[n × 4]` values and `[n]` presence flags
/// (NULL: every box present).
struct Boxes<'a> {
    values: &'a [f64],
    present: Option<&'a [u8]>,
}

impl Boxes<'_> {
    fn get(&self, i: usize) -> Option<[f64; 4]> {
        if self.present.is_some_and(|p| p[i] == 0) {
            return None;
        }
        let v = &self.values[4 * i..4 * i + 4];
        Some([v[0], v[1], v[2], v[3]])
    }
}

#[no_mangle]
pub unsafe extern "C" fn tm_tracker_observe(
    tracker: *mut tm_tracker,
    t: f64,
    n: usize,
    ids: *const u64,
    xy: *const f64,
) -> tm_status {
    tm_tracker_observe_boxes(
        tracker,
        t,
        n,
        ids,
        xy,
        std::ptr::null(),
        std::ptr::null(),
        std::ptr::null(),
        std::ptr::null(),
    )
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
        let doubled = n * 2; // n <= tracks, which the tracker's buffers bound
                             // SAFETY: the caller passes `n` ids and `2n` coordinates at `ids` and
                             // `xy` (non-null when n > 0, checked), and, where non-null, `4n`
                             // values and `n` flags at each box pointer (header).
        let (ids, xy, boxes) = unsafe {
            let ids = optional(ids, n).unwrap_or(&[]);
            let xy = optional(xy, doubled).unwrap_or(&[]);
            let boxes =
                [(box_3d, box_3d_present), (box_2d, box_2d_present)].map(|(values, present)| {
                    optional(values, 4 * n).map(|values| Boxes {
                        values,
                        present: optional(present, n),
                    })
                });
            (ids, xy, boxes)
        };
        let [box_3d, box_2d] = boxes;
        tr.observations.clear();
        tr.observations.extend((0..n).map(|i| Observation {
            id: ids[i],
            xy: [xy[2 * i], xy[2 * i + 1]],
            box_3d: box_3d.as_ref().and_then(|b| b.get(i)),
            box_2d: box_2d.as_ref().and_then(|b| b.get(i)),
            pose_3d: None,
            pose_2d: None,
        }));
        // All or nothing: a refused frame leaves the tracker as it was.
        let result = tr.tracker.observe(t, &tr.observations);
        tr.observations.clear();
        result.map_err(|e| Fail::from(Error::from(e)))
    })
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
