//! One prediction, top to bottom (docs/model.md §4-9):
//!
//! normalise → embeddings → CMT → ST → head → de-normalise
//!
//! [`forward`] is the whole computation; [`Workspace`] holds every buffer it
//! writes, one named buffer per activation, sized once by
//! [`Workspace::new`] from the config and the most agents, so that a
//! prediction never allocates.

use crate::attention::AttentionMaps;
use crate::blocks::encoder_layer::LayerRun;
use crate::config::{Config, Cue};
use crate::error::{Error, Result};
use crate::model::Model;
use crate::normalise::{to_world, NormInputs};
use crate::scene::Scene;
use transmotion_kernels::{self as k, EncoderScratch, Pool};

/// The CMT runs on at most this many agents' stacked sequences at once: bounds
/// the workspace (jta: 64 × 435 rows) whatever `max_agents` is. A fixed
/// number, so a scene's arithmetic never depends on the session's size.
const AGENT_CHUNK: usize = 64;

/// Where in the forward pass a traced tensor comes from (for golden tests and debugging).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TracePoint {
    /// Normalised inputs of one cue, all agents in model order.
    Normalised(Cue),
    /// `[S × D]` CMT input tokens of the agent at this model index.
    Embed { agent: usize },
    /// The primary agent after CMT layer `layer` (`[S × D]`, or `[T × D]` for the pruned last layer).
    Cmt { layer: usize },
    /// `[N × T × D]` after the CMT outer residual.
    CmtOut,
    /// After ST layer `layer` (`[N·T × D]`, or for the pruned last layer the
    /// primary's `[T_pred × D]` rows of the predicted frames, `T_obs .. T`).
    St { layer: usize },
    /// `[T_pred × D]` the primary's predicted-frame tokens after the ST outer
    /// residual (the rows the head reads).
    StOut,
    /// `[T_pred × 2]` the prediction in the normalised frame.
    PredictionNormalised,
}

/// Receives intermediate tensors. The default prediction path uses
/// [`NoTrace`], which compiles to nothing.
pub trait Tracer {
    fn record(&mut self, point: TracePoint, values: &[f32]);
}

/// A tracer that records nothing.
pub struct NoTrace;
impl Tracer for NoTrace {
    #[inline(always)]
    fn record(&mut self, _: TracePoint, _: &[f32]) {}
}

/// Every buffer of a prediction, for scenes of up to `max_agents` agents
/// computed on `threads` threads. `S` is the CMT sequence length, `T` the
/// frames, `chunk = min(max_agents, AGENT_CHUNK)`.
pub(crate) struct Workspace {
    pub max_agents: usize,
    /// The normalised cues of every agent, model order.
    pub inputs: NormInputs,
    /// `[chunk·S × D]` CMT tokens of a chunk of agents: the embeddings, then
    /// each layer's output (ping-pong with `cmt_next`).
    pub cmt: Vec<f32>,
    /// `[chunk·S × D]`
    pub cmt_next: Vec<f32>,
    /// `[max_agents·T × D]` the CMT outputs with their outer residual (the
    /// ST input), then the ST activations (ping-pong with `st_next`).
    pub st: Vec<f32>,
    /// `[max_agents·T × D]`
    pub st_next: Vec<f32>,
    /// `[T_pred × D]` the primary's predicted-frame rows after the ST outer residual.
    pub queries: Vec<f32>,
    /// `[T_pred × 2]` the prediction in the normalised frame.
    pub prediction: Vec<f32>,
    /// The encoder layers' shared workspace (`k::encoder_workspace_len`):
    /// keys, values, transposed keys, the tile schedule's buffers.
    pub layer: Vec<f32>,
    /// One scratch per thread for the encoder layers.
    pub threads: Vec<EncoderScratch>,
}

impl Workspace {
    /// Allocates every buffer a prediction of up to `max_agents` agents on
    /// `threads` threads writes (the one place these sizes are decided).
    pub(crate) fn new(c: &Config, max_agents: usize, threads: usize) -> Workspace {
        let (s, t, d, f) = (c.seq_len(), c.t_total(), c.d_model, c.dim_feedforward);
        let chunk = max_agents.min(AGENT_CHUNK);
        // The longest stacked input of one layer call: a CMT chunk or the ST.
        let layer_rows = (chunk * s).max(max_agents * t);
        // The longest sequence one attention call sees.
        let longest_sequence = s.max(max_agents * t);
        Workspace {
            max_agents,
            inputs: NormInputs::new(c, max_agents),
            cmt: vec![0.0; chunk * s * d],
            cmt_next: vec![0.0; chunk * s * d],
            st: vec![0.0; max_agents * t * d],
            st_next: vec![0.0; max_agents * t * d],
            queries: vec![0.0; c.t_pred * d],
            prediction: vec![0.0; c.t_pred * 2],
            layer: vec![0.0; k::encoder_workspace_len(layer_rows, d, f)],
            threads: (0..threads)
                .map(|_| EncoderScratch::new(longest_sequence, d, f))
                .collect(),
        }
    }
}

/// Predicts `primary` of `scene` (checked by the caller against the model
/// and `ws`) into `out[T_pred]` world positions, handing intermediates to
/// `tracer` and, when asked, the primary's attention probabilities to
/// `maps` (made for this model, with room for the scene's agents).
#[allow(clippy::too_many_arguments)]
pub(crate) fn forward<T: Tracer>(
    model: &Model,
    ws: &mut Workspace,
    pool: Option<&Pool>,
    scene: &Scene,
    primary: usize,
    out: &mut [[f64; 2]],
    mut maps: Option<&mut AttentionMaps>,
    tracer: &mut T,
) -> Result<()> {
    let (c, w) = (&model.config, &model.weights);
    let (n, s, t, d) = (scene.agents(), c.seq_len(), c.t_total(), c.d_model);
    let mut run = LayerRun {
        ws: &mut ws.layer,
        scratch: &mut ws.threads,
        pool,
    };

    // 1. Normalise (docs/model.md §4): positions relative to the primary's
    // last observed position, other cues to their own last frame, in
    // float64. The primary goes first ("model order").
    let origin = ws.inputs.fill(c, scene, primary);
    for &cue in &c.cues {
        tracer.record(TracePoint::Normalised(cue), ws.inputs.all(cue, n));
    }

    // 2-3. Embeddings (§5) and the CMT (§7) over chunks of agents: their
    // sequences stacked, so the linear layers see one tall matrix; attention
    // stays within each agent. `st[m·T..]` gets agent m's first T tokens
    // after the CMT and its outer residual.
    let last_cmt = c.num_layers_local - 1;
    for c0 in (0..n).step_by(AGENT_CHUNK) {
        let agents = AGENT_CHUNK.min(n - c0);
        for (i, x) in ws.cmt.chunks_exact_mut(s * d).take(agents).enumerate() {
            model.embeddings.forward(w, x, &ws.inputs, c0 + i);
            tracer.record(TracePoint::Embed { agent: c0 + i }, x);
        }
        // The primary is agent 0 of the first chunk.
        let probs = maps
            .as_deref_mut()
            .filter(|_| c0 == 0)
            .map(|m| m.cmt_probs());
        model.cmt.forward(
            w,
            &mut ws.st[c0 * t * d..(c0 + agents) * t * d],
            &mut ws.cmt,
            &mut ws.cmt_next,
            agents,
            &mut run,
            probs,
            |layer, rows| {
                if c0 == 0 {
                    let primary_rows = if layer == last_cmt { t } else { s };
                    tracer.record(TracePoint::Cmt { layer }, &rows[..primary_rows * d]);
                }
            },
        );
    }
    tracer.record(TracePoint::CmtOut, &ws.st[..n * t * d]);

    // 4. The ST (§8) over all agents' T tokens; the primary's predicted-frame
    // rows, with the outer residual, into `queries`.
    let probs = maps.as_deref_mut().map(|m| m.st_probs(n));
    model.st.forward(
        w,
        &mut ws.queries,
        &mut ws.st,
        &mut ws.st_next,
        n,
        &mut run,
        probs,
        |layer, rows| tracer.record(TracePoint::St { layer }, rows),
    );
    tracer.record(TracePoint::StOut, &ws.queries);
    if let Some(maps) = maps {
        // Scene order and per-agent sums of the ST maps just written.
        maps.finish(n, primary);
    }

    // 5. The head (§9): 2D positions in the normalised frame.
    model.head.forward(w, &mut ws.prediction, &ws.queries);
    tracer.record(TracePoint::PredictionNormalised, &ws.prediction);

    // 6. De-normalise (§9): add the primary's last position back, in float64.
    if !to_world(out, &ws.prediction, origin) {
        return Err(Error::NonFiniteOutput { agent: primary });
    }
    Ok(())
}
