//! Normalisation (docs/model.md §4), bit for bit as `converter/normalise.py`:
//! float64 arithmetic, then a cast to float32 (the model's inputs; its
//! output goes back to world coordinates in float64, [`to_world`]).
//!
//! - trajectory: `f32(v - origin)` where present, 0 where missing; origin is
//!   the primary's last observed position. The T_pred future tokens repeat the
//!   normalised last observed frame.
//! - box cues: `f32((v[t] - v[t_obs-1]) * cue_scale)` where both are present;
//!   0 where `v[t]` is missing; all 0 for an agent whose last-frame box is missing.
//! - pose cues: the same per joint.
//! - a cue the scene does not give: all 0.

use crate::config::{Config, Cue};
use crate::scene::Scene;

/// The model's normalised inputs for one scene, in model order (primary first).
pub(crate) struct NormInputs {
    t: usize,
    traj: Vec<f32>,      // [N × T × 2]
    cues: [Vec<f32>; 4], // Cue::VISUAL order, each [N × values_of(cue)] (empty if the model lacks the cue)
    per_agent: [usize; 4],
}

impl NormInputs {
    pub(crate) fn new(config: &Config, max_agents: usize) -> Self {
        let per_agent = Cue::VISUAL.map(|c| {
            if config.has_cue(c) {
                config.values_of(c)
            } else {
                0
            }
        });
        NormInputs {
            t: config.t_total(),
            traj: vec![0.0; max_agents * config.t_total() * 2],
            cues: per_agent.map(|n| vec![0.0; max_agents * n]),
            per_agent,
        }
    }

    /// `[T × 2]` normalised trajectory tokens of model agent `m`.
    pub(crate) fn trajectory(&self, m: usize) -> &[f32] {
        &self.traj[m * self.t * 2..(m + 1) * self.t * 2]
    }

    /// The normalised values of visual `cue` of model agent `m`.
    pub(crate) fn cue(&self, cue: Cue, m: usize) -> &[f32] {
        let i = cue.visual_index().unwrap_or(0);
        let n = self.per_agent[i];
        &self.cues[i][m * n..(m + 1) * n]
    }

    /// All agents' normalised values of `cue` (`[N × ...]`), for tracing.
    pub(crate) fn all(&self, cue: Cue, agents: usize) -> &[f32] {
        match cue.visual_index() {
            None => &self.traj[..agents * self.t * 2],
            Some(i) => &self.cues[i][..agents * self.per_agent[i]],
        }
    }

    /// Fills the inputs for `scene` with `primary` as model agent 0, at
    /// agents `first..first + N` of the inputs (several scenes of a batch
    /// side by side); returns the origin (the primary's last observed
    /// position). The caller has checked that the primary's last position
    /// is present and the agents fit.
    pub(crate) fn fill(
        &mut self,
        config: &Config,
        scene: &Scene,
        primary: usize,
        first: usize,
    ) -> [f64; 2] {
        let (t_obs, t) = (config.t_obs, self.t);
        let (origin, _) = scene.point(Cue::Trajectory, primary, t_obs - 1);
        let origin = [origin[0], origin[1]];
        for local in 0..scene.agents() {
            let agent = scene_agent(local, primary);
            let m = first + local;
            let dst = &mut self.traj[m * t * 2..(m + 1) * t * 2];
            for frame in 0..t_obs {
                let (v, present) = scene.point(Cue::Trajectory, agent, frame);
                let out = &mut dst[frame * 2..frame * 2 + 2];
                if present {
                    out[0] = (v[0] - origin[0]) as f32;
                    out[1] = (v[1] - origin[1]) as f32;
                } else {
                    out.fill(0.0);
                }
            }
            let last = [dst[(t_obs - 1) * 2], dst[(t_obs - 1) * 2 + 1]];
            for frame in t_obs..t {
                dst[frame * 2..frame * 2 + 2].copy_from_slice(&last);
            }
            for cue in Cue::VISUAL {
                let i = cue.visual_index().unwrap_or(0);
                let n = self.per_agent[i];
                if n == 0 {
                    continue;
                }
                let dst = &mut self.cues[i][m * n..(m + 1) * n];
                normalise_cue(dst, scene, cue, agent, config);
            }
        }
        origin
    }
}

/// Scene index of the agent at model index `m` when `primary` goes first.
pub(crate) fn scene_agent(m: usize, primary: usize) -> usize {
    if m == 0 {
        primary
    } else if m <= primary {
        m - 1
    } else {
        m
    }
}

/// De-normalisation: `out[i] = f64(pred[i]) + origin`, in float64 and kept
/// in float64 (world coordinates at map scale, ~5e6 m, need its 53 bits),
/// for the `[T_pred × 2]` prediction `pred` in the normalised frame. False
/// (and `out` written only up to it) at the first non-finite position.
pub(crate) fn to_world(out: &mut [[f64; 2]], pred: &[f32], origin: [f64; 2]) -> bool {
    for (o, p) in out.iter_mut().zip(pred.chunks_exact(2)) {
        let world = [p[0] as f64 + origin[0], p[1] as f64 + origin[1]];
        if !(world[0].is_finite() && world[1].is_finite()) {
            return false;
        }
        *o = world;
    }
    true
}

fn normalise_cue(dst: &mut [f32], scene: &Scene, cue: Cue, agent: usize, config: &Config) {
    let ch = cue.channels();
    let joints = if cue.is_pose() { config.joints } else { 1 };
    let t_obs = config.t_obs;
    let scale = config.cue_scale;
    for joint in 0..joints {
        let (reference, ref_present) = scene.point(cue, agent, (t_obs - 1) * joints + joint);
        for frame in 0..t_obs {
            let p = frame * joints + joint;
            let out = &mut dst[p * ch..(p + 1) * ch];
            let (v, present) = scene.point(cue, agent, p);
            if present && ref_present {
                for c in 0..ch {
                    out[c] = ((v[c] - reference[c]) * scale) as f32;
                }
            } else {
                out.fill(0.0);
            }
        }
    }
}
