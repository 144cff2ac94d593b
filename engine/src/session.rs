//! `Session`: the per-run half. It holds the model, the workspace of
//! `crate::forward` (every buffer a prediction needs, allocated when the
//! session is made) and the session's threads; `predict*` never allocate.

use crate::attention::AttentionMaps;
use crate::blocks::encoder_layer::LayerRun;
use crate::error::{Error, Result};
use crate::forward::{
    forward, EachPrimary, EveryAgent, Job, Jobs, NoTrace, One, Tracer, Workspace,
};
use crate::model::Model;
use crate::plan::{measure_splits, Plan, PlanReport, Stack, MEASURE_BUDGET, SPLIT_BUDGET};
use crate::scene::Scene;
use std::sync::Arc;
use transmotion_kernels::{self as k, Pool};

/// Most threads a session may use.
pub const MAX_THREADS: usize = 64;

/// How a session holds its model: borrowed ([`Model::session`]), or shared
/// by reference count ([`Session::owning`]), for callers such as the C API
/// that cannot tie a session to a borrow.
enum ModelRef<'m> {
    Borrowed(&'m Model),
    Shared(Arc<Model>),
}

impl std::ops::Deref for ModelRef<'_> {
    type Target = Model;
    fn deref(&self) -> &Model {
        match self {
            ModelRef::Borrowed(m) => m,
            ModelRef::Shared(m) => m,
        }
    }
}

/// Per-run state for one model: the workspace, sized for `max_agents`, and
/// the session's threads. One session per thread of the caller; sessions of
/// one model share its weights.
pub struct Session<'m> {
    model: ModelRef<'m>,
    pool: Option<Pool>,
    /// `ws[0]` for every call (with one encoder scratch per thread); with
    /// several threads, `ws[1..]` for the other threads of a group-parallel
    /// batch (`forward`).
    ws: Vec<Workspace>,
}

impl Session<'static> {
    /// As [`Session::with_threads`], holding the model by reference count
    /// instead of borrowing it: the session keeps the model alive.
    pub fn owning(model: Arc<Model>, max_agents: usize, threads: usize) -> Result<Self> {
        Session::build(ModelRef::Shared(model), max_agents, threads, None)
    }

    /// As [`Session::pinned`], holding the model by reference count.
    pub fn owning_pinned(model: Arc<Model>, max_agents: usize, cpus: &[usize]) -> Result<Self> {
        Session::build(ModelRef::Shared(model), max_agents, cpus.len(), Some(cpus))
    }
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
        Session::build(ModelRef::Borrowed(model), max_agents, threads, None)
    }

    /// As [`Session::with_threads`] with `cpus.len()` threads, worker `i`
    /// (`1..`) pinned to logical CPU `cpus[i]`. `cpus[0]` is for the thread
    /// that calls `predict`, which the session does not own and so does not
    /// pin: pin it with [`crate::pin_current_thread`]. An error if a CPU does
    /// not exist, this process may not use it, or the OS is not Linux.
    pub fn pinned(model: &'m Model, max_agents: usize, cpus: &[usize]) -> Result<Session<'m>> {
        Session::build(
            ModelRef::Borrowed(model),
            max_agents,
            cpus.len(),
            Some(cpus),
        )
    }

    fn build(
        model: ModelRef<'m>,
        max_agents: usize,
        threads: usize,
        cpus: Option<&[usize]>,
    ) -> Result<Session<'m>> {
        if max_agents == 0 {
            return Err(Error::InvalidArgument(
                "max_agents must be at least 1".into(),
            ));
        }
        model.config.check_person_rows(max_agents)?;
        if !(1..=MAX_THREADS).contains(&threads) {
            return Err(Error::InvalidArgument(format!(
                "threads must be 1..={MAX_THREADS}, got {threads}"
            )));
        }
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
        let ws = (0..threads)
            .map(|t| Workspace::new(&model.config, max_agents, if t == 0 { threads } else { 1 }))
            .collect();
        Ok(Session { model, pool, ws })
    }

    /// The kernel plan predictions run on: [`Plan::FIXED`] until
    /// [`Session::set_plan`] or [`Session::measure_plan`] (`crate::plan`).
    /// The plan changes no result, only the time.
    pub fn plan(&self) -> Plan {
        self.ws[0].plan
    }

    /// Runs every later prediction on `plan` (one measured by
    /// [`Plan::measure`] or read by [`Plan::load`]). Results are the same
    /// bits on every plan.
    pub fn set_plan(&mut self, plan: Plan) {
        for ws in &mut self.ws {
            ws.plan = plan;
        }
    }

    /// Measures a plan for this session's model and size and runs on it
    /// from now on; the report says what was timed and chosen. The
    /// products as [`Plan::measure`] times them (on this thread); on a
    /// session of more than one thread on a micro-kernel path, also the
    /// split of each stack's short layers, timed on the session's threads
    /// with the model's first layer of the stack (`crate::plan`,
    /// [`crate::plan::SPLIT_BUDGET`] of [`crate::plan::MEASURE_BUDGET`]):
    /// 31-37 ms in all on this project's 2-core Zen 3.
    pub fn measure_plan(&mut self) -> PlanReport {
        let start = std::time::Instant::now();
        let max_agents = self.max_agents();
        let splits = self.threads() > 1 && k::selected_path() != k::Path::Faer;
        let budget = if splits {
            MEASURE_BUDGET.saturating_sub(SPLIT_BUDGET)
        } else {
            MEASURE_BUDGET
        };
        let mut report = Plan::measure_within(&self.model.config, max_agents, budget);
        if splits {
            let model: &Model = &self.model;
            let pool = self.pool.as_ref();
            let ws = &mut self.ws[0];
            // Any finite input times the same; these buffers are rewritten
            // by the next prediction before they are read. Only the rows a
            // timed call reads (at most a tile's; the whole of a 16-agent
            // jta session's CMT buffer took 15 ms to fill).
            let used = k::TILE_MAX_ROWS * model.config.d_model;
            for buf in [&mut ws.cmt, &mut ws.st] {
                let n = used.min(buf.len());
                for (i, v) in buf[..n].iter_mut().enumerate() {
                    *v = ((i * 37 % 101) as f32 - 50.0) / 50.0;
                }
            }
            report.splits = measure_splits(
                &model.config,
                max_agents,
                &mut report.plan,
                SPLIT_BUDGET,
                |stack, seq, plan, reps| {
                    let (x, out, layers) = match stack {
                        Stack::Cmt => (&ws.cmt, &mut ws.cmt_next, model.cmt.stack()),
                        Stack::St => (&ws.st, &mut ws.st_next, model.st.stack()),
                    };
                    let mut run = LayerRun {
                        ws: &mut ws.layer,
                        scratch: &mut ws.threads,
                        pool,
                        plan: *plan,
                    };
                    layers.time_first_layer(&model.weights, out, x, seq, &mut run, reps)
                },
            );
            report.threads = self.threads();
            report.elapsed = start.elapsed();
        }
        self.set_plan(report.plan);
        report
    }

    /// Number of threads predictions run on.
    pub fn threads(&self) -> usize {
        self.pool.as_ref().map_or(1, Pool::threads)
    }

    pub fn model(&self) -> &Model {
        &self.model
    }

    pub fn max_agents(&self) -> usize {
        self.ws[0].max_agents
    }

    /// Predicts the scene's primary agent: `out[T_pred]` world positions.
    pub fn predict(&mut self, scene: &Scene, out: &mut [[f64; 2]]) -> Result<()> {
        self.predict_agent(scene, scene.primary(), out)
    }

    /// Predicts `agent` as the primary (the others keep their order behind it).
    pub fn predict_agent(
        &mut self,
        scene: &Scene,
        agent: usize,
        out: &mut [[f64; 2]],
    ) -> Result<()> {
        self.run(scene, agent, out, None, &mut NoTrace)
    }

    /// Predicts every agent of `scene` as the primary (the others keep
    /// their order behind it): `out[N × T_pred]`, agent-major, as one
    /// batched forward ([`Session::predict_batch`]). Every agent needs its
    /// last observed position; otherwise nothing is predicted.
    pub fn predict_all(&mut self, scene: &Scene, out: &mut [[f64; 2]]) -> Result<()> {
        self.run_batch(&EveryAgent(scene), out, "predict_all")
    }

    /// Predicts the primary of each scene: `out[B × T_pred]`, scene by scene.
    ///
    /// This is the all-agent job of vehicle software (every tracked agent,
    /// each with its neighbours as a scene of its own): all scenes run as one
    /// batched forward over the session's threads. Every linear layer sees
    /// the rows of many scenes at once and each scene's Social Transformer
    /// is a sequence of its own, so scenes never see each other and each
    /// result is bit for bit the one [`Session::predict`] gives the scene
    /// alone. (On the portable kernel path, whose products faer may order by
    /// their shape, the scenes run one by one to keep that promise.) The
    /// scenes are checked first: if one does not fit, nothing is predicted.
    /// Does not allocate.
    pub fn predict_batch(&mut self, scenes: &[Scene], out: &mut [[f64; 2]]) -> Result<()> {
        self.run_batch(&EachPrimary(scenes), out, "predict_batch")
    }

    fn run_batch(&mut self, jobs: &impl Jobs, out: &mut [[f64; 2]], what: &str) -> Result<()> {
        let t_pred = self.model.config.t_pred;
        let need = jobs.len() * t_pred;
        if out.len() < need {
            return Err(Error::InvalidArgument(format!(
                "output holds {} positions, {what} needs {need}",
                out.len()
            )));
        }
        for i in 0..jobs.len() {
            let Job { scene, primary } = jobs.get(i);
            self.check_scene(scene, primary)?;
        }
        let pool = self.pool.as_ref();
        forward(
            &self.model,
            &mut self.ws,
            pool,
            jobs,
            out,
            None,
            &mut NoTrace,
        )
    }

    /// [`Session::predict_agent`], also filling `maps` with the primary's
    /// attention probabilities of every layer and head, as the forward pass
    /// computes them ([`AttentionMaps`]). The prediction is exactly the one
    /// `predict_agent` gives; `maps` must come from this model and have room
    /// for the scene's agents. Does not allocate.
    pub fn predict_with_attention(
        &mut self,
        scene: &Scene,
        agent: usize,
        out: &mut [[f64; 2]],
        maps: &mut AttentionMaps,
    ) -> Result<()> {
        maps.clear();
        maps.check(self.model.config(), scene.agents())?;
        let result = self.run(scene, agent, out, Some(&mut *maps), &mut NoTrace);
        if result.is_err() {
            // Maps of a prediction that failed are not handed out.
            maps.clear();
        }
        result
    }

    /// [`Session::predict_agent`], handing every intermediate tensor to
    /// `tracer` (golden tests, debugging).
    pub fn predict_traced<T: Tracer>(
        &mut self,
        scene: &Scene,
        agent: usize,
        out: &mut [[f64; 2]],
        tracer: &mut T,
    ) -> Result<()> {
        self.run(scene, agent, out, None, tracer)
    }

    fn run<T: Tracer>(
        &mut self,
        scene: &Scene,
        agent: usize,
        out: &mut [[f64; 2]],
        maps: Option<&mut AttentionMaps>,
        tracer: &mut T,
    ) -> Result<()> {
        self.check_scene(scene, agent)?;
        let t_pred = self.model.config.t_pred;
        if out.len() < t_pred {
            return Err(Error::InvalidArgument(format!(
                "output holds {} positions, the model predicts {t_pred}",
                out.len()
            )));
        }
        let pool = self.pool.as_ref();
        let job = One(Job {
            scene,
            primary: agent,
        });
        forward(&self.model, &mut self.ws, pool, &job, out, maps, tracer)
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
        c.check_person_rows(scene.agents())?;
        if scene.agents() > self.ws[0].max_agents {
            return Err(Error::TooManyAgents {
                agents: scene.agents(),
                max: self.ws[0].max_agents,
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
}
