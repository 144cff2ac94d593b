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
//! - a model with `canonical_heading`: each scene's trajectories are then
//!   turned by its [`Heading`], and its prediction turned back before
//!   [`to_world`] (`converter/model.py`, `_canonical_heading`).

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

    /// The [`Heading`] of the scene whose primary is model agent `first`
    /// (after [`NormInputs::fill`]).
    pub(crate) fn heading(&self, first: usize, t_obs: usize) -> Heading {
        Heading::of_primary(self.trajectory(first), t_obs)
    }

    /// Turns the trajectories of model agents `agents` (one scene) by `h`.
    pub(crate) fn turn(&mut self, agents: std::ops::Range<usize>, h: Heading) {
        let t = self.t;
        h.turn(&mut self.traj[agents.start * t * 2..agents.end * t * 2]);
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

/// How a canonical-heading model turns a scene: so that the primary's last
/// observed step points along +x. Exactly `converter/model.py`'s
/// `_canonical_heading`: in float64 from the normalised float32 inputs,
/// `step = -traj[primary, t_obs-2]` (its last position is the origin),
/// `norm = sqrt(step_x² + step_y²)`; over 0.01 m, `cos = f32(step_x / norm)`,
/// `sin = f32(step_y / norm)`, else no turn (a missing frame is 0 there).
/// Points turn in float32 without fused multiply-add, like the reference.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Heading {
    pub cos: f32,
    pub sin: f32,
}

impl Heading {
    /// No turn.
    pub(crate) const NONE: Heading = Heading { cos: 1.0, sin: 0.0 };

    /// The heading of a primary whose normalised trajectory tokens are
    /// `traj` (`[T × 2]`); `t_obs ≥ 2` (the config checks it).
    pub(crate) fn of_primary(traj: &[f32], t_obs: usize) -> Heading {
        let i = (t_obs - 2) * 2;
        let (sx, sy) = (-(traj[i] as f64), -(traj[i + 1] as f64));
        let norm = (sx * sx + sy * sy).sqrt();
        if norm > 0.01 {
            Heading {
                cos: (sx / norm) as f32,
                sin: (sy / norm) as f32,
            }
        } else {
            Heading::NONE
        }
    }

    /// Into the turned frame: `(x, y) -> (x cos + y sin, y cos - x sin)`,
    /// for points `[x, y, x, y, ...]`.
    pub(crate) fn turn(self, xy: &mut [f32]) {
        let (c, s) = (self.cos, self.sin);
        for p in xy.chunks_exact_mut(2) {
            let (x, y) = (p[0], p[1]);
            p[0] = x * c + y * s;
            p[1] = y * c - x * s;
        }
    }

    /// Back from the turned frame: `(x, y) -> (x cos - y sin, x sin + y cos)`.
    pub(crate) fn turn_back(self, xy: &mut [f32]) {
        let (c, s) = (self.cos, self.sin);
        for p in xy.chunks_exact_mut(2) {
            let (x, y) = (p[0], p[1]);
            p[0] = x * c - y * s;
            p[1] = x * s + y * c;
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_heading_points_the_last_step_along_x_and_turns_back() {
        // Last step (from frame t_obs-2 to the origin) of (0.3, 0.4): 0.5 m.
        let mut traj = vec![0.0f32; 2 * 4];
        traj[2..4].copy_from_slice(&[-0.3, -0.4]);
        let h = Heading::of_primary(&traj, 3);
        assert_eq!(
            (h.cos, h.sin),
            ((0.3f64 / 0.5) as f32, (0.4f64 / 0.5) as f32)
        );
        let mut step = [0.3f32, 0.4];
        h.turn(&mut step);
        assert!(
            (step[0] - 0.5).abs() < 1e-6 && step[1].abs() < 1e-6,
            "{step:?}"
        );
        let mut p = [1.25f32, -2.5];
        let q = p;
        h.turn(&mut p);
        h.turn_back(&mut p);
        assert!((p[0] - q[0]).abs() < 1e-6 && (p[1] - q[1]).abs() < 1e-6);
        // Standing still (1 cm or less) or missing (0): no turn.
        for still in [[0.0f32, 0.0], [-0.005, -0.008], [0.0099, 0.0]] {
            traj[2..4].copy_from_slice(&still);
            assert_eq!(Heading::of_primary(&traj, 3), Heading::NONE, "{still:?}");
        }
        let mut p = [1.25f32, -2.5];
        Heading::NONE.turn(&mut p);
        assert_eq!(p, [1.25, -2.5]);
    }
}
