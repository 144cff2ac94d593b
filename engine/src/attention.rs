//! Attention maps of the primary agent: the paper's analysis of which time
//! steps, keypoints and neighbours a prediction looks at.
//!
//! For every layer and head, the softmax probabilities
//! `softmax(Q Kᵀ / sqrt(D/H))` of the primary's T trajectory / latent-query
//! tokens (model.md §3-5):
//!
//! - **CMT** (`local_former`): each of the primary's T rows over the S tokens
//!   of its own sequence (trajectory T, then 3D box T_obs, 2D box T_obs,
//!   3D pose T_obs·J, 2D pose T_obs·J, the cues the model has, time-major
//!   within a pose: token `t·J + j`). The trajectory block is the temporal
//!   attention, the pose blocks the spatial (per keypoint) attention.
//! - **ST** (`global_former`): each of the primary's T rows over all N·T
//!   tokens of the scene, and summed per agent.
//!
//! The default prediction path is untouched: [`Session::predict_with_attention`]
//! runs the ordinary forward with a tracer that receives every layer's input
//! (`TracePoint::Embed`, `Cmt`, `CmtOut`, `St`) and recomputes the primary's
//! query and all key projections from the layer's `in_proj` weights. Every
//! buffer lives in [`AttentionMaps`], sized once from the model and the most
//! agents, so this path does not allocate either.
//!
//! ST columns and per-agent sums are in **scene order** (agent `a`'s tokens
//! are columns `a·T .. (a+1)·T`), not in the model order where the primary
//! goes first.

use crate::config::{Config, Cue};
use crate::error::{Error, Result};
use crate::model::Model;
use crate::normalise::scene_agent;
use crate::scene::Scene;
use crate::session::{Session, TracePoint, Tracer};
use std::ops::Range;
use transmotion_kernels as k;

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
    q: Vec<f32>,                    // [T × D] the primary's queries of one layer
    keys: Vec<f32>,                 // [max(S, max_agents·T) × D]
    row: Vec<f64>,                  // [max(S, max_agents·T)] one row of scores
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
        if max_agents > c.person_rows {
            return Err(Error::TooManyAgents {
                agents: max_agents,
                max: c.person_rows,
                limit: "rows of the model's person table",
            });
        }
        let (t, s, d, h) = (c.t_total(), c.seq_len(), c.d_model, c.num_heads);
        let mut cues = Vec::with_capacity(c.cues.len());
        let mut start = 0;
        for &cue in &c.cues {
            let n = c.tokens_of(cue);
            cues.push((cue, start..start + n));
            start += n;
        }
        let rows = s.max(max_agents * t);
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
            q: vec![0.0; t * d],
            keys: vec![0.0; rows * d],
            row: vec![0.0; rows],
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

    fn fits(&self, c: &Config) -> bool {
        self.t == c.t_total()
            && self.s == c.seq_len()
            && self.d == c.d_model
            && self.heads == c.num_heads
            && self.layers_cmt == c.num_layers_local
            && self.layers_st == c.num_layers_global
    }

    /// Writes the maps of the last prediction as one JSON object: the
    /// primary's id, the CMT token ranges, `cmt[layer][head][row][token]`,
    /// `st[layer][head][row][token]` (scene order), `st_agents[layer][head][row][agent]`,
    /// and the last CMT layer's `temporal` summary. `scene` is the scene predicted.
    pub fn write_json(&self, out: &mut String, scene: &Scene) {
        use std::fmt::Write;
        let ids: Vec<String> = (0..self.agents).map(|a| json_string(scene.id(a))).collect();
        let _ = write!(
            out,
            "{{\"id\":{},\"agent\":{},\"t_obs\":{},\"t_pred\":{},\"heads\":{},\"agents\":[{}],\"cmt_tokens\":[",
            json_string(scene.id(self.primary)),
            self.primary,
            self.t_obs,
            self.t - self.t_obs,
            self.heads,
            ids.join(",")
        );
        for (i, (cue, r)) in self.cue_ranges().enumerate() {
            let sep = if i > 0 { "," } else { "" };
            let _ = write!(
                out,
                "{sep}{{\"cue\":\"{}\",\"start\":{},\"count\":{}}}",
                cue.json_key(),
                r.start,
                r.len()
            );
        }
        out.push_str("],\"cmt\":");
        self.write_stack(out, self.layers_cmt, self.s, |l, h| self.cmt(l, h));
        out.push_str(",\"st\":");
        self.write_stack(out, self.layers_st, self.agents * self.t, |l, h| {
            self.st(l, h)
        });
        out.push_str(",\"st_agents\":");
        self.write_stack(out, self.layers_st, self.agents, |l, h| {
            self.st_agents(l, h)
        });
        let mut temporal = vec![0f32; self.t_obs];
        if self.temporal(self.layers_cmt - 1, &mut temporal).is_ok() {
            out.push_str(",\"temporal\":");
            write_row(out, &temporal);
        }
        out.push('}');
    }

    fn write_stack<'a>(
        &'a self,
        out: &mut String,
        layers: usize,
        width: usize,
        get: impl Fn(usize, usize) -> Option<&'a [f32]>,
    ) {
        out.push('[');
        for l in 0..layers {
            out.push_str(if l > 0 { ",[" } else { "[" });
            for h in 0..self.heads {
                out.push_str(if h > 0 { ",[" } else { "[" });
                let map = get(l, h).unwrap_or(&[]);
                for (i, row) in map.chunks_exact(width.max(1)).enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    write_row(out, row);
                }
                out.push(']');
            }
            out.push(']');
        }
        out.push(']');
    }
}

fn write_row(out: &mut String, row: &[f32]) {
    use std::fmt::Write;
    out.push('[');
    for (i, v) in row.iter().enumerate() {
        let sep = if i > 0 { "," } else { "" };
        let _ = write!(out, "{sep}{v}");
    }
    out.push(']');
}

fn json_string(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

/// Receives each layer's input during the forward pass and computes the
/// primary's attention rows of that layer into the maps.
struct AttentionTracer<'a> {
    model: &'a Model,
    maps: &'a mut AttentionMaps,
    primary: usize,
}

impl Tracer for AttentionTracer<'_> {
    fn record(&mut self, point: TracePoint, values: &[f32]) {
        let (lc, ls) = (self.maps.layers_cmt, self.maps.layers_st);
        match point {
            // CMT layer 0's input is the primary's embedding (model index 0);
            // layer l + 1's input is layer l's output.
            TracePoint::Embed { agent: 0 } => self.cmt_layer(0, values),
            TracePoint::Cmt { layer } if layer + 1 < lc => self.cmt_layer(layer + 1, values),
            TracePoint::CmtOut => self.st_layer(0, values),
            TracePoint::St { layer } if layer + 1 < ls => self.st_layer(layer + 1, values),
            _ => {}
        }
    }
}

impl AttentionTracer<'_> {
    /// Query projections of the first T rows and key projections of every row
    /// of `x[rows × D]` with layer `layer`'s `in_proj` weights.
    fn project(&mut self, layer: &crate::blocks::encoder_layer::EncoderLayer, x: &[f32]) -> usize {
        let m = &mut *self.maps;
        let (t, d) = (m.t, m.d);
        let rows = x.len() / d;
        let (w, b) = layer.in_proj(&self.model.weights);
        k::linear(&mut m.q, &x[..t * d], &w[..d * d], &b[..d], t, d, d);
        k::linear(
            &mut m.keys[..rows * d],
            x,
            &w[d * d..2 * d * d],
            &b[d..2 * d],
            rows,
            d,
            d,
        );
        rows
    }

    fn cmt_layer(&mut self, layer: usize, x: &[f32]) {
        let model = self.model;
        let enc = &model.cmt.stack.layers()[layer];
        let rows = self.project(enc, x);
        let m = &mut *self.maps;
        debug_assert_eq!(rows, m.s);
        let (t, s, heads) = (m.t, m.s, m.heads);
        for h in 0..heads {
            for i in 0..t {
                m.softmax_row(h, i, rows);
                let at = ((layer * heads + h) * t + i) * s;
                for (dst, &p) in m.cmt[at..at + s].iter_mut().zip(&m.row) {
                    *dst = p as f32;
                }
            }
        }
    }

    fn st_layer(&mut self, layer: usize, x: &[f32]) {
        let model = self.model;
        let enc = &model.st.stack.layers()[layer];
        let rows = self.project(enc, x);
        let primary = self.primary;
        let m = &mut *self.maps;
        let (t, heads) = (m.t, m.heads);
        let n = rows / t;
        m.agents = n;
        let width = n * t;
        for h in 0..heads {
            for i in 0..t {
                m.softmax_row(h, i, rows);
                let at = ((layer * heads + h) * t + i) * width;
                let at_agents = ((layer * heads + h) * t + i) * n;
                for model_agent in 0..n {
                    let a = scene_agent(model_agent, primary);
                    let src = &m.row[model_agent * t..(model_agent + 1) * t];
                    let dst = &mut m.st[at + a * t..at + (a + 1) * t];
                    let mut sum = 0f64;
                    for (d, &p) in dst.iter_mut().zip(src) {
                        *d = p as f32;
                        sum += p;
                    }
                    m.st_agents[at_agents + a] = sum as f32;
                }
            }
        }
    }
}

impl AttentionMaps {
    /// `row[..cols]` = softmax over the keys of query `i`, head `h`
    /// (float64 dot products and normalisation, as the kernels' naive twin).
    fn softmax_row(&mut self, h: usize, i: usize, cols: usize) {
        let (d, dh) = (self.d, self.d / self.heads);
        let scale = 1.0 / (dh as f64).sqrt();
        let q = &self.q[i * d + h * dh..i * d + (h + 1) * dh];
        let row = &mut self.row[..cols];
        let mut max = f64::NEG_INFINITY;
        for (j, r) in row.iter_mut().enumerate() {
            let kj = &self.keys[j * d + h * dh..j * d + (h + 1) * dh];
            let dot: f64 = q.iter().zip(kj).map(|(&a, &b)| a as f64 * b as f64).sum();
            *r = dot * scale;
            max = max.max(*r);
        }
        let mut sum = 0f64;
        for r in row.iter_mut() {
            *r = (*r - max).exp();
            sum += *r;
        }
        for r in row.iter_mut() {
            *r /= sum;
        }
    }
}

impl Session<'_> {
    /// [`Session::predict_agent`], also filling `maps` with the primary's
    /// attention probabilities of every layer and head (module docs). The
    /// prediction is exactly the one `predict_agent` gives; `maps` must come
    /// from this model and have room for the scene's agents. Does not allocate.
    pub fn predict_with_attention(
        &mut self,
        scene: &Scene,
        agent: usize,
        out: &mut [[f32; 2]],
        maps: &mut AttentionMaps,
    ) -> Result<()> {
        let model = self.model();
        if !maps.fits(model.config()) {
            return Err(Error::InvalidArgument(
                "the attention maps were made for a model of another shape".into(),
            ));
        }
        if scene.agents() > maps.max_agents {
            return Err(Error::TooManyAgents {
                agents: scene.agents(),
                max: maps.max_agents,
                limit: "attention maps",
            });
        }
        maps.agents = 0;
        maps.primary = agent;
        let mut tracer = AttentionTracer {
            model,
            maps,
            primary: agent,
        };
        let result = self.predict_traced(scene, agent, out, &mut tracer);
        if result.is_err() {
            maps.agents = 0;
        }
        result
    }
}
