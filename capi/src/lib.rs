//! C ABI of the transmotion engine. `include/transmotion.h` is the contract
//! (hand-written; `tests/header.rs` checks every prototype, enum and struct
//! there against the declarations in this file, and that the built library
//! exports each function).
//!
//! Conventions at every entry point:
//! - every pointer is checked for NULL (`TM_ERR_NULL`);
//! - the body runs under `catch_unwind`: a panic never crosses into C, it
//!   becomes `TM_ERR_PANIC`;
//! - a failure stores its message in a per-thread buffer read by
//!   `tm_last_error()`; success leaves that buffer unchanged;
//! - an output parameter is written only on success.
//!
//! Thread safety: a `tm_model` is immutable and may be shared by any number of
//! threads; a `tm_session`, `tm_scene` or `tm_attention` must be used by one
//! thread at a time.

// The C names are the ABI (`tm_model`, `TM_OK`), not Rust style.
#![allow(non_camel_case_types)]
// Pointer contracts are documented once, per function, in include/transmotion.h.
#![allow(clippy::missing_safety_doc)]

use std::cell::RefCell;
use std::ffi::{c_char, c_int, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Arc;
use transmotion::{AttentionMaps, Config, Cue, Error, Model, Scene, Session};

mod tracker;
pub use tracker::*;

/// Result of every call (`tm_status` in the header).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum tm_status {
    TM_OK = 0,
    TM_ERR_NULL = 1,
    TM_ERR_INVALID_ARGUMENT = 2,
    TM_ERR_IO = 3,
    TM_ERR_WEIGHTS = 4,
    TM_ERR_UNSUPPORTED_VERSION = 5,
    TM_ERR_SCENE = 6,
    TM_ERR_TOO_MANY_AGENTS = 7,
    TM_ERR_NON_FINITE_OUTPUT = 8,
    TM_ERR_PANIC = 9,
}
use tm_status::*;

/// A cue (`tm_cue` in the header); `1 << cue` is its bit in `tm_model_info.cues`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum tm_cue {
    TM_CUE_TRAJECTORY = 0,
    TM_CUE_BOX_3D = 1,
    TM_CUE_BOX_2D = 2,
    TM_CUE_POSE_3D = 3,
    TM_CUE_POSE_2D = 4,
}

/// The cue of a `tm_cue` value received from C as a plain int (an enum
/// parameter holding a value outside the enum would be undefined behaviour).
fn cue_of(cue: c_int) -> Option<Cue> {
    [
        (tm_cue::TM_CUE_TRAJECTORY, Cue::Trajectory),
        (tm_cue::TM_CUE_BOX_3D, Cue::Box3d),
        (tm_cue::TM_CUE_BOX_2D, Cue::Box2d),
        (tm_cue::TM_CUE_POSE_3D, Cue::Pose3d),
        (tm_cue::TM_CUE_POSE_2D, Cue::Pose2d),
    ]
    .into_iter()
    .find(|&(c, _)| c as c_int == cue)
    .map(|(_, cue)| cue)
}

fn cue_bit(cue: Cue) -> u32 {
    1 << Cue::ALL.iter().position(|&c| c == cue).unwrap_or(0)
}

/// The model's shape (`tm_model_info` in the header).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct tm_model_info {
    pub t_obs: usize,
    pub t_pred: usize,
    pub joints: usize,
    pub cues: u32,
    pub seq_len: usize,
    pub d_model: usize,
    pub num_heads: usize,
    pub layers_cmt: usize,
    pub layers_st: usize,
    pub max_agents: usize,
}

/// The shape of attention maps (`tm_attention_shape` in the header).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct tm_attention_shape {
    pub rows: usize,
    pub t_obs: usize,
    pub seq_len: usize,
    pub heads: usize,
    pub layers_cmt: usize,
    pub layers_st: usize,
    pub agents: usize,
    pub primary: usize,
}

/// A loaded model, shared by reference count with every session made from it.
pub struct tm_model {
    model: Arc<Model>,
}

/// A session: the engine's workspace. It holds its model by reference count
/// (`Session::owning`), so it stays valid after `tm_model_free`.
pub struct tm_session {
    session: Session<'static>,
    /// `[max_agents × t_pred]` float64 predictions for the float32 entry
    /// points, which convert them (allocated with the session: `tm_predict*`
    /// never allocate).
    world: Vec<[f64; 2]>,
}

impl tm_session {
    fn new(session: Session<'static>) -> tm_session {
        let need = session.max_agents() * session.model().config().t_pred;
        tm_session {
            session,
            world: vec![[0.0; 2]; need],
        }
    }

    /// Runs `predict` into the float64 scratch (as long as `out`, at most
    /// the most any call needs) and, on success only, copies its first
    /// `need` positions to `out` through `convert`: the float32 entry points
    /// are the float64 ones plus one rounding, and a failed call leaves
    /// `out` untouched.
    fn predict_into<T>(
        &mut self,
        out: &mut [[T; 2]],
        need: usize,
        convert: fn(f64) -> T,
        predict: impl FnOnce(&mut Session<'static>, &mut [[f64; 2]]) -> transmotion::Result<()>,
    ) -> Result<(), Fail> {
        let len = out.len().min(self.world.len());
        predict(&mut self.session, &mut self.world[..len])?;
        for (o, w) in out.iter_mut().zip(&self.world[..need.min(len)]) {
            *o = [convert(w[0]), convert(w[1])];
        }
        Ok(())
    }
}

/// A scene under construction: the engine's scene plus which cues of each
/// agent have been set (each may be set once per fill; `tm_scene_clear` refills).
pub struct tm_scene {
    scene: Scene,
    cues: Vec<Cue>, // the model's cues
    t_obs: usize,
    joints: usize,
    set: Vec<u32>, // per agent: bits of the cues already set
}

/// Attention maps of one prediction.
pub struct tm_attention {
    maps: AttentionMaps,
}

/// An error for C: its status and message.
struct Fail {
    status: tm_status,
    message: String,
}

impl From<Error> for Fail {
    fn from(e: Error) -> Self {
        let status = match &e {
            Error::Io { .. } => TM_ERR_IO,
            Error::Format(_)
            | Error::Metadata { .. }
            | Error::MissingTensor { .. }
            | Error::UnexpectedTensor { .. }
            | Error::TensorShape { .. }
            | Error::TensorDtype { .. }
            | Error::NonFiniteWeight { .. } => TM_ERR_WEIGHTS,
            Error::UnsupportedVersion { .. } => TM_ERR_UNSUPPORTED_VERSION,
            Error::Scene { .. } => TM_ERR_SCENE,
            Error::TooManyAgents { .. } => TM_ERR_TOO_MANY_AGENTS,
            Error::InvalidArgument(_) | Error::Tracker(_) | Error::Plan { .. } => {
                TM_ERR_INVALID_ARGUMENT
            }
            Error::NonFiniteOutput { .. } => TM_ERR_NON_FINITE_OUTPUT,
        };
        Fail {
            status,
            message: e.to_string(),
        }
    }
}

fn fail(status: tm_status, message: impl Into<String>) -> Fail {
    Fail {
        status,
        message: message.into(),
    }
}

fn invalid(message: impl Into<String>) -> Fail {
    fail(TM_ERR_INVALID_ARGUMENT, message)
}

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

fn set_last_error(message: &str) {
    let c = CString::new(message.replace('\0', " ")).unwrap_or_default();
    LAST_ERROR.with(|e| *e.borrow_mut() = c);
}

/// Runs `f` at the boundary: panics caught, failures recorded for `tm_last_error`.
fn boundary(f: impl FnOnce() -> Result<(), Fail>) -> tm_status {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => TM_OK,
        Ok(Err(fail)) => {
            set_last_error(&fail.message);
            fail.status
        }
        Err(payload) => {
            let what = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            set_last_error(&format!(
                "internal error (panic caught at the C boundary): {what}"
            ));
            TM_ERR_PANIC
        }
    }
}

/// `&T` from a pointer, or `TM_ERR_NULL` naming the parameter.
unsafe fn ptr_ref<'a, T>(p: *const T, name: &str) -> Result<&'a T, Fail> {
    p.as_ref()
        .ok_or_else(|| fail(TM_ERR_NULL, format!("`{name}` is NULL")))
}

unsafe fn ptr_mut<'a, T>(p: *mut T, name: &str) -> Result<&'a mut T, Fail> {
    p.as_mut()
        .ok_or_else(|| fail(TM_ERR_NULL, format!("`{name}` is NULL")))
}

fn non_null<T>(p: *const T, name: &str) -> Result<(), Fail> {
    if p.is_null() {
        Err(fail(TM_ERR_NULL, format!("`{name}` is NULL")))
    } else {
        Ok(())
    }
}

/// The `out_len / 2` whole positions of the output at `out` (`out_len`
/// floats or doubles); an odd trailing element is left alone.
unsafe fn out_positions<'a, T>(out: *mut T, out_len: usize) -> Result<&'a mut [[T; 2]], Fail> {
    non_null(out, "out")?;
    // SAFETY: the caller passes `out_len` writable elements at `out`
    // (checked non-null), not aliased during the call.
    Ok(std::slice::from_raw_parts_mut(out, out_len)
        .as_chunks_mut::<2>()
        .0)
}

// ---------------------------------------------------------------- library

/// The library version, e.g. "0.1.0" (static string).
#[no_mangle]
pub extern "C" fn tm_version() -> *const c_char {
    concat!(env!("CARGO_PKG_VERSION"), "\0").as_ptr() as *const c_char
}

/// The message of this thread's last failed call ("" if none yet).
#[no_mangle]
pub extern "C" fn tm_last_error() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}

/// A static name for a status, e.g. "TM_ERR_SCENE".
#[no_mangle]
pub extern "C" fn tm_status_name(status: c_int) -> *const c_char {
    const NAMES: [&str; 10] = [
        "TM_OK\0",
        "TM_ERR_NULL\0",
        "TM_ERR_INVALID_ARGUMENT\0",
        "TM_ERR_IO\0",
        "TM_ERR_WEIGHTS\0",
        "TM_ERR_UNSUPPORTED_VERSION\0",
        "TM_ERR_SCENE\0",
        "TM_ERR_TOO_MANY_AGENTS\0",
        "TM_ERR_NON_FINITE_OUTPUT\0",
        "TM_ERR_PANIC\0",
    ];
    let name = usize::try_from(status)
        .ok()
        .and_then(|i| NAMES.get(i))
        .unwrap_or(&"TM_UNKNOWN_STATUS\0");
    name.as_ptr() as *const c_char
}

// ---------------------------------------------------------------- model

#[no_mangle]
pub unsafe extern "C" fn tm_model_load(path: *const c_char, out: *mut *mut tm_model) -> tm_status {
    boundary(|| {
        non_null(path, "path")?;
        let out = ptr_mut(out, "out")?;
        let path = CStr::from_ptr(path)
            .to_str()
            .map_err(|_| invalid("`path` is not valid UTF-8"))?;
        let model = Model::load(path).map_err(|e| {
            let mut f = Fail::from(e);
            f.message = format!("{path}: {}", f.message);
            f
        })?;
        *out = Box::into_raw(Box::new(tm_model {
            model: Arc::new(model),
        }));
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_model_free(model: *mut tm_model) {
    if !model.is_null() {
        let _ = catch_unwind(AssertUnwindSafe(|| drop(Box::from_raw(model))));
    }
}

fn info_of(c: &Config) -> tm_model_info {
    tm_model_info {
        t_obs: c.t_obs,
        t_pred: c.t_pred,
        joints: c.joints,
        cues: c.cues.iter().map(|&cue| cue_bit(cue)).fold(0, |a, b| a | b),
        seq_len: c.seq_len(),
        d_model: c.d_model,
        num_heads: c.num_heads,
        layers_cmt: c.num_layers_local,
        layers_st: c.num_layers_global,
        max_agents: c.person_rows,
    }
}

#[no_mangle]
pub unsafe extern "C" fn tm_model_info_get(
    model: *const tm_model,
    out: *mut tm_model_info,
) -> tm_status {
    boundary(|| {
        let model = ptr_ref(model, "model")?;
        let out = ptr_mut(out, "out")?;
        *out = info_of(model.model.config());
        Ok(())
    })
}

// ---------------------------------------------------------------- session

#[no_mangle]
pub unsafe extern "C" fn tm_session_new(
    model: *const tm_model,
    max_agents: usize,
    out: *mut *mut tm_session,
) -> tm_status {
    tm_session_new_threads(model, max_agents, 1, out)
}

#[no_mangle]
pub unsafe extern "C" fn tm_session_new_threads(
    model: *const tm_model,
    max_agents: usize,
    threads: usize,
    out: *mut *mut tm_session,
) -> tm_status {
    boundary(|| {
        let model = ptr_ref(model, "model")?;
        let out = ptr_mut(out, "out")?;
        let session = Session::owning(Arc::clone(&model.model), max_agents, threads)?;
        *out = Box::into_raw(Box::new(tm_session::new(session)));
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_session_new_pinned(
    model: *const tm_model,
    max_agents: usize,
    cpus: *const usize,
    n_cpus: usize,
    out: *mut *mut tm_session,
) -> tm_status {
    boundary(|| {
        let model = ptr_ref(model, "model")?;
        non_null(cpus, "cpus")?;
        let out = ptr_mut(out, "out")?;
        if n_cpus == 0 || n_cpus > transmotion::MAX_THREADS {
            return Err(invalid(format!(
                "n_cpus must be 1..={}, got {n_cpus}",
                transmotion::MAX_THREADS
            )));
        }
        // SAFETY: the caller passes `n_cpus` readable values at `cpus`
        // (checked non-null; the count is bounded above).
        let cpus = std::slice::from_raw_parts(cpus, n_cpus);
        let session = Session::owning_pinned(Arc::clone(&model.model), max_agents, cpus)?;
        *out = Box::into_raw(Box::new(tm_session::new(session)));
        Ok(())
    })
}

#[no_mangle]
pub extern "C" fn tm_pin_current_thread(cpu: usize) -> tm_status {
    boundary(|| {
        transmotion::pin_current_thread(cpu)
            .map_err(|e| invalid(format!("cannot pin this thread to CPU {cpu}: {e}")))
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_session_free(session: *mut tm_session) {
    if !session.is_null() {
        let _ = catch_unwind(AssertUnwindSafe(|| drop(Box::from_raw(session))));
    }
}

// ---------------------------------------------------------------- scene

#[no_mangle]
pub unsafe extern "C" fn tm_scene_new(
    model: *const tm_model,
    out: *mut *mut tm_scene,
) -> tm_status {
    boundary(|| {
        let model = ptr_ref(model, "model")?;
        let out = ptr_mut(out, "out")?;
        let c = model.model.config();
        *out = Box::into_raw(Box::new(tm_scene {
            scene: Scene::for_config(c),
            cues: c.cues.clone(),
            t_obs: c.t_obs,
            joints: c.joints,
            set: Vec::new(),
        }));
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_scene_free(scene: *mut tm_scene) {
    if !scene.is_null() {
        let _ = catch_unwind(AssertUnwindSafe(|| drop(Box::from_raw(scene))));
    }
}

#[no_mangle]
pub unsafe extern "C" fn tm_scene_clear(scene: *mut tm_scene) -> tm_status {
    boundary(|| {
        let s = ptr_mut(scene, "scene")?;
        s.scene.clear();
        s.set.clear();
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_scene_add_agent(
    scene: *mut tm_scene,
    id: *const c_char,
    out_index: *mut usize,
) -> tm_status {
    boundary(|| {
        let s = ptr_mut(scene, "scene")?;
        let index = s.scene.agents();
        let id = if id.is_null() {
            index.to_string()
        } else {
            CStr::from_ptr(id)
                .to_str()
                .map_err(|_| invalid("`id` is not valid UTF-8"))?
                .to_string()
        };
        let a = s.scene.add_agent(&id);
        s.set.push(0);
        if let Some(out) = out_index.as_mut() {
            *out = a;
        }
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_scene_agents(scene: *const tm_scene, out: *mut usize) -> tm_status {
    boundary(|| {
        let s = ptr_ref(scene, "scene")?;
        *ptr_mut(out, "out")? = s.scene.agents();
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_scene_set_primary(scene: *mut tm_scene, agent: usize) -> tm_status {
    boundary(|| {
        let s = ptr_mut(scene, "scene")?;
        s.scene.set_primary(agent)?;
        Ok(())
    })
}

/// Sets all of `agent`'s points of `cue` from `values[points × channels]`
/// (float or double) and `present[points]` (NULL: all present); all or nothing.
unsafe fn set_cue<T: Copy + Into<f64>>(
    scene: *mut tm_scene,
    agent: usize,
    cue: Cue,
    values: *const T,
    present: *const u8,
) -> tm_status {
    boundary(|| {
        let s = ptr_mut(scene, "scene")?;
        non_null(values, "values")?;
        if !s.cues.contains(&cue) {
            return Err(fail(
                TM_ERR_SCENE,
                format!("the model has no {} cue", cue.name()),
            ));
        }
        if agent >= s.scene.agents() {
            return Err(invalid(format!(
                "agent {agent} is out of range for a scene of {} agents",
                s.scene.agents()
            )));
        }
        let bit = cue_bit(cue);
        if s.set[agent] & bit != 0 {
            return Err(invalid(format!(
                "agent {agent}'s {} is already set; tm_scene_clear the scene to refill it",
                cue.json_key()
            )));
        }
        let joints = if cue.is_pose() { s.joints } else { 1 };
        let points = s.t_obs * joints;
        let ch = cue.channels();
        // SAFETY: the caller passes `points × channels` readable values at
        // `values` (checked non-null) and, unless NULL, `points` flags at
        // `present`, as the header documents for each setter.
        let values = std::slice::from_raw_parts(values, points * ch);
        let present = (!present.is_null()).then(|| std::slice::from_raw_parts(present, points));
        let is_present = |p: usize| present.is_none_or(|m| m[p] != 0);
        // Check everything first so that a bad value leaves the scene unchanged.
        for p in (0..points).filter(|&p| is_present(p)) {
            let bad = values[p * ch..(p + 1) * ch]
                .iter()
                .map(|&v| v.into())
                .find(|v: &f64| !v.is_finite() || v.abs() > f32::MAX as f64);
            if let Some(v) = bad {
                let problem = if v.is_finite() {
                    "overflows float32"
                } else {
                    "is not finite"
                };
                return Err(fail(
                    TM_ERR_SCENE,
                    format!(
                        "agent {agent} {} frame {} joint {}: value {v} {problem}",
                        cue.json_key(),
                        p / joints,
                        p % joints
                    ),
                ));
            }
        }
        if cue != Cue::Trajectory {
            s.scene.declare_cue(cue);
        }
        let mut buf = [0f64; 4];
        for p in (0..points).filter(|&p| is_present(p)) {
            for (b, &v) in buf.iter_mut().zip(&values[p * ch..(p + 1) * ch]) {
                *b = v.into();
            }
            s.scene
                .set(cue, agent, p / joints, p % joints, &buf[..ch])?;
        }
        s.set[agent] |= bit;
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_scene_set_trajectory(
    scene: *mut tm_scene,
    agent: usize,
    xy: *const f32,
    present: *const u8,
) -> tm_status {
    set_cue(scene, agent, Cue::Trajectory, xy, present)
}

#[no_mangle]
pub unsafe extern "C" fn tm_scene_set_trajectory_f64(
    scene: *mut tm_scene,
    agent: usize,
    xy: *const f64,
    present: *const u8,
) -> tm_status {
    set_cue(scene, agent, Cue::Trajectory, xy, present)
}

#[no_mangle]
pub unsafe extern "C" fn tm_scene_set_box_3d(
    scene: *mut tm_scene,
    agent: usize,
    values: *const f32,
    present: *const u8,
) -> tm_status {
    set_cue(scene, agent, Cue::Box3d, values, present)
}

#[no_mangle]
pub unsafe extern "C" fn tm_scene_set_box_2d(
    scene: *mut tm_scene,
    agent: usize,
    values: *const f32,
    present: *const u8,
) -> tm_status {
    set_cue(scene, agent, Cue::Box2d, values, present)
}

#[no_mangle]
pub unsafe extern "C" fn tm_scene_set_pose_3d(
    scene: *mut tm_scene,
    agent: usize,
    values: *const f32,
    present: *const u8,
) -> tm_status {
    set_cue(scene, agent, Cue::Pose3d, values, present)
}

#[no_mangle]
pub unsafe extern "C" fn tm_scene_set_pose_3d_f64(
    scene: *mut tm_scene,
    agent: usize,
    values: *const f64,
    present: *const u8,
) -> tm_status {
    set_cue(scene, agent, Cue::Pose3d, values, present)
}

#[no_mangle]
pub unsafe extern "C" fn tm_scene_set_pose_2d(
    scene: *mut tm_scene,
    agent: usize,
    values: *const f32,
    present: *const u8,
) -> tm_status {
    set_cue(scene, agent, Cue::Pose2d, values, present)
}

// ---------------------------------------------------------------- predict
//
// Each prediction has a float64 entry point (`_f64`: the engine's own
// output) and a float32 one (the same positions rounded to float32: lossy at
// map-scale coordinates). Both go through the session's float64 scratch, so
// that `out` is written only on success.

fn keep(v: f64) -> f64 {
    v
}

fn round_f32(v: f64) -> f32 {
    v as f32
}

/// `predict` of the primary: `out[t_pred]`.
unsafe fn predict_primary<T>(
    session: *mut tm_session,
    scene: *const tm_scene,
    out: *mut T,
    out_len: usize,
    convert: fn(f64) -> T,
) -> tm_status {
    boundary(|| {
        let s = ptr_ref(scene, "scene")?;
        let session = ptr_mut(session, "session")?;
        let out = out_positions(out, out_len)?;
        let need = session.session.model().config().t_pred;
        session.predict_into(out, need, convert, |session, world| {
            session.predict(&s.scene, world)
        })
    })
}

/// `predict_agent`: `out[t_pred]`.
unsafe fn predict_agent<T>(
    session: *mut tm_session,
    scene: *const tm_scene,
    agent: usize,
    out: *mut T,
    out_len: usize,
    convert: fn(f64) -> T,
) -> tm_status {
    boundary(|| {
        let s = ptr_ref(scene, "scene")?;
        let session = ptr_mut(session, "session")?;
        let out = out_positions(out, out_len)?;
        let need = session.session.model().config().t_pred;
        session.predict_into(out, need, convert, |session, world| {
            session.predict_agent(&s.scene, agent, world)
        })
    })
}

/// `predict_all`: `out[agents × t_pred]`.
unsafe fn predict_all<T>(
    session: *mut tm_session,
    scene: *const tm_scene,
    out: *mut T,
    out_len: usize,
    convert: fn(f64) -> T,
) -> tm_status {
    boundary(|| {
        let s = ptr_ref(scene, "scene")?;
        let session = ptr_mut(session, "session")?;
        let out = out_positions(out, out_len)?;
        let need = s.scene.agents() * session.session.model().config().t_pred;
        if need > session.world.len() && out.len() >= need {
            // More agents than the session holds: the engine's own error
            // (what predicting agent 0 reports), not the scratch's length.
            session.session.check_scene(&s.scene, 0)?;
        }
        session.predict_into(out, need, convert, |session, world| {
            session.predict_all(&s.scene, world)
        })
    })
}

/// `predict_with_attention`: `out[t_pred]` and the maps.
unsafe fn predict_with_attention<T>(
    session: *mut tm_session,
    scene: *const tm_scene,
    agent: usize,
    out: *mut T,
    out_len: usize,
    attention: *mut tm_attention,
    convert: fn(f64) -> T,
) -> tm_status {
    boundary(|| {
        let s = ptr_ref(scene, "scene")?;
        let session = ptr_mut(session, "session")?;
        let attention = ptr_mut(attention, "attention")?;
        let out = out_positions(out, out_len)?;
        let need = session.session.model().config().t_pred;
        session.predict_into(out, need, convert, |session, world| {
            session.predict_with_attention(&s.scene, agent, world, &mut attention.maps)
        })
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_predict(
    session: *mut tm_session,
    scene: *const tm_scene,
    out: *mut f32,
    out_len: usize,
) -> tm_status {
    predict_primary(session, scene, out, out_len, round_f32)
}

#[no_mangle]
pub unsafe extern "C" fn tm_predict_f64(
    session: *mut tm_session,
    scene: *const tm_scene,
    out: *mut f64,
    out_len: usize,
) -> tm_status {
    predict_primary(session, scene, out, out_len, keep)
}

#[no_mangle]
pub unsafe extern "C" fn tm_predict_agent(
    session: *mut tm_session,
    scene: *const tm_scene,
    agent: usize,
    out: *mut f32,
    out_len: usize,
) -> tm_status {
    predict_agent(session, scene, agent, out, out_len, round_f32)
}

#[no_mangle]
pub unsafe extern "C" fn tm_predict_agent_f64(
    session: *mut tm_session,
    scene: *const tm_scene,
    agent: usize,
    out: *mut f64,
    out_len: usize,
) -> tm_status {
    predict_agent(session, scene, agent, out, out_len, keep)
}

#[no_mangle]
pub unsafe extern "C" fn tm_predict_all(
    session: *mut tm_session,
    scene: *const tm_scene,
    out: *mut f32,
    out_len: usize,
) -> tm_status {
    predict_all(session, scene, out, out_len, round_f32)
}

#[no_mangle]
pub unsafe extern "C" fn tm_predict_all_f64(
    session: *mut tm_session,
    scene: *const tm_scene,
    out: *mut f64,
    out_len: usize,
) -> tm_status {
    predict_all(session, scene, out, out_len, keep)
}

// ---------------------------------------------------------------- attention

#[no_mangle]
pub unsafe extern "C" fn tm_attention_new(
    model: *const tm_model,
    max_agents: usize,
    out: *mut *mut tm_attention,
) -> tm_status {
    boundary(|| {
        let model = ptr_ref(model, "model")?;
        let out = ptr_mut(out, "out")?;
        let maps = AttentionMaps::new(&model.model, max_agents)?;
        *out = Box::into_raw(Box::new(tm_attention { maps }));
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_attention_free(attention: *mut tm_attention) {
    if !attention.is_null() {
        let _ = catch_unwind(AssertUnwindSafe(|| drop(Box::from_raw(attention))));
    }
}

#[no_mangle]
pub unsafe extern "C" fn tm_predict_with_attention(
    session: *mut tm_session,
    scene: *const tm_scene,
    agent: usize,
    out: *mut f32,
    out_len: usize,
    attention: *mut tm_attention,
) -> tm_status {
    predict_with_attention(session, scene, agent, out, out_len, attention, round_f32)
}

#[no_mangle]
pub unsafe extern "C" fn tm_predict_with_attention_f64(
    session: *mut tm_session,
    scene: *const tm_scene,
    agent: usize,
    out: *mut f64,
    out_len: usize,
    attention: *mut tm_attention,
) -> tm_status {
    predict_with_attention(session, scene, agent, out, out_len, attention, keep)
}

#[no_mangle]
pub unsafe extern "C" fn tm_attention_shape_get(
    attention: *const tm_attention,
    out: *mut tm_attention_shape,
) -> tm_status {
    boundary(|| {
        let m = &ptr_ref(attention, "attention")?.maps;
        *ptr_mut(out, "out")? = tm_attention_shape {
            rows: m.rows(),
            t_obs: m.t_obs(),
            seq_len: m.seq_len(),
            heads: m.heads(),
            layers_cmt: m.layers_cmt(),
            layers_st: m.layers_st(),
            agents: m.agents(),
            primary: m.primary(),
        };
        Ok(())
    })
}

/// One map of `attention` through `get`, as a borrowed pointer.
unsafe fn attention_map(
    attention: *const tm_attention,
    out: *mut *const f32,
    what: &str,
    layer: usize,
    head: usize,
    get: impl FnOnce(&AttentionMaps) -> Option<&[f32]>,
) -> tm_status {
    boundary(|| {
        let m = &ptr_ref(attention, "attention")?.maps;
        let out = ptr_mut(out, "out")?;
        if m.agents() == 0 {
            return Err(invalid(
                "the attention maps hold no prediction yet (tm_predict_with_attention first)",
            ));
        }
        let map = get(m).ok_or_else(|| {
            invalid(format!(
                "{what} layer {layer} head {head} is out of range ({} CMT / {} ST layers, {} heads)",
                m.layers_cmt(),
                m.layers_st(),
                m.heads()
            ))
        })?;
        *out = map.as_ptr();
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_attention_cmt(
    attention: *const tm_attention,
    layer: usize,
    head: usize,
    out: *mut *const f32,
) -> tm_status {
    attention_map(attention, out, "CMT", layer, head, |m| m.cmt(layer, head))
}

#[no_mangle]
pub unsafe extern "C" fn tm_attention_st(
    attention: *const tm_attention,
    layer: usize,
    head: usize,
    out: *mut *const f32,
) -> tm_status {
    attention_map(attention, out, "ST", layer, head, |m| m.st(layer, head))
}

#[no_mangle]
pub unsafe extern "C" fn tm_attention_st_agents(
    attention: *const tm_attention,
    layer: usize,
    head: usize,
    out: *mut *const f32,
) -> tm_status {
    attention_map(attention, out, "ST", layer, head, |m| {
        m.st_agents(layer, head)
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_attention_cue_tokens(
    attention: *const tm_attention,
    cue: c_int,
    start: *mut usize,
    count: *mut usize,
) -> tm_status {
    boundary(|| {
        let m = &ptr_ref(attention, "attention")?.maps;
        let start = ptr_mut(start, "start")?;
        let count = ptr_mut(count, "count")?;
        let cue = cue_of(cue).ok_or_else(|| invalid(format!("{cue} is not a tm_cue")))?;
        let range = m
            .cue_tokens(cue)
            .ok_or_else(|| invalid(format!("the model has no {} cue", cue.name())))?;
        *start = range.start;
        *count = range.len();
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn tm_attention_temporal(
    attention: *const tm_attention,
    layer: usize,
    out: *mut f32,
    out_len: usize,
) -> tm_status {
    boundary(|| {
        let m = &ptr_ref(attention, "attention")?.maps;
        non_null(out, "out")?;
        let out = std::slice::from_raw_parts_mut(out, out_len);
        m.temporal(layer, out)?;
        Ok(())
    })
}
