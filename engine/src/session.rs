//! `Session`: the per-run workspace. Every buffer a prediction needs is
//! allocated in `Session::new`; `predict*` never allocate.

use crate::blocks::encoder_layer::BlockScratch;
use crate::config::Cue;
use crate::error::{Error, Result};
use crate::model::Model;
use crate::normalise::NormInputs;
use crate::scene::Scene;
use transmotion_kernels::{self as k, Pool};

/// Most threads a session may use.
pub const MAX_THREADS: usize = 64;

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

/// Receives intermediate tensors. The default prediction path uses [`NoTrace`],
/// which compiles to nothing.
pub trait Tracer {
    /// False only for tracers that record nothing: lets the forward pass run
    /// agents on worker threads, where a tracer (not `Sync`) cannot be called.
    const ACTIVE: bool = true;
    fn record(&mut self, point: TracePoint, values: &[f32]);
}

/// A tracer that records nothing.
pub struct NoTrace;
impl Tracer for NoTrace {
    const ACTIVE: bool = false;
    #[inline(always)]
    fn record(&mut self, _: TracePoint, _: &[f32]) {}
}

/// Per-run state for one model: the workspace, sized for `max_agents`, and
/// the session's threads. One session per thread of the caller; sessions of
/// one model share its weights.
pub struct Session<'m> {
    pub(crate) model: &'m Model,
    pub(crate) max_agents: usize,
    pub(crate) pool: Option<Pool>,
    pub(crate) inputs: NormInputs,
    pub(crate) x: Vec<f32>, // [chunk·S × D] CMT tokens of up to AGENT_CHUNK agents
    pub(crate) x_tmp: Vec<f32>, // [chunk·S × D]
    pub(crate) blocks: Vec<BlockScratch>, // one per thread (attention over up to max(S, N·T) keys)
    pub(crate) kv: Vec<f32>, // [max(chunk·S, max_agents·T) × 3D] K and V rows, then Kᵀ
    pub(crate) h: Vec<f32>, // [max_agents·T × D] CMT outputs, ST input
    pub(crate) h_tmp: Vec<f32>, // [max_agents·T × D]
    pub(crate) g: Vec<f32>, // [T_pred × D] the primary's predicted frames after the ST
    pub(crate) pred: Vec<f32>, // [T_pred × 2]
}

impl<'m> Session<'m> {
    /// Allocates the workspace for scenes of up to `max_agents` agents, on one thread.
    pub fn new(model: &'m Model, max_agents: usize) -> Result<Session<'m>> {
        Session::with_threads(model, max_agents, 1)
    }

    /// As [`Session::new`], computing on `threads` threads (the caller and
    /// `threads - 1` persistent workers made now). Results are bit-identical
    /// whatever the thread count.
    pub fn with_threads(
        model: &'m Model,
        max_agents: usize,
        threads: usize,
    ) -> Result<Session<'m>> {
        Session::build(model, max_agents, threads, None)
    }

    /// As [`Session::with_threads`] with `cpus.len()` threads, worker `i`
    /// (`1..`) pinned to logical CPU `cpus[i]`. `cpus[0]` is for the thread
    /// that calls `predict`, which the session does not own and so does not
    /// pin: pin it with [`crate::pin_current_thread`]. An error if a CPU does
    /// not exist, this process may not use it, or the OS is not Linux.
    pub fn pinned(model: &'m Model, max_agents: usize, cpus: &[usize]) -> Result<Session<'m>> {
        Session::build(model, max_agents, cpus.len(), Some(cpus))
    }

    fn build(
        model: &'m Model,
        max_agents: usize,
        threads: usize,
        cpus: Option<&[usize]>,
    ) -> Result<Session<'m>> {
        let c = &model.config;
        if max_agents == 0 {
            return Err(Error::InvalidArgument(
                "max_agents must be at least 1".into(),
            ));
        }
        if max_agents > c.person_rows {
            return Err(Error::TooManyAgents {
                agents: max_agents,
                max: c.person_rows,
                limit: "rows of the model's person table",
            });
        }
        if !(1..=MAX_THREADS).contains(&threads) {
            return Err(Error::InvalidArgument(format!(
                "threads must be 1..={MAX_THREADS}, got {threads}"
            )));
        }
        let (s, t, d, f) = (c.seq_len(), c.t_total(), c.d_model, c.dim_feedforward);
        let chunk = max_agents.min(AGENT_CHUNK);
        let pool = match (threads > 1, cpus) {
            (false, _) => None,
            (true, None) => Some(Pool::new(threads).map_err(|e| {
                Error::InvalidArgument(format!("cannot start worker threads: {e}"))
            })?),
            (true, Some(cpus)) => Some(Pool::new_pinned(cpus).map_err(|e| {
                Error::InvalidArgument(format!("cannot start pinned worker threads: {e}"))
            })?),
        };
        k::warm_up_thread();
        Ok(Session {
            model,
            max_agents,
            pool,
            inputs: NormInputs::new(c, max_agents),
            x: vec![0.0; chunk * s * d],
            x_tmp: vec![0.0; chunk * s * d],
            blocks: (0..threads)
                .map(|_| BlockScratch::new(s.max(max_agents * t), d, f))
                .collect(),
            kv: vec![
                0.0;
                crate::blocks::encoder_layer::workspace_len(
                    (chunk * s).max(max_agents * t),
                    d,
                    f
                )
            ],
            h: vec![0.0; max_agents * t * d],
            h_tmp: vec![0.0; max_agents * t * d],
            g: vec![0.0; c.t_pred * d],
            pred: vec![0.0; c.t_pred * 2],
        })
    }

    /// Number of threads predictions run on.
    pub fn threads(&self) -> usize {
        self.pool.as_ref().map_or(1, Pool::threads)
    }

    pub fn model(&self) -> &'m Model {
        self.model
    }

    pub fn max_agents(&self) -> usize {
        self.max_agents
    }

    /// Predicts the scene's primary agent: `out[T_pred]` world positions.
    pub fn predict(&mut self, scene: &Scene, out: &mut [[f32; 2]]) -> Result<()> {
        self.predict_agent(scene, scene.primary(), out)
    }

    /// Predicts `agent` as the primary (the others keep their order behind it).
    pub fn predict_agent(
        &mut self,
        scene: &Scene,
        agent: usize,
        out: &mut [[f32; 2]],
    ) -> Result<()> {
        self.predict_traced(scene, agent, out, &mut NoTrace)
    }

    /// Predicts every agent in turn as the primary: `out[N × T_pred]`, agent-major.
    pub fn predict_all(&mut self, scene: &Scene, out: &mut [[f32; 2]]) -> Result<()> {
        let t_pred = self.model.config.t_pred;
        let need = scene.agents() * t_pred;
        if out.len() < need {
            return Err(Error::InvalidArgument(format!(
                "output holds {} positions, predict_all needs {need}",
                out.len()
            )));
        }
        for (agent, chunk) in out[..need].chunks_exact_mut(t_pred).enumerate() {
            self.predict_agent(scene, agent, chunk)?;
        }
        Ok(())
    }

    /// Predicts the primary of each scene: `out[B × T_pred]`. Each result is
    /// exactly the one the scene gets alone (scenes never see each other).
    pub fn predict_batch(&mut self, scenes: &[Scene], out: &mut [[f32; 2]]) -> Result<()> {
        let t_pred = self.model.config.t_pred;
        let need = scenes.len() * t_pred;
        if out.len() < need {
            return Err(Error::InvalidArgument(format!(
                "output holds {} positions, predict_batch needs {need}",
                out.len()
            )));
        }
        for (scene, chunk) in scenes.iter().zip(out[..need].chunks_exact_mut(t_pred)) {
            self.predict(scene, chunk)?;
        }
        Ok(())
    }

    /// Checks that `scene` fits this model and session and `agent` can be the primary.
    pub fn check_scene(&self, scene: &Scene, agent: usize) -> Result<()> {
        let c = &self.model.config;
        if scene.t_obs() != c.t_obs || scene.joints() != c.joints {
            return Err(Error::scene(
                "",
                format!(
                    "scene is shaped for {} observed frames and {} joints, the model has {} and {}",
                    scene.t_obs(),
                    scene.joints(),
                    c.t_obs,
                    c.joints
                ),
            ));
        }
        if let Some(cue) = scene.given_cues().find(|&cue| !c.has_cue(cue)) {
            return Err(Error::scene(
                cue.json_key(),
                format!("the model ({} preset) has no {} cue", c.preset, cue.name()),
            ));
        }
        if scene.agents() == 0 {
            return Err(Error::scene("agents", "the scene has no agents"));
        }
        if scene.agents() > c.person_rows {
            return Err(Error::TooManyAgents {
                agents: scene.agents(),
                max: c.person_rows,
                limit: "rows of the model's person table",
            });
        }
        if scene.agents() > self.max_agents {
            return Err(Error::TooManyAgents {
                agents: scene.agents(),
                max: self.max_agents,
                limit: "session",
            });
        }
        if agent >= scene.agents() {
            return Err(Error::scene(
                "primary",
                format!(
                    "{agent} is out of range for a scene of {} agents",
                    scene.agents()
                ),
            ));
        }
        if !scene.has_last_position(agent) {
            return Err(Error::scene(
                format!("agents[{agent}].trajectory[{}]", c.t_obs - 1),
                "the primary agent's last observed position is missing",
            ));
        }
        Ok(())
    }

    /// [`Session::predict_agent`], handing every intermediate tensor to `tracer`.
    pub fn predict_traced<T: Tracer>(
        &mut self,
        scene: &Scene,
        agent: usize,
        out: &mut [[f32; 2]],
        tracer: &mut T,
    ) -> Result<()> {
        self.check_scene(scene, agent)?;
        let model = self.model;
        let c = &model.config;
        let w = &model.weights;
        if out.len() < c.t_pred {
            return Err(Error::InvalidArgument(format!(
                "output holds {} positions, the model predicts {}",
                out.len(),
                c.t_pred
            )));
        }
        let (n, t, d) = (scene.agents(), c.t_total(), c.d_model);

        let origin = self.inputs.fill(c, scene, agent);
        for &cue in &c.cues {
            tracer.record(TracePoint::Normalised(cue), self.inputs.all(cue, n));
        }

        let pool = self.pool.as_ref();
        let (s_len, last) = (c.seq_len(), c.num_layers_local - 1);
        // The CMT over chunks of agents: their rows stacked, so the linear
        // layers see one tall matrix; attention stays within each agent.
        for c0 in (0..n).step_by(AGENT_CHUNK) {
            let agents = AGENT_CHUNK.min(n - c0);
            for m in c0..c0 + agents {
                let x = &mut self.x[(m - c0) * s_len * d..(m - c0 + 1) * s_len * d];
                model.embeddings.forward(w, x, &self.inputs, m);
                tracer.record(TracePoint::Embed { agent: m }, x);
            }
            let h = &mut self.h[c0 * t * d..(c0 + agents) * t * d];
            model.cmt.forward(
                w,
                h,
                &mut self.x,
                &mut self.x_tmp,
                agents,
                &mut self.kv,
                pool,
                &mut self.blocks,
                |layer, rows| {
                    if c0 == 0 {
                        let primary_rows = if layer == last { t } else { s_len };
                        tracer.record(TracePoint::Cmt { layer }, &rows[..primary_rows * d]);
                    }
                },
            );
        }
        tracer.record(TracePoint::CmtOut, &self.h[..n * t * d]);

        model.st.forward(
            w,
            &mut self.g,
            &mut self.h,
            &mut self.h_tmp,
            n,
            &mut self.kv,
            pool,
            &mut self.blocks,
            |layer, rows| tracer.record(TracePoint::St { layer }, rows),
        );
        tracer.record(TracePoint::StOut, &self.g);

        model.head.forward(w, &mut self.pred, &self.g);
        tracer.record(TracePoint::PredictionNormalised, &self.pred);

        for (o, p) in out.iter_mut().zip(self.pred.chunks_exact(2)) {
            let world = [
                (p[0] as f64 + origin[0]) as f32,
                (p[1] as f64 + origin[1]) as f32,
            ];
            if !(world[0].is_finite() && world[1].is_finite()) {
                return Err(Error::NonFiniteOutput { agent });
            }
            *o = world;
        }
        Ok(())
    }
}
