//! One prediction, top to bottom (docs/model.md §4-9):
//!
//! normalise → embeddings → CMT → ST → head → de-normalise
//!
//! [`forward`] is the whole computation, for one primary or a batch of them
//! (every agent of a frame): the batch runs in groups of scenes, and
//! [`forward_group`] is one group's pass; a single prediction is a group of
//! one. [`Workspace`] holds every buffer it writes, one named buffer per
//! activation, sized once by [`Workspace::new`] from the config and the most
//! agents, so that a prediction never allocates.

use crate::attention::AttentionMaps;
use crate::blocks::encoder_layer::LayerRun;
use crate::config::{Config, Cue};
use crate::error::{Error, Result};
use crate::model::Model;
use crate::normalise::{to_world, Heading, NormInputs};
use crate::plan::Plan;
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

/// One primary to predict: its scene, and which of the scene's agents it is.
#[derive(Clone, Copy)]
pub(crate) struct Job<'s> {
    pub scene: &'s Scene,
    pub primary: usize,
}

/// The primaries of one forward call, in output order.
pub(crate) trait Jobs: Sync {
    fn len(&self) -> usize;
    fn get(&self, i: usize) -> Job<'_>;
}

/// One scene's primary (a single prediction, with tracing or maps).
pub(crate) struct One<'s>(pub Job<'s>);
impl Jobs for One<'_> {
    fn len(&self) -> usize {
        1
    }
    fn get(&self, _: usize) -> Job<'_> {
        self.0
    }
}

/// Every scene's own primary (`Session::predict_batch`).
pub(crate) struct EachPrimary<'s>(pub &'s [Scene]);
impl Jobs for EachPrimary<'_> {
    fn len(&self) -> usize {
        self.0.len()
    }
    fn get(&self, i: usize) -> Job<'_> {
        Job {
            scene: &self.0[i],
            primary: self.0[i].primary(),
        }
    }
}

/// Every agent of one scene as the primary in turn (`Session::predict_all`).
pub(crate) struct EveryAgent<'s>(pub &'s Scene);
impl Jobs for EveryAgent<'_> {
    fn len(&self) -> usize {
        self.0.agents()
    }
    fn get(&self, i: usize) -> Job<'_> {
        Job {
            scene: self.0,
            primary: i,
        }
    }
}

/// A batch runs in groups of scenes with at most this many agents together
/// (or one scene, if it alone has more): the workspace, and so the cache
/// footprint of a group's tokens, keys and values, stays bounded whatever
/// the batch. 64 measured faster than 256 on a dense frame
/// (benches/notes.md, "Batch groups"): past that, the group's keys and
/// values leave the cache faster than one call per layer saves.
pub(crate) const GROUP_AGENTS: usize = 64;

/// Every buffer of a forward call: groups of up to `group_agents` agents
/// (`max(max_agents, GROUP_AGENTS)`: a group of scenes has at most
/// `GROUP_AGENTS`, a larger scene is a group of its own), each scene of up
/// to `max_agents` agents, on `threads` threads. `S` is the CMT sequence
/// length, `T` the frames, `chunk = min(group_agents, AGENT_CHUNK)`; `A` is
/// an agent's index in its group (scenes side by side, each in model order:
/// its primary first).
pub(crate) struct Workspace {
    pub max_agents: usize,
    /// The normalised cues of the group's agents (`A` order).
    pub inputs: NormInputs,
    /// `[group_agents]` each agent's row of the person table: its index in
    /// its own scene's model order.
    pub person_rows: Vec<usize>,
    /// `[group_agents + 1]` the first ST row of each scene of the group
    /// (`T` per agent), and the end.
    pub st_starts: Vec<usize>,
    /// `[group_agents]` each scene's origin (its primary's last observed position).
    pub origins: Vec<[f64; 2]>,
    /// `[group_agents]` each scene's turn (canonical-heading models only:
    /// `normalise::Heading`).
    pub headings: Vec<Heading>,
    /// `[chunk·S × D]` CMT tokens of a chunk of agents: the embeddings, then
    /// each layer's output (ping-pong with `cmt_next`).
    pub cmt: Vec<f32>,
    /// `[chunk·S × D]`
    pub cmt_next: Vec<f32>,
    /// `[group_agents·T × D]` the CMT outputs with their outer residual (the
    /// ST input), then the ST activations (ping-pong with `st_next`).
    pub st: Vec<f32>,
    /// `[group_agents·T × D]`
    pub st_next: Vec<f32>,
    /// `[group_agents·T_pred × D]` each primary's predicted-frame rows after
    /// the ST outer residual.
    pub queries: Vec<f32>,
    /// `[group_agents·T_pred × 2]` the predictions in the normalised frame.
    pub prediction: Vec<f32>,
    /// The encoder layers' shared workspace (`k::encoder_workspace_len`):
    /// keys, values, transposed keys, the tile schedule's buffers.
    pub layer: Vec<f32>,
    /// One scratch per thread for the encoder layers.
    pub threads: Vec<EncoderScratch>,
    /// The micro-kernel variant of each CMT and ST product (`crate::plan`;
    /// the session's plan, the same bits on every plan).
    pub plan: Plan,
}

impl Workspace {
    /// Allocates every buffer a forward call over scenes of up to
    /// `max_agents` agents on `threads` threads writes (the one place these
    /// sizes are decided).
    pub(crate) fn new(c: &Config, max_agents: usize, threads: usize) -> Workspace {
        let (s, t, d, f) = (c.seq_len(), c.t_total(), c.d_model, c.dim_feedforward);
        let group_agents = max_agents.max(GROUP_AGENTS);
        let chunk = group_agents.min(AGENT_CHUNK);
        // The longest stacked input of one layer call: a CMT chunk or a group's ST.
        let layer_rows = (chunk * s).max(group_agents * t);
        // The longest sequence one attention call sees: one agent's CMT or one scene's ST.
        let longest_sequence = s.max(max_agents * t);
        Workspace {
            max_agents,
            inputs: NormInputs::new(c, group_agents),
            person_rows: vec![0; group_agents],
            st_starts: vec![0; group_agents + 1],
            origins: vec![[0.0; 2]; group_agents],
            headings: vec![Heading::NONE; group_agents],
            cmt: vec![0.0; chunk * s * d],
            cmt_next: vec![0.0; chunk * s * d],
            st: vec![0.0; group_agents * t * d],
            st_next: vec![0.0; group_agents * t * d],
            queries: vec![0.0; group_agents * c.t_pred * d],
            prediction: vec![0.0; group_agents * c.t_pred * 2],
            layer: vec![0.0; k::encoder_workspace_len(layer_rows, d, f)],
            threads: (0..threads)
                .map(|_| EncoderScratch::new(longest_sequence, d, f))
                .collect(),
            plan: Plan::FIXED,
        }
    }
}

/// Predicts every job's primary (each checked by the caller against the
/// model and `ws`) into `out[jobs × T_pred]` world positions, in job order.
/// The jobs run in groups ([`GROUP_AGENTS`]); within a group every linear
/// layer sees all its scenes' rows at once and the ST runs each scene as a
/// sequence of its own, so each result is bit for bit the one its scene gets
/// alone (the kernels compute each row on its own; on the portable path,
/// where that does not hold, each scene is a group of its own).
///
/// How the threads share the work: a batch of at least as many groups as
/// threads runs **group-parallel**, each thread taking whole groups, one at
/// a time in order, on its own workspace (`ws[tid]`) with single-threaded
/// kernels: no barrier inside a group. Otherwise (one scene, a few large
/// ones) the groups run one after the other with every thread inside each
/// layer, on `ws[0]`. Either way a group's arithmetic is the same (the
/// kernels give the same bits on any thread count).
///
/// `tracer` and `maps` (made for this model, with room for the scene's
/// agents) are for a single job: intermediates are handed to `tracer` only
/// when there is one job, and `maps` gets the primary's attention
/// probabilities.
pub(crate) fn forward<T: Tracer>(
    model: &Model,
    ws: &mut [Workspace],
    pool: Option<&Pool>,
    jobs: &impl Jobs,
    out: &mut [[f64; 2]],
    mut maps: Option<&mut AttentionMaps>,
    tracer: &mut T,
) -> Result<()> {
    let t_pred = model.config.t_pred;
    debug_assert!(maps.is_none() || jobs.len() == 1);
    // On the portable kernel path a product's bits may depend on its row
    // count, so there each scene is a group of its own: the same bits as
    // alone, without the batching.
    let cap = if k::rows_independent_of_batch() {
        GROUP_AGENTS
    } else {
        0
    };
    let threads = pool.map_or(1, Pool::threads).min(ws.len());
    if threads > 1 && maps.is_none() && count_groups(jobs, cap, threads) >= threads {
        return forward_group_parallel(model, &mut ws[..threads], pool, jobs, cap, out);
    }
    let mut b0 = 0;
    while b0 < jobs.len() {
        let range = next_group(jobs, b0, cap);
        let group = Group { jobs, range };
        let out = &mut out[group.range.start * t_pred..group.range.end * t_pred];
        forward_group(model, &mut ws[0], pool, &group, maps.as_deref_mut(), tracer)?;
        group_to_world(&ws[0], &group, t_pred, out)?;
        b0 = group.range.end;
    }
    Ok(())
}

/// The group starting at job `b0`: as many jobs as fit in `cap` agents
/// together, at least one.
fn next_group(jobs: &impl Jobs, b0: usize, cap: usize) -> std::ops::Range<usize> {
    let (mut b1, mut agents) = (b0, 0);
    while b1 < jobs.len() {
        let n = jobs.get(b1).scene.agents();
        if b1 > b0 && agents + n > cap {
            break;
        }
        agents += n;
        b1 += 1;
    }
    b0..b1
}

/// How many groups `jobs` make, counting no further than `enough`.
fn count_groups(jobs: &impl Jobs, cap: usize, enough: usize) -> usize {
    let (mut b0, mut groups) = (0, 0);
    while b0 < jobs.len() && groups < enough {
        b0 = next_group(jobs, b0, cap).end;
        groups += 1;
    }
    groups
}

/// The group-parallel schedule of [`forward`]: each thread of `pool` takes
/// the next group (the groups and their order are the sequential ones),
/// computes it on its own workspace with single-threaded kernels, and writes
/// its predictions into `out`. On a non-finite prediction, the error of the
/// earliest job (as the sequential schedule reports). Does not allocate.
fn forward_group_parallel(
    model: &Model,
    ws: &mut [Workspace],
    pool: Option<&Pool>,
    jobs: &impl Jobs,
    cap: usize,
    out: &mut [[f64; 2]],
) -> Result<()> {
    use std::sync::{Mutex, PoisonError};
    let t_pred = model.config.t_pred;
    let next = Mutex::new(0usize);
    let out = Mutex::new(out);
    let first_error: Mutex<Option<(usize, Error)>> = Mutex::new(None);
    // One task per group, claimed by whichever threads are there (a worker
    // still asleep when the batch starts joins when it wakes); each task
    // takes the next group in order.
    let groups = count_groups(jobs, cap, usize::MAX);
    k::for_each_block(pool, ws, groups, [], |ws, _, []| {
        let range = {
            let mut b0 = next.lock().unwrap_or_else(PoisonError::into_inner);
            let range = next_group(jobs, *b0, cap);
            *b0 = range.end;
            range
        };
        let group = Group { jobs, range };
        let done = forward_group(model, ws, None, &group, None, &mut NoTrace).and_then(|()| {
            let mut out = out.lock().unwrap_or_else(PoisonError::into_inner);
            let r = &group.range;
            group_to_world(
                ws,
                &group,
                t_pred,
                &mut out[r.start * t_pred..r.end * t_pred],
            )
        });
        if let Err(e) = done {
            let mut first = first_error.lock().unwrap_or_else(PoisonError::into_inner);
            if first.as_ref().is_none_or(|(b, _)| group.range.start < *b) {
                *first = Some((group.range.start, e));
            }
        }
    });
    match first_error
        .into_inner()
        .unwrap_or_else(PoisonError::into_inner)
    {
        Some((_, e)) => Err(e),
        None => Ok(()),
    }
}

/// Jobs `range` of `jobs`: one group of a forward call.
struct Group<'j, J> {
    jobs: &'j J,
    range: std::ops::Range<usize>,
}

impl<J: Jobs> Group<'_, J> {
    fn len(&self) -> usize {
        self.range.len()
    }
    fn get(&self, g: usize) -> Job<'_> {
        self.jobs.get(self.range.start + g)
    }
}

/// One group's forward pass, top to bottom (docs/model.md §4-9), up to the
/// predictions in the normalised frame (`ws.prediction`, with the origins in
/// `ws.origins`); [`group_to_world`] is the last step.
fn forward_group<J: Jobs, T: Tracer>(
    model: &Model,
    ws: &mut Workspace,
    pool: Option<&Pool>,
    group: &Group<'_, J>,
    mut maps: Option<&mut AttentionMaps>,
    tracer: &mut T,
) -> Result<()> {
    let (c, w) = (&model.config, &model.weights);
    let (s, t, d, t_pred) = (c.seq_len(), c.t_total(), c.d_model, c.t_pred);
    let (scenes, single) = (group.len(), group.jobs.len() == 1);
    let mut run = LayerRun {
        ws: &mut ws.layer,
        scratch: &mut ws.threads,
        pool,
        plan: ws.plan.cmt,
    };

    // 1. Normalise (docs/model.md §4): each scene's positions relative to its
    // primary's last observed position, other cues to their own last frame,
    // in float64; each scene in model order (its primary first), scenes side
    // by side. `st_starts[g]` is scene g's first ST row.
    let mut first = 0;
    for g in 0..scenes {
        let job = group.get(g);
        let n = job.scene.agents();
        ws.origins[g] = ws.inputs.fill(c, job.scene, job.primary, first);
        for (local, row) in ws.person_rows[first..first + n].iter_mut().enumerate() {
            *row = local;
        }
        ws.st_starts[g] = first * t;
        first += n;
    }
    let agents = first;
    ws.st_starts[scenes] = agents * t;
    if single {
        for &cue in &c.cues {
            tracer.record(TracePoint::Normalised(cue), ws.inputs.all(cue, agents));
        }
    }
    // A canonical-heading model turns each scene so that its primary's last
    // step points along +x (after the normalised inputs were traced: the
    // reference turns them inside its forward).
    if c.canonical_heading {
        for g in 0..scenes {
            let (first, end) = (ws.st_starts[g] / t, ws.st_starts[g + 1] / t);
            ws.headings[g] = ws.inputs.heading(first, c.t_obs);
            ws.inputs.turn(first..end, ws.headings[g]);
        }
    }

    // 2-3. Embeddings (§5) and the CMT (§7) over chunks of agents, whichever
    // scenes they belong to: their sequences stacked, so the linear layers
    // see one tall matrix; attention stays within each agent. `st[A·T..]`
    // gets agent A's first T tokens after the CMT and its outer residual.
    let last_cmt = c.num_layers_local - 1;
    for c0 in (0..agents).step_by(AGENT_CHUNK) {
        let chunk = AGENT_CHUNK.min(agents - c0);
        for (i, x) in ws.cmt.chunks_exact_mut(s * d).take(chunk).enumerate() {
            let a = c0 + i;
            model
                .embeddings
                .forward(w, x, &ws.inputs, a, ws.person_rows[a]);
            if single {
                tracer.record(TracePoint::Embed { agent: a }, x);
            }
        }
        // The (single) primary is agent 0 of the first chunk.
        let probs = maps
            .as_deref_mut()
            .filter(|_| c0 == 0)
            .map(|m| m.cmt_probs());
        model.cmt.forward(
            w,
            &mut ws.st[c0 * t * d..(c0 + chunk) * t * d],
            &mut ws.cmt,
            &mut ws.cmt_next,
            chunk,
            &mut run,
            probs,
            |layer, rows| {
                if single && c0 == 0 {
                    let primary_rows = if layer == last_cmt { t } else { s };
                    tracer.record(TracePoint::Cmt { layer }, &rows[..primary_rows * d]);
                }
            },
        );
    }
    if single {
        tracer.record(TracePoint::CmtOut, &ws.st[..agents * t * d]);
    }

    // 4. The ST (§8): each scene's agents' T tokens a sequence of its own,
    // all the group's scenes in one call per layer; each primary's
    // predicted-frame rows, with the outer residual, into `queries`.
    let probs = maps.as_deref_mut().map(|m| m.st_probs(agents));
    run.plan = ws.plan.st;
    model.st.forward(
        w,
        &mut ws.queries,
        &mut ws.st,
        &mut ws.st_next,
        &ws.st_starts[..=scenes],
        &mut run,
        probs,
        |layer, rows| {
            if single {
                tracer.record(TracePoint::St { layer }, rows)
            }
        },
    );
    let queries = &ws.queries[..scenes * t_pred * d];
    if single {
        tracer.record(TracePoint::StOut, queries);
    }
    if let Some(maps) = maps {
        // Scene order and per-agent sums of the ST maps just written.
        maps.finish(agents, group.get(0).primary);
    }

    // 5. The head (§9): 2D positions in the normalised frame (turned back
    // for a canonical-heading model).
    model.head.forward(w, &mut ws.prediction, queries, scenes);
    if c.canonical_heading {
        for (g, pred) in ws.prediction[..scenes * t_pred * 2]
            .chunks_exact_mut(t_pred * 2)
            .enumerate()
        {
            ws.headings[g].turn_back(pred);
        }
    }
    let prediction = &ws.prediction[..scenes * t_pred * 2];
    if single {
        tracer.record(TracePoint::PredictionNormalised, prediction);
    }

    Ok(())
}

/// Step 6, de-normalise (§9): each primary's prediction of the group just
/// computed on `ws`, its last position added back in float64, into
/// `out[group × T_pred]`.
fn group_to_world<J: Jobs>(
    ws: &Workspace,
    group: &Group<'_, J>,
    t_pred: usize,
    out: &mut [[f64; 2]],
) -> Result<()> {
    let prediction = &ws.prediction[..group.len() * t_pred * 2];
    for (g, (out, pred)) in out
        .chunks_exact_mut(t_pred)
        .zip(prediction.chunks_exact(t_pred * 2))
        .enumerate()
    {
        if !to_world(out, pred, ws.origins[g]) {
            return Err(Error::NonFiniteOutput {
                agent: group.get(g).primary,
            });
        }
    }
    Ok(())
}
