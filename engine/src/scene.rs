//! A scene: per agent the observed trajectory and any of the four visual cues,
//! each value individually present or missing (docs/model.md §3-4; the scene JSON contract is `shared/docs/interfaces.md`).
//!
//! Values are kept in float64 as given (normalisation is done in float64, as
//! the reference does). A `Scene` can be cleared and refilled without
//! allocating once it has grown to its largest size.

use crate::config::{Config, Cue};
use crate::error::{Error, Result};

#[derive(Debug, Clone, Default)]
struct CueData {
    /// The scene gives this cue (for at least one agent, possibly all missing).
    given: bool,
    values: Vec<f64>, // [N × points × channels]
    mask: Vec<bool>,  // [N × points]
}

/// One scene's inputs. Agent order is the caller's; the primary is moved to
/// the front at prediction time, the others keeping their order behind it.
#[derive(Debug, Clone)]
pub struct Scene {
    t_obs: usize,
    joints: usize,
    agents: usize,
    ids: String,
    id_ends: Vec<usize>,
    trajectory: Vec<f64>,       // [N × t_obs × 2]
    trajectory_mask: Vec<bool>, // [N × t_obs]
    cues: [CueData; 4],         // Cue::VISUAL order
    primary: usize,
}

impl Scene {
    /// An empty scene for models with `t_obs` observed frames and `joints` joints per pose.
    pub fn new(t_obs: usize, joints: usize) -> Scene {
        Scene {
            t_obs,
            joints,
            agents: 0,
            ids: String::new(),
            id_ends: Vec::new(),
            trajectory: Vec::new(),
            trajectory_mask: Vec::new(),
            cues: Default::default(),
            primary: 0,
        }
    }

    /// An empty scene shaped for `config`.
    pub fn for_config(config: &Config) -> Scene {
        Scene::new(config.t_obs, config.joints)
    }

    /// Removes every agent, keeping the memory for reuse.
    pub fn clear(&mut self) {
        self.agents = 0;
        self.ids.clear();
        self.id_ends.clear();
        self.trajectory.clear();
        self.trajectory_mask.clear();
        for c in &mut self.cues {
            c.given = false;
            c.values.clear();
            c.mask.clear();
        }
        self.primary = 0;
    }

    pub fn t_obs(&self) -> usize {
        self.t_obs
    }
    pub fn joints(&self) -> usize {
        self.joints
    }
    /// Number of agents.
    pub fn agents(&self) -> usize {
        self.agents
    }
    /// The agent whose future `Session::predict` predicts.
    pub fn primary(&self) -> usize {
        self.primary
    }
    /// Agent `i`'s id (`""` if there is no agent `i`).
    pub fn id(&self, i: usize) -> &str {
        if i >= self.agents {
            return "";
        }
        let start = if i == 0 { 0 } else { self.id_ends[i - 1] };
        &self.ids[start..self.id_ends[i]]
    }

    fn points(&self, cue: Cue) -> usize {
        if cue.is_pose() {
            self.t_obs * self.joints
        } else {
            self.t_obs
        }
    }

    /// Adds an agent with every value missing; returns its index.
    pub fn add_agent(&mut self, id: &str) -> usize {
        let index = self.agents;
        self.ids.push_str(id);
        self.id_ends.push(self.ids.len());
        self.trajectory
            .extend(std::iter::repeat_n(0.0, self.t_obs * 2));
        self.trajectory_mask
            .extend(std::iter::repeat_n(false, self.t_obs));
        for cue in Cue::VISUAL {
            let points = self.points(cue);
            let data = &mut self.cues[cue.visual_index().unwrap_or(0)];
            data.values
                .extend(std::iter::repeat_n(0.0, points * cue.channels()));
            data.mask.extend(std::iter::repeat_n(false, points));
        }
        self.agents += 1;
        index
    }

    /// Chooses the agent to predict.
    pub fn set_primary(&mut self, agent: usize) -> Result<()> {
        if agent >= self.agents {
            return Err(Error::scene(
                "primary",
                format!(
                    "{agent} is out of range for a scene of {} agents",
                    self.agents
                ),
            ));
        }
        self.primary = agent;
        Ok(())
    }

    /// Records that the scene gives `cue` (even if every value of it is missing).
    pub fn declare_cue(&mut self, cue: Cue) {
        if let Some(i) = cue.visual_index() {
            self.cues[i].given = true;
        }
    }

    /// The visual cues this scene gives.
    pub fn given_cues(&self) -> impl Iterator<Item = Cue> + '_ {
        Cue::VISUAL
            .into_iter()
            .filter(|c| self.cues[c.visual_index().unwrap_or(0)].given)
    }

    /// Sets agent `agent`'s position at observed frame `frame`.
    pub fn set_position(&mut self, agent: usize, frame: usize, xy: [f64; 2]) -> Result<()> {
        self.set(Cue::Trajectory, agent, frame, 0, &xy)
    }
    /// Sets a 3D box `[h, w, l, rot_z]`.
    pub fn set_box_3d(&mut self, agent: usize, frame: usize, hwlr: [f64; 4]) -> Result<()> {
        self.set(Cue::Box3d, agent, frame, 0, &hwlr)
    }
    /// Sets a 2D box `[left, top, width, height]`.
    pub fn set_box_2d(&mut self, agent: usize, frame: usize, ltwh: [f64; 4]) -> Result<()> {
        self.set(Cue::Box2d, agent, frame, 0, &ltwh)
    }
    /// Sets one 3D joint `[x, y, z]`.
    pub fn set_joint_3d(
        &mut self,
        agent: usize,
        frame: usize,
        joint: usize,
        xyz: [f64; 3],
    ) -> Result<()> {
        self.set(Cue::Pose3d, agent, frame, joint, &xyz)
    }
    /// Sets one 2D joint `[u, v]`.
    pub fn set_joint_2d(
        &mut self,
        agent: usize,
        frame: usize,
        joint: usize,
        uv: [f64; 2],
    ) -> Result<()> {
        self.set(Cue::Pose2d, agent, frame, joint, &uv)
    }

    /// Sets one point (a position, a box, or a joint when `cue` is a pose) of
    /// `cue`; `values.len()` must be the cue's channel count. Values must be
    /// finite and representable in float32.
    pub fn set(
        &mut self,
        cue: Cue,
        agent: usize,
        frame: usize,
        joint: usize,
        values: &[f64],
    ) -> Result<()> {
        let here = || format!("agent {agent} {} frame {frame}", cue.json_key());
        if agent >= self.agents {
            return Err(Error::scene(
                here(),
                format!("agent out of range ({} agents)", self.agents),
            ));
        }
        if frame >= self.t_obs {
            return Err(Error::scene(
                here(),
                format!("frame out of range ({} observed frames)", self.t_obs),
            ));
        }
        let joints = if cue.is_pose() { self.joints } else { 1 };
        if joint >= joints {
            return Err(Error::scene(
                here(),
                format!("joint {joint} out of range ({joints} joints)"),
            ));
        }
        if values.len() != cue.channels() {
            return Err(Error::scene(
                here(),
                format!("expected {} values, found {}", cue.channels(), values.len()),
            ));
        }
        check_value_range(values).map_err(|problem| Error::scene(here(), problem))?;
        let point = (agent * self.points(cue)) + frame * joints + joint;
        let ch = cue.channels();
        let (dst, mask) = match cue.visual_index() {
            None => (&mut self.trajectory, &mut self.trajectory_mask),
            Some(i) => {
                self.cues[i].given = true;
                let c = &mut self.cues[i];
                (&mut c.values, &mut c.mask)
            }
        };
        dst[point * ch..(point + 1) * ch].copy_from_slice(values);
        mask[point] = true;
        Ok(())
    }

    /// The values of one point of `cue` (a position, a box, or joint `joint`
    /// of a pose; `joint` 0 otherwise) as [`Scene::set`] stored them, or
    /// None where missing or out of range.
    pub fn get(&self, cue: Cue, agent: usize, frame: usize, joint: usize) -> Option<&[f64]> {
        let joints = if cue.is_pose() { self.joints } else { 1 };
        if agent >= self.agents || frame >= self.t_obs || joint >= joints {
            return None;
        }
        let (values, present) = self.point(cue, agent, frame * joints + joint);
        present.then_some(values)
    }

    /// The values of one point and whether it is present.
    pub(crate) fn point(&self, cue: Cue, agent: usize, point: usize) -> (&[f64], bool) {
        let ch = cue.channels();
        let index = agent * self.points(cue) + point;
        match cue.visual_index() {
            None => (
                &self.trajectory[index * ch..(index + 1) * ch],
                self.trajectory_mask[index],
            ),
            Some(i) => {
                let c = &self.cues[i];
                (&c.values[index * ch..(index + 1) * ch], c.mask[index])
            }
        }
    }

    /// Whether `agent`'s last observed position is present (needed to be a primary).
    pub fn has_last_position(&self, agent: usize) -> bool {
        self.t_obs > 0
            && agent < self.agents
            && self.trajectory_mask[agent * self.t_obs + self.t_obs - 1]
    }
}

/// Values must be finite and fit float32 (a `1e39` would become infinite).
pub(crate) fn check_value_range(values: &[f64]) -> std::result::Result<(), String> {
    for &v in values {
        if !v.is_finite() {
            return Err(format!("value {v} is not finite"));
        }
        if v.abs() > f32::MAX as f64 {
            return Err(format!("value {v:e} overflows float32"));
        }
    }
    Ok(())
}
