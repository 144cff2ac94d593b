//! A tracker: the bridge from a live feed of tracked agents, one frame at a
//! time, to the scenes the model predicts from.
//!
//! ```no_run
//! use transmotion::{Model, Neighbours, Observation, Tracker, TrackerCapacity};
//! let model = Model::load("weights/default.safetensors")?;
//! let c = model.config();
//! let mut tracker = Tracker::new(c, TrackerCapacity::at_rate(c, 256, 1))?;
//! let mut scene = tracker.scene();            // grown once: refilling it never allocates
//! let mut session = model.session(256)?;
//! let mut future = vec![[0.0f64; 2]; c.t_pred];
//! tracker.observe(0.0, &[Observation::new(17, [1.0, 2.0])])?;
//! for &id in tracker.frame_tracks() {
//!     tracker.fill_scene_with(id, Neighbours::ALL, &mut scene)?;
//!     session.predict(&scene, &mut future)?;
//! }
//! # Ok::<(), transmotion::Error>(())
//! ```
//!
//! **Input.** [`Tracker::observe`]`(t, observations)` takes one frame: its
//! time `t` in seconds (any origin; strictly increasing from frame to frame)
//! and one [`Observation`] per agent seen in it, keyed by a track id (`u64`),
//! with a position and whichever visual cues the model has (a box, a pose
//! whose joints may each be missing). Frames may come at any rate.
//!
//! **The time model.** The model sees `T_obs` frames one step `dt` apart
//! (`Config::dt`, from the weights' metadata). At the latest frame's time `t`,
//! observed frame `k` (`0 .. T_obs`, oldest first) of a track is its state at
//! `τ_k = t − (T_obs − 1 − k)·dt`:
//!
//! - the observation at `τ_k` if the track has one within `ε` of it (the
//!   nearest, the newer on a tie);
//! - otherwise the linear interpolation `a + (b − a)·w`,
//!   `w = (τ_k − t_a) / (t_b − t_a)`, of the observations `a`, `b` just before
//!   and just after `τ_k`, if they are at most one step apart
//!   (`t_b − t_a ≤ dt + ε`): the position, each box both have (every
//!   channel; a 3D box's `rot_z` as the plain number the model subtracts,
//!   docs/model.md §4), each pose joint both have;
//! - otherwise missing (masked, as the model is trained to expect).
//!
//! `ε = TIME_TOLERANCE · dt` (40 µs at 0.4 s). It only absorbs rounding: a
//! feed at exactly the model rate has its frames at `i·dt` computed in
//! float64, and `t − m·dt` lands within a few ulps of `(i − m)·dt`, so every
//! frame is the observation itself, bit for bit. Time stamps in seconds
//! since 1970 (a float64 resolves 2.4e-7 s there, 170 times finer than `ε`)
//! match the same way. Taking an observation within `ε` of `τ_k` for the
//! state at `τ_k` is off by at most `ε` times the agent's speed (60 µm for a
//! walker at 1.5 m/s), far below any annotation's noise. Times beyond
//! `±MAX_TIME_STEPS · dt` are refused: float64 would not resolve `ε` there.
//! So feeding frames at exactly the model rate gives exactly the windows an
//! offline evaluation cuts (`transmotion eval`, `tests/tracker.rs`).
//!
//! **Expiry.** A track unseen for `T_obs` steps (`t − last_seen ≥ T_obs·dt − ε`
//! at a new frame) is dropped and its slot reused; its id may come back later
//! as a new track whose earlier frames are missing. Dropping never changes a
//! scene: by then the track has no observation that can reach any observed
//! frame of the window. A new track's frames before its first observation are
//! missing.
//!
//! **Capacity**, fixed at creation ([`TrackerCapacity`]): `tracks` live tracks
//! and `history` observations per track (a ring; the newest kept). Every
//! buffer is allocated in [`Tracker::new`]; `observe` and `fill_scene*` never
//! allocate (`tests/no_alloc_tracker.rs`), and neither do their errors.
//! Observations newer than `t − T_obs·dt − ε` may still shape a frame of the
//! window, so the ring must hold them all: a track observed `r` times per
//! step needs `r·T_obs + 1` ([`TrackerCapacity::at_rate`]; `T_obs + 1` at
//! the model rate). A frame that would push out one of them is refused
//! ([`TrackerError::HistoryFull`]) rather than silently thinning the window.
//!
//! **Scenes.** [`Tracker::frame_tracks`] lists the ids of the latest frame:
//! every one has its last observed frame, so each can be the primary.
//! [`Tracker::fill_scene`]`(id, scene)` fills `scene` with the track `id` as
//! agent 0 (the primary) and, behind it in increasing id order, every other
//! live track with at least one present position in the window: the rule and
//! order `transmotion eval` uses for ETH-UCY windows (`cli/src/eth_ucy.rs`:
//! neighbours are the pedestrians seen in an observed frame, in id order).
//! [`Tracker::fill_scene_with`] can keep only the nearest neighbours or those
//! within a radius ([`Neighbours`]). Agent ids are the track ids in decimal.
//!
//! **Errors.** A bad frame returns a [`TrackerError`] and leaves the tracker
//! exactly as it was (nothing is applied until the whole frame has been
//! checked): a non-finite time, a time not after the previous frame's, a
//! non-finite value (or one beyond float32, as in [`Scene`]), a cue the
//! model does not have, a pose with the wrong number of joints, a duplicate
//! id within the frame, more live tracks than `tracks`, a full history.
//! `TrackerError` converts into [`crate::Error`] for `?`.

use crate::config::{Config, Cue};
use crate::error::{Error, Result};
use crate::scene::Scene;
use std::fmt;
use std::sync::Mutex;

/// Times within `TIME_TOLERANCE · dt` of each other are the same instant.
pub const TIME_TOLERANCE: f64 = 1e-4;

/// Frame times must lie within `±MAX_TIME_STEPS · dt` (4e10 s, 1300 years, at
/// 0.4 s): there a float64 ulp is a fifth of `TIME_TOLERANCE · dt`.
pub const MAX_TIME_STEPS: f64 = 1e11;

/// What a tracker can hold, fixed at creation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackerCapacity {
    /// Live tracks at once.
    pub tracks: usize,
    /// Observations kept per track (the newest).
    pub history: usize,
}

impl TrackerCapacity {
    /// `tracks` tracks, each observed at most `per_step` times per model
    /// step: a history of `per_step · T_obs + 1`.
    pub fn at_rate(config: &Config, tracks: usize, per_step: usize) -> TrackerCapacity {
        TrackerCapacity {
            tracks,
            history: per_step.saturating_mul(config.t_obs).saturating_add(1),
        }
    }
}

/// One track in one frame: its id, its position and whichever visual cues
/// are available (`None` = not available in this frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation<'a> {
    pub id: u64,
    /// World position, as the model's trajectory (metres for ETH-UCY).
    pub xy: [f64; 2],
    /// `[h, w, l, rot_z]`.
    pub box_3d: Option<[f64; 4]>,
    /// `[left, top, width, height]`.
    pub box_2d: Option<[f64; 4]>,
    /// The model's `J` joints `[x, y, z]`, each `None` where missing.
    pub pose_3d: Option<&'a [Option<[f64; 3]>]>,
    /// The model's `J` joints `[u, v]`, each `None` where missing.
    pub pose_2d: Option<&'a [Option<[f64; 2]>]>,
}

impl<'a> Observation<'a> {
    /// A position and no visual cue.
    pub fn new(id: u64, xy: [f64; 2]) -> Observation<'a> {
        Observation {
            id,
            xy,
            box_3d: None,
            box_2d: None,
            pose_3d: None,
            pose_2d: None,
        }
    }
    pub fn with_box_3d(self, hwlr: [f64; 4]) -> Self {
        Observation {
            box_3d: Some(hwlr),
            ..self
        }
    }
    pub fn with_box_2d(self, ltwh: [f64; 4]) -> Self {
        Observation {
            box_2d: Some(ltwh),
            ..self
        }
    }
    pub fn with_pose_3d(self, joints: &'a [Option<[f64; 3]>]) -> Self {
        Observation {
            pose_3d: Some(joints),
            ..self
        }
    }
    pub fn with_pose_2d(self, joints: &'a [Option<[f64; 2]>]) -> Self {
        Observation {
            pose_2d: Some(joints),
            ..self
        }
    }

    fn gives(&self, cue: Cue) -> bool {
        match cue {
            Cue::Trajectory => true,
            Cue::Box3d => self.box_3d.is_some(),
            Cue::Box2d => self.box_2d.is_some(),
            Cue::Pose3d => self.pose_3d.is_some(),
            Cue::Pose2d => self.pose_2d.is_some(),
        }
    }

    /// Joints given for a pose cue.
    fn joints(&self, cue: Cue) -> usize {
        match cue {
            Cue::Pose3d => self.pose_3d.map_or(0, <[_]>::len),
            Cue::Pose2d => self.pose_2d.map_or(0, <[_]>::len),
            _ => 1,
        }
    }

    /// The values of point `j` of `cue` (joint `j` of a pose, 0 otherwise).
    fn point(&self, cue: Cue, j: usize) -> Option<&[f64]> {
        match cue {
            Cue::Trajectory => Some(&self.xy),
            Cue::Box3d => self.box_3d.as_ref().map(|b| &b[..]),
            Cue::Box2d => self.box_2d.as_ref().map(|b| &b[..]),
            Cue::Pose3d => self.pose_3d?.get(j)?.as_ref().map(|p| &p[..]),
            Cue::Pose2d => self.pose_2d?.get(j)?.as_ref().map(|p| &p[..]),
        }
    }
}

/// Which other tracks [`Tracker::fill_scene_with`] puts in a scene, among
/// those with a present position in the window. A neighbour's distance is
/// from its latest present position in the window to the primary's (its
/// last observed one); the rule of `transmotion eval --neighbours/--radius`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Neighbours {
    /// Keep only this many, the nearest (ties by id), still in id order.
    pub nearest: Option<usize>,
    /// Keep only those at most this far (metres, inclusive).
    pub radius: Option<f64>,
}

impl Neighbours {
    /// Every track seen in the window.
    pub const ALL: Neighbours = Neighbours {
        nearest: None,
        radius: None,
    };
}

/// A frame or a request the tracker refuses; the tracker is unchanged.
#[derive(Debug, Clone, PartialEq)]
pub enum TrackerError {
    /// The frame's time is not finite, or beyond `±limit` s (`MAX_TIME_STEPS · dt`).
    BadTime { t: f64, limit: f64 },
    /// The frame's time is not after the previous frame's.
    TimeNotIncreasing { t: f64, last: f64 },
    /// A value is not finite or overflows float32 (`joint`: of a pose).
    BadValue {
        id: u64,
        cue: Cue,
        joint: Option<usize>,
        value: f64,
    },
    /// An observation gives a cue the model does not have.
    CueNotInModel { id: u64, cue: Cue },
    /// A pose has another number of joints than the model.
    PoseJoints {
        id: u64,
        cue: Cue,
        expected: usize,
        found: usize,
    },
    /// An id appears more than once in one frame (the smallest such id).
    DuplicateId { id: u64 },
    /// The frame would make more live tracks than the tracker holds.
    TooManyTracks {
        t: f64,
        live: usize,
        capacity: usize,
    },
    /// The track's history is full of observations the window may still need.
    HistoryFull {
        id: u64,
        history: usize,
        window_s: f64,
    },
    /// No live track has this id.
    UnknownTrack { id: u64 },
    /// The scene to fill is shaped for another model.
    SceneShape {
        t_obs: usize,
        joints: usize,
        expected_t_obs: usize,
        expected_joints: usize,
    },
    /// [`Neighbours::radius`] is negative or not finite.
    BadRadius { radius: f64 },
    /// The scene refused a value (cannot happen for values `observe` accepted).
    Scene(String),
}

impl fmt::Display for TrackerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TrackerError::BadTime { t, limit } => {
                if t.is_finite() {
                    write!(
                        f,
                        "frame time {t:e} s is beyond ±{limit:e} s, where float64 no longer resolves the model step"
                    )
                } else {
                    write!(f, "frame time {t} is not finite")
                }
            }
            TrackerError::TimeNotIncreasing { t, last } => write!(
                f,
                "frame time {t} s is not after the previous frame's {last} s (times must increase)"
            ),
            TrackerError::BadValue {
                id,
                cue,
                joint,
                value,
            } => {
                let what = if *cue == Cue::Trajectory {
                    "xy"
                } else {
                    cue.json_key()
                };
                write!(f, "track {id} {what}")?;
                if let Some(j) = joint {
                    write!(f, " joint {j}")?;
                }
                if value.is_finite() {
                    write!(f, ": value {value:e} overflows float32")
                } else {
                    write!(f, ": value {value} is not finite")
                }
            }
            TrackerError::CueNotInModel { id, cue } => write!(
                f,
                "track {id} gives `{}`, a cue the model does not have",
                cue.json_key()
            ),
            TrackerError::PoseJoints {
                id,
                cue,
                expected,
                found,
            } => write!(
                f,
                "track {id} {} has {found} joints, the model has {expected}",
                cue.json_key()
            ),
            TrackerError::DuplicateId { id } => write!(
                f,
                "track id {id} appears more than once in the frame (expected each id at most once)"
            ),
            TrackerError::TooManyTracks { t, live, capacity } => write!(
                f,
                "the frame at {t} s would make {live} live tracks, more than the tracker's capacity of {capacity}"
            ),
            TrackerError::HistoryFull {
                id,
                history,
                window_s,
            } => write!(
                f,
                "track {id} already has {history} observations within the last {window_s} s (T_obs steps), all its history holds; expected a tracker with a history of at least {}",
                history + 1
            ),
            TrackerError::UnknownTrack { id } => write!(f, "no live track has id {id}"),
            TrackerError::SceneShape {
                t_obs,
                joints,
                expected_t_obs,
                expected_joints,
            } => write!(
                f,
                "scene is shaped for {t_obs} observed frames and {joints} joints, the tracker's model has {expected_t_obs} and {expected_joints}"
            ),
            TrackerError::BadRadius { radius } => write!(
                f,
                "neighbour radius {radius} is not a finite, non-negative number of metres"
            ),
            TrackerError::Scene(message) => f.write_str(message),
        }
    }
}

impl std::error::Error for TrackerError {}

impl From<TrackerError> for Error {
    fn from(e: TrackerError) -> Error {
        Error::Tracker(e)
    }
}

/// Where observed frame `k` of a track comes from: storage indices into the
/// tracker's observation arrays.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Source {
    Missing,
    Exact(usize),
    Lerp { a: usize, b: usize, w: f64 },
}

/// One track's ring of observations and bookkeeping.
#[derive(Debug, Clone, Copy)]
struct Track {
    id: u64,
    /// Ring position of the oldest observation.
    head: usize,
    /// Observations in the ring.
    len: usize,
    last_seen: f64,
    /// At least one present position in the current window.
    in_window: bool,
}

const EMPTY: Track = Track {
    id: 0,
    head: 0,
    len: 0,
    last_seen: f64::NEG_INFINITY,
    in_window: false,
};

/// One visual cue's observations, for a cue the model has.
#[derive(Debug)]
struct CueStore {
    cue: Cue,
    /// Points per observation: 1 (a box) or `J` (a pose).
    points: usize,
    values: Vec<f64>,   // [tracks × history × points × channels]
    present: Vec<bool>, // [tracks × history × points]
}

/// Tracks fed one frame at a time, resampled to the model's step (module docs).
#[derive(Debug)]
pub struct Tracker {
    t_obs: usize,
    joints: usize,
    dt: f64,
    eps: f64,
    /// A track unseen for this long at a new frame is dropped: `T_obs·dt − ε`.
    expire_after: f64,
    capacity: TrackerCapacity,
    /// The latest frame's time.
    time: Option<f64>,
    slots: Vec<Track>,       // [tracks]
    live: Vec<(u64, usize)>, // (id, slot) of every live track, by id
    free: Vec<usize>,        // free slots
    frame: Vec<u64>,         // ids of the latest frame, increasing
    ids: Vec<u64>,           // scratch: the frame being checked
    times: Vec<f64>,         // [tracks × history]
    xy: Vec<[f64; 2]>,       // [tracks × history]
    cues: Vec<CueStore>,     // the model's visual cues, CMT order
    window: Vec<Source>,     // [tracks × t_obs]: the current window of each slot
    /// Scratch of the capped fill: (distance, id, slot) of candidate neighbours.
    /// Behind a lock so filling takes `&self` (and the tracker stays `Sync`).
    near: Mutex<Vec<(f64, u64, usize)>>,
}

/// The most memory [`Tracker::new`] allocates (an upper estimate of its
/// history buffers: 8 bytes per stored value): 4 GiB, for example 4096
/// tracks × 16 384 observations of a trajectory-only model.
pub const MAX_TRACKER_BYTES: usize = 4 << 30;

impl Tracker {
    /// A tracker for `config`'s model (its `T_obs`, joints, cues and `dt`)
    /// holding `capacity`; every buffer it will use is allocated here.
    pub fn new(config: &Config, capacity: TrackerCapacity) -> Result<Tracker> {
        let TrackerCapacity { tracks, history } = capacity;
        if tracks == 0 || history == 0 {
            return Err(Error::InvalidArgument(format!(
                "tracker capacity must be at least 1 track and 1 observation, got {tracks} tracks and {history} observations"
            )));
        }
        let per_observation = 2 + config
            .cues
            .iter()
            .map(|&c| c.channels() * if c.is_pose() { config.joints } else { 1 } + 1)
            .sum::<usize>();
        let too_big = || {
            Error::InvalidArgument(format!(
                "tracker capacity of {tracks} tracks × {history} observations is too large"
            ))
        };
        let observations = tracks.checked_mul(history).ok_or_else(too_big)?;
        let bytes = observations
            .checked_mul(per_observation)
            .and_then(|n| n.checked_mul(8))
            .filter(|&n| n <= isize::MAX as usize)
            .ok_or_else(too_big)?;
        // Refused rather than attempted: an allocation that large aborts the
        // process instead of failing (a capacity sized from hostile input, say).
        if bytes > MAX_TRACKER_BYTES {
            return Err(Error::InvalidArgument(format!(
                "tracker capacity of {tracks} tracks × {history} observations needs about {} MiB, \
                 more than the {} MiB a tracker may hold",
                bytes >> 20,
                MAX_TRACKER_BYTES >> 20
            )));
        }
        tracks.checked_mul(config.t_obs).ok_or_else(too_big)?;
        let cues = config
            .cues
            .iter()
            .filter(|c| **c != Cue::Trajectory)
            .map(|&cue| {
                let points = if cue.is_pose() { config.joints } else { 1 };
                CueStore {
                    cue,
                    points,
                    values: vec![0.0; observations * points * cue.channels()],
                    present: vec![false; observations * points],
                }
            })
            .collect();
        Ok(Tracker {
            t_obs: config.t_obs,
            joints: config.joints,
            dt: config.dt,
            eps: TIME_TOLERANCE * config.dt,
            expire_after: config.t_obs as f64 * config.dt - TIME_TOLERANCE * config.dt,
            capacity,
            time: None,
            slots: vec![EMPTY; tracks],
            live: Vec::with_capacity(tracks),
            free: (0..tracks).rev().collect(),
            frame: Vec::with_capacity(tracks),
            ids: Vec::with_capacity(tracks),
            times: vec![0.0; observations],
            xy: vec![[0.0; 2]; observations],
            cues,
            window: vec![Source::Missing; tracks * config.t_obs],
            near: Mutex::new(Vec::with_capacity(tracks)),
        })
    }

    /// An empty scene for this tracker's model, grown to hold as many agents
    /// as the tracker has tracks (each with every cue), so filling it never
    /// allocates.
    pub fn scene(&self) -> Scene {
        let mut scene = Scene::new(self.t_obs, self.joints);
        for _ in 0..self.capacity.tracks {
            scene.add_agent("18446744073709551615"); // the longest id, u64::MAX
        }
        scene.clear();
        scene
    }

    pub fn capacity(&self) -> TrackerCapacity {
        self.capacity
    }

    /// The model step in seconds (`Config::dt`).
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The latest frame's time (None before the first frame).
    pub fn time(&self) -> Option<f64> {
        self.time
    }

    /// The ids observed in the latest frame, increasing: the primaries.
    pub fn frame_tracks(&self) -> &[u64] {
        &self.frame
    }

    /// The ids of every live track, increasing.
    pub fn tracks(&self) -> impl Iterator<Item = u64> + '_ {
        self.live.iter().map(|&(id, _)| id)
    }

    /// Drops every track and the time, as if new.
    pub fn clear(&mut self) {
        self.time = None;
        self.live.clear();
        self.frame.clear();
        self.free.clear();
        self.free.extend((0..self.capacity.tracks).rev());
    }

    /// Takes one frame: its time `t` (seconds, after the previous frame's)
    /// and its observations, one per track id. Checks the whole frame first;
    /// on an error nothing changes. The first problem found is reported, in
    /// this order: the time; each observation's cues and values, in frame
    /// order; a duplicate id; the track capacity; a track's history.
    pub fn observe(
        &mut self,
        t: f64,
        observations: &[Observation],
    ) -> std::result::Result<(), TrackerError> {
        self.check(t, observations)?;
        self.apply(t, observations);
        Ok(())
    }

    /// Seconds the window reaches back: `T_obs` steps.
    fn horizon(&self) -> f64 {
        self.t_obs as f64 * self.dt
    }

    /// Whether a track last seen at `last_seen` is gone at a frame at `t`.
    fn expires(&self, last_seen: f64, t: f64) -> bool {
        t - last_seen >= self.expire_after
    }

    fn check(
        &mut self,
        t: f64,
        observations: &[Observation],
    ) -> std::result::Result<(), TrackerError> {
        let limit = MAX_TIME_STEPS * self.dt;
        if !t.is_finite() || t.abs() > limit {
            return Err(TrackerError::BadTime { t, limit });
        }
        if let Some(last) = self.time {
            if t <= last {
                return Err(TrackerError::TimeNotIncreasing { t, last });
            }
        }
        for obs in observations {
            self.check_observation(obs)?;
        }

        // Duplicates: by sorting in the scratch when the frame fits it. A
        // longer frame is refused anyway, but for its duplicate if it has
        // one (the better message), found without the scratch.
        let duplicate = if observations.len() <= self.capacity.tracks {
            self.ids.clear();
            self.ids.extend(observations.iter().map(|o| o.id));
            self.ids.sort_unstable();
            self.ids.windows(2).find(|w| w[0] == w[1]).map(|w| w[0])
        } else {
            let mut smallest = None;
            for (i, a) in observations.iter().enumerate() {
                if observations[..i].iter().any(|b| b.id == a.id)
                    && smallest.is_none_or(|s| a.id < s)
                {
                    smallest = Some(a.id);
                }
            }
            smallest
        };
        if let Some(id) = duplicate {
            return Err(TrackerError::DuplicateId { id });
        }

        let surviving = self
            .live
            .iter()
            .filter(|&&(_, s)| !self.expires(self.slots[s].last_seen, t))
            .count();
        let mut new = 0;
        let mut full = None;
        for obs in observations {
            match self.live_slot(obs.id) {
                Some(s) if !self.expires(self.slots[s].last_seen, t) => {
                    let track = &self.slots[s];
                    let oldest = self.times[s * self.capacity.history + track.head];
                    if full.is_none()
                        && track.len == self.capacity.history
                        && t - oldest < self.horizon() + self.eps
                    {
                        full = Some(obs.id);
                    }
                }
                _ => new += 1,
            }
        }
        if surviving + new > self.capacity.tracks {
            return Err(TrackerError::TooManyTracks {
                t,
                live: surviving + new,
                capacity: self.capacity.tracks,
            });
        }
        if let Some(id) = full {
            return Err(TrackerError::HistoryFull {
                id,
                history: self.capacity.history,
                window_s: self.horizon(),
            });
        }
        Ok(())
    }

    fn check_observation(&self, obs: &Observation) -> std::result::Result<(), TrackerError> {
        let id = obs.id;
        for cue in Cue::ALL {
            if !obs.gives(cue) {
                continue;
            }
            if cue != Cue::Trajectory && !self.cues.iter().any(|s| s.cue == cue) {
                return Err(TrackerError::CueNotInModel { id, cue });
            }
            let joints = obs.joints(cue);
            if cue.is_pose() && joints != self.joints {
                return Err(TrackerError::PoseJoints {
                    id,
                    cue,
                    expected: self.joints,
                    found: joints,
                });
            }
            for j in 0..joints {
                let bad = obs.point(cue, j).and_then(|values| {
                    values
                        .iter()
                        .copied()
                        .find(|v| !v.is_finite() || v.abs() > f32::MAX as f64)
                });
                if let Some(value) = bad {
                    return Err(TrackerError::BadValue {
                        id,
                        cue,
                        joint: cue.is_pose().then_some(j),
                        value,
                    });
                }
            }
        }
        Ok(())
    }

    fn live_slot(&self, id: u64) -> Option<usize> {
        self.live
            .binary_search_by_key(&id, |&(i, _)| i)
            .ok()
            .map(|i| self.live[i].1)
    }

    /// Applies a checked frame.
    fn apply(&mut self, t: f64, observations: &[Observation]) {
        let (slots, free, expire_after) = (&self.slots, &mut self.free, self.expire_after);
        self.live.retain(|&(_, s)| {
            let keep = t - slots[s].last_seen < expire_after; // !expires (a method would borrow self)
            if !keep {
                free.push(s);
            }
            keep
        });
        for obs in observations {
            let slot = match self.live.binary_search_by_key(&obs.id, |&(i, _)| i) {
                Ok(i) => self.live[i].1,
                Err(i) => {
                    // `check` counted the slots this frame needs.
                    let s = self.free.pop().expect("a free slot, counted by check");
                    self.slots[s] = Track {
                        id: obs.id,
                        ..EMPTY
                    };
                    self.live.insert(i, (obs.id, s));
                    s
                }
            };
            self.push(slot, t, obs);
        }
        self.frame.clear();
        self.frame.extend(observations.iter().map(|o| o.id));
        self.frame.sort_unstable();
        self.time = Some(t);
        for i in 0..self.live.len() {
            self.resample(self.live[i].1, t);
        }
    }

    /// Appends an observation to a track's ring, over its oldest when full.
    fn push(&mut self, slot: usize, t: f64, obs: &Observation) {
        let history = self.capacity.history;
        let track = &mut self.slots[slot];
        let position = if track.len == history {
            let p = track.head;
            track.head = (track.head + 1) % history;
            p
        } else {
            track.len += 1;
            (track.head + track.len - 1) % history
        };
        track.last_seen = t;
        let at = slot * history + position;
        self.times[at] = t;
        self.xy[at] = obs.xy;
        for store in &mut self.cues {
            let ch = store.cue.channels();
            for j in 0..store.points {
                let point = at * store.points + j;
                match obs.point(store.cue, j) {
                    Some(v) => {
                        store.values[point * ch..(point + 1) * ch].copy_from_slice(v);
                        store.present[point] = true;
                    }
                    None => store.present[point] = false,
                }
            }
        }
    }

    /// Works out where each observed frame of the window at `t` comes from.
    fn resample(&mut self, slot: usize, t: f64) {
        let (t_obs, dt, eps) = (self.t_obs, self.dt, self.eps);
        let history = self.capacity.history;
        let track = self.slots[slot];
        let at = |q: usize| slot * history + (track.head + q) % history;
        let time = |q: usize| self.times[at(q)];
        let len = track.len;
        let mut j = 0; // the first observation not before τ − ε
        let mut any = false;
        for k in 0..t_obs {
            let tau = t - (t_obs - 1 - k) as f64 * dt;
            while j < len && time(j) < tau - eps {
                j += 1;
            }
            let source = if j < len && time(j) <= tau + eps {
                let mut best = j;
                let mut q = j + 1;
                while q < len && time(q) <= tau + eps {
                    if (time(q) - tau).abs() <= (time(best) - tau).abs() {
                        best = q;
                    }
                    q += 1;
                }
                Source::Exact(at(best))
            } else if j > 0 && j < len && time(j) - time(j - 1) <= dt + eps {
                let (ta, tb) = (time(j - 1), time(j));
                Source::Lerp {
                    a: at(j - 1),
                    b: at(j),
                    w: (tau - ta) / (tb - ta),
                }
            } else {
                Source::Missing
            };
            any |= source != Source::Missing;
            self.window[slot * t_obs + k] = source;
        }
        self.slots[slot].in_window = any;
    }

    /// [`Tracker::fill_scene_with`] with [`Neighbours::ALL`].
    pub fn fill_scene(&self, id: u64, scene: &mut Scene) -> std::result::Result<(), TrackerError> {
        self.fill_scene_with(id, Neighbours::ALL, scene)
    }

    /// Fills `scene` (cleared first) for the current window: track `id` as
    /// agent 0 and the primary, then the other live tracks with a present
    /// position in the window that `neighbours` keeps, in increasing id order.
    /// `scene` must be shaped for the model ([`Tracker::scene`] is).
    ///
    /// Any live track may be the primary; one not in the latest frame has no
    /// last observed position, which `Session::predict` refuses. Nothing
    /// caps the agents at the model's person table or the session's
    /// `max_agents`: `neighbours.nearest` does (`transmotion eval` keeps the
    /// `max_agents − 1` nearest, as `Neighbours { nearest: Some(max_agents - 1), .. }`).
    pub fn fill_scene_with(
        &self,
        id: u64,
        neighbours: Neighbours,
        scene: &mut Scene,
    ) -> std::result::Result<(), TrackerError> {
        if scene.t_obs() != self.t_obs || scene.joints() != self.joints {
            return Err(TrackerError::SceneShape {
                t_obs: scene.t_obs(),
                joints: scene.joints(),
                expected_t_obs: self.t_obs,
                expected_joints: self.joints,
            });
        }
        if let Some(radius) = neighbours.radius {
            if !(radius >= 0.0 && radius.is_finite()) {
                return Err(TrackerError::BadRadius { radius });
            }
        }
        let primary = self
            .live_slot(id)
            .ok_or(TrackerError::UnknownTrack { id })?;
        scene.clear();
        self.write_agent(primary, scene)?;
        if neighbours == Neighbours::ALL {
            for &(_, s) in &self.live {
                if s != primary && self.slots[s].in_window {
                    self.write_agent(s, scene)?;
                }
            }
            return Ok(());
        }
        // A poisoned lock only means a panic elsewhere mid-fill; the scratch is cleared anyway.
        let mut near = self.near.lock().unwrap_or_else(|p| p.into_inner());
        near.clear();
        if let Some(me) = self.latest_position(primary) {
            for &(other, s) in &self.live {
                let Some(q) = (s != primary).then(|| self.latest_position(s)).flatten() else {
                    continue;
                };
                let d = (q[0] - me[0]).hypot(q[1] - me[1]);
                if neighbours.radius.is_none_or(|r| d <= r) {
                    near.push((d, other, s));
                }
            }
        }
        if let Some(k) = neighbours.nearest {
            if near.len() > k {
                near.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                near.truncate(k);
                near.sort_unstable_by_key(|n| n.1);
            }
        }
        near.iter()
            .try_for_each(|&(_, _, s)| self.write_agent(s, scene))
    }

    /// A track's position at the latest present frame of the window.
    fn latest_position(&self, slot: usize) -> Option<[f64; 2]> {
        let window = &self.window[slot * self.t_obs..(slot + 1) * self.t_obs];
        window.iter().rev().find_map(|&source| match source {
            Source::Missing => None,
            Source::Exact(i) => Some(self.xy[i]),
            Source::Lerp { a, b, w } => Some(lerp2(self.xy[a], self.xy[b], w)),
        })
    }

    /// Adds one track to `scene` with its window.
    fn write_agent(&self, slot: usize, scene: &mut Scene) -> std::result::Result<(), TrackerError> {
        let mut digits = [0u8; 20];
        let agent = scene.add_agent(decimal(self.slots[slot].id, &mut digits));
        let scene_error = |e: Error| TrackerError::Scene(e.to_string());
        for k in 0..self.t_obs {
            match self.window[slot * self.t_obs + k] {
                Source::Missing => {}
                Source::Exact(i) => {
                    scene
                        .set_position(agent, k, self.xy[i])
                        .map_err(scene_error)?;
                    for store in &self.cues {
                        let ch = store.cue.channels();
                        for j in 0..store.points {
                            let p = i * store.points + j;
                            if store.present[p] {
                                let v = &store.values[p * ch..(p + 1) * ch];
                                scene.set(store.cue, agent, k, j, v).map_err(scene_error)?;
                            }
                        }
                    }
                }
                Source::Lerp { a, b, w } => {
                    let xy = lerp2(self.xy[a], self.xy[b], w);
                    scene.set_position(agent, k, xy).map_err(scene_error)?;
                    for store in &self.cues {
                        let ch = store.cue.channels();
                        for j in 0..store.points {
                            let (pa, pb) = (a * store.points + j, b * store.points + j);
                            if store.present[pa] && store.present[pb] {
                                let va = &store.values[pa * ch..(pa + 1) * ch];
                                let vb = &store.values[pb * ch..(pb + 1) * ch];
                                let mut v = [0.0; 4];
                                for c in 0..ch {
                                    v[c] = lerp(va[c], vb[c], w);
                                }
                                scene
                                    .set(store.cue, agent, k, j, &v[..ch])
                                    .map_err(scene_error)?;
                            }
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

fn lerp(a: f64, b: f64, w: f64) -> f64 {
    a + (b - a) * w
}

fn lerp2(a: [f64; 2], b: [f64; 2], w: f64) -> [f64; 2] {
    [lerp(a[0], b[0], w), lerp(a[1], b[1], w)]
}

/// `n` in decimal, written into `digits` (no allocation).
fn decimal(mut n: u64, digits: &mut [u8; 20]) -> &str {
    let mut i = digits.len();
    loop {
        i -= 1;
        digits[i] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    std::str::from_utf8(&digits[i..]).unwrap_or("")
}

#[cfg(test)]
mod tests {
    use super::decimal;

    #[test]
    fn decimal_ids() {
        let mut d = [0u8; 20];
        for n in [0, 7, 10, 12345, u64::MAX] {
            assert_eq!(decimal(n, &mut d), n.to_string());
        }
    }
}
