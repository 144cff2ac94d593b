//! Attention maps of the primary agent: the paper's analysis of which time
//! steps, keypoints and neighbours a prediction looks at.
//!
//! For every layer and head, the softmax probabilities
//! `softmax(Q Kᵀ / sqrt(D/H))` of the primary's T trajectory / latent-query
//! tokens (docs/model.md §15):
//!
//! - **CMT** (`local_former`): each of the primary's T rows over the S tokens
//!   of its own sequence (trajectory T, then 3D box T_obs, 2D box T_obs,
//!   3D pose T_obs·J, 2D pose T_obs·J, the cues the model has, time-major
//!   within a pose: token `t·J + j`). The trajectory block is the temporal
//!   attention, the pose blocks the spatial (per keypoint) attention.
//! - **ST** (`global_former`): each of the primary's T rows over all N·T
//!   tokens of the scene, and summed per agent.
//!
//! They are the probabilities the forward pass itself computes: when
//! [`Session::predict_with_attention`](crate::Session::predict_with_attention)
//! asks for them, each attention kernel also writes out the primary's rows of
//! its softmax (and the last ST layer computes all T of the primary's rows
//! instead of only the T_pred the head reads; those come out the same).
//! Every buffer lives in [`AttentionMaps`], sized once from the model and the
//! most agents, so this path does not allocate either.
//!
//! ST columns and per-agent sums are in **scene order** (agent `a`'s tokens
//! are columns `a·T .. (a+1)·T`), not in the model order where the primary
//! goes first.

use crate::config::{Config, Cue};
use crate::error::{Error, Result};
use crate::model::Model;
use std::ops::Range;

/// The primary agent's attention probabilities of one prediction, every layer
/// and head of both transformers. Make one per thread with
/// [`AttentionMaps::new`]; [`Session::predict_with_attention`] fills it.
#[derive(Debug, Clone)]
pub struct AttentionMaps {
    t: usize,
    t_obs: usize,
    s: usize,
    d: usize,
    heads: usize,
    layers_cmt: usize,
    layers_st: usize,
    joints: usize,
    max_agents: usize,
    cues: Vec<(Cue, Range<usize>)>, // token range of each cue within S
    agents: usize,                  // N of the last prediction (0: none yet)
    primary: usize,                 // its primary, scene index
    cmt: Vec<f32>,                  // [L_cmt × H × T × S]
    st: Vec<f32>,                   // [L_st × H × T × N·T], N of the last prediction
    st_agents: Vec<f32>,            // [L_st × H × T × N]
}

impl AttentionMaps {
    /// Room for the maps of `model` on scenes of up to `max_agents` agents.
    pub fn new(model: &Model, max_agents: usize) -> Result<AttentionMaps> {
        let c = model.config();
        if max_agents == 0 {
            return Err(Error::InvalidArgument(
                "attention maps need room for at least 1 agent".into(),
            ));
        }
        c.check_person_rows(max_agents)?;
        let (t, s, d, h) = (c.t_total(), c.seq_len(), c.d_model, c.num_heads);
        let mut cues = Vec::with_capacity(c.cues.len());
        let mut start = 0;
        for &cue in &c.cues {
            let n = c.tokens_of(cue);
            cues.push((cue, start..start + n));
            start += n;
        }
        Ok(AttentionMaps {
            t,
            t_obs: c.t_obs,
            s,
            d,
            heads: h,
            layers_cmt: c.num_layers_local,
            layers_st: c.num_layers_global,
            joints: c.joints,
            max_agents,
            cues,
            agents: 0,
            primary: 0,
            cmt: vec![0.0; c.num_layers_local * h * t * s],
            st: vec![0.0; c.num_layers_global * h * t * max_agents * t],
            st_agents: vec![0.0; c.num_layers_global * h * t * max_agents],
        })
    }

    /// T: query rows per map (the primary's observed frames, then its latent queries).
    pub fn rows(&self) -> usize {
        self.t
    }
    pub fn t_obs(&self) -> usize {
        self.t_obs
    }
    /// S: CMT tokens per agent (columns of a CMT map).
    pub fn seq_len(&self) -> usize {
        self.s
    }
    pub fn heads(&self) -> usize {
        self.heads
    }
    pub fn layers_cmt(&self) -> usize {
        self.layers_cmt
    }
    pub fn layers_st(&self) -> usize {
        self.layers_st
    }
    pub fn joints(&self) -> usize {
        self.joints
    }
    pub fn max_agents(&self) -> usize {
        self.max_agents
    }
    /// N of the last prediction (0 before the first, or after a failed one).
    pub fn agents(&self) -> usize {
        self.agents
    }
    /// The primary (scene index) of the last prediction.
    pub fn primary(&self) -> usize {
        self.primary
    }

    /// The CMT token range of `cue` (None if the model lacks it).
    pub fn cue_tokens(&self, cue: Cue) -> Option<Range<usize>> {
        self.cues
            .iter()
            .find(|(c, _)| *c == cue)
            .map(|(_, r)| r.clone())
    }

    /// The model's cues with their CMT token ranges, in sequence order.
    pub fn cue_ranges(&self) -> impl Iterator<Item = (Cue, Range<usize>)> + '_ {
        self.cues.iter().map(|(c, r)| (*c, r.clone()))
    }

    fn filled(&self) -> bool {
        self.agents > 0
    }

    /// `[T × S]`: CMT layer `layer`, head `head`; row `i` is the primary's
    /// token `i` over its S tokens. None if out of range or nothing predicted yet.
    pub fn cmt(&self, layer: usize, head: usize) -> Option<&[f32]> {
        if !self.filled() || layer >= self.layers_cmt || head >= self.heads {
            return None;
        }
        let n = self.t * self.s;
        let at = (layer * self.heads + head) * n;
        Some(&self.cmt[at..at + n])
    }

    /// `[T × N·T]`: ST layer `layer`, head `head`; columns in scene order
    /// (agent `a`'s tokens at `a·T .. (a+1)·T`).
    pub fn st(&self, layer: usize, head: usize) -> Option<&[f32]> {
        if !self.filled() || layer >= self.layers_st || head >= self.heads {
            return None;
        }
        let n = self.t * self.agents * self.t;
        let at = (layer * self.heads + head) * n;
        Some(&self.st[at..at + n])
    }

    /// `[T × N]`: [`AttentionMaps::st`] summed over each agent's T tokens (scene order).
    pub fn st_agents(&self, layer: usize, head: usize) -> Option<&[f32]> {
        if !self.filled() || layer >= self.layers_st || head >= self.heads {
            return None;
        }
        let n = self.t * self.agents;
        let at = (layer * self.heads + head) * n;
        Some(&self.st_agents[at..at + n])
    }

    /// Temporal attention of CMT layer `layer`: `out[t]` for each observed
    /// frame `t < T_obs` is the attention on the primary's trajectory token
    /// `t`, averaged over the heads and over the T_pred latent-query rows
    /// (the rows the prediction is read from). `out.len()` must be T_obs.
    pub fn temporal(&self, layer: usize, out: &mut [f32]) -> Result<()> {
        self.average_queries(layer, 0..self.t_obs, 1, out)
    }

    /// Spatial attention of CMT layer `layer` on the keypoints of pose `cue`:
    /// `out[j]` is the attention on joint `j` summed over the observed frames,
    /// averaged over heads and latent-query rows. `out.len()` must be the
    /// joint count; an error if the model lacks the cue.
    pub fn keypoints(&self, layer: usize, cue: Cue, out: &mut [f32]) -> Result<()> {
        let range = match self.cue_tokens(cue) {
            Some(r) if cue.is_pose() => r,
            _ => {
                return Err(Error::InvalidArgument(format!(
                    "the model has no {} pose cue",
                    cue.name()
                )))
            }
        };
        self.average_queries(layer, range, self.joints, out)
    }

    /// `out[k]` = Σ over tokens `range.start + m·out.len() + k` of the CMT
    /// map, averaged over heads and the latent-query rows.
    fn average_queries(
        &self,
        layer: usize,
        range: Range<usize>,
        groups: usize,
        out: &mut [f32],
    ) -> Result<()> {
        if layer >= self.layers_cmt || !self.filled() {
            return Err(Error::InvalidArgument(format!(
                "CMT layer {layer} of {} (after a successful prediction)",
                self.layers_cmt
            )));
        }
        let width = if groups == 1 { range.len() } else { groups };
        if out.len() != width {
            return Err(Error::InvalidArgument(format!(
                "output holds {} values, expected {width}",
                out.len()
            )));
        }
        out.fill(0.0);
        for head in 0..self.heads {
            let map = self.cmt(layer, head).unwrap_or(&[]);
            for row in map.chunks_exact(self.s).skip(self.t_obs) {
                for (i, &p) in row[range.clone()].iter().enumerate() {
                    out[i % width] += p;
                }
            }
        }
        let norm = (self.heads * (self.t - self.t_obs)) as f32;
        for o in out.iter_mut() {
            *o /= norm;
        }
        Ok(())
    }

    /// Checks that the maps fit a model of config `c` and a scene of `agents` agents.
    pub(crate) fn check(&self, c: &Config, agents: usize) -> Result<()> {
        let fits = self.t == c.t_total()
            && self.s == c.seq_len()
            && self.d == c.d_model
            && self.heads == c.num_heads
            && self.layers_cmt == c.num_layers_local
            && self.layers_st == c.num_layers_global;
        if !fits {
            return Err(Error::InvalidArgument(
                "the attention maps were made for a model of another shape".into(),
            ));
        }
        if agents > self.max_agents {
            return Err(Error::TooManyAgents {
                agents,
                max: self.max_agents,
                limit: "attention maps",
            });
        }
        Ok(())
    }

    /// Forgets the last prediction (before a new one, or after a failed one).
    pub(crate) fn clear(&mut self) {
        self.agents = 0;
    }

    /// Where the forward pass writes the CMT probabilities: `[L_cmt × H × T × S]`.
    pub(crate) fn cmt_probs(&mut self) -> &mut [f32] {
        &mut self.cmt
    }

    /// Where the forward pass writes the ST probabilities of a scene of `n`
    /// agents: `[L_st × H × T × n·T]`, columns in model order until
    /// [`AttentionMaps::finish`].
    pub(crate) fn st_probs(&mut self, n: usize) -> &mut [f32] {
        &mut self.st[..self.layers_st * self.heads * self.t * n * self.t]
    }

    /// After the forward pass: puts the ST columns in scene order (model
    /// order has `primary` first, so scene order is the first `primary + 1`
    /// agents' blocks rotated by one) and sums them per agent.
    pub(crate) fn finish(&mut self, n: usize, primary: usize) {
        let t = self.t;
        for (row, sums) in self
            .st
            .chunks_exact_mut(n * t)
            .zip(self.st_agents.chunks_exact_mut(n))
            .take(self.layers_st * self.heads * t)
        {
            row[..(primary + 1) * t].rotate_left(t);
            for (sum, agent) in sums.iter_mut().zip(row.chunks_exact(t)) {
                *sum = agent.iter().map(|&p| p as f64).sum::<f64>() as f32;
            }
        }
        self.agents = n;
        self.primary = primary;
    }
}
