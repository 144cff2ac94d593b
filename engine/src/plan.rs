//! The kernel planner: which micro-kernel variant each product of the CMT
//! and of the Social Transformer runs on, and how their short layers are
//! spread over the threads, chosen by timing them, FFTW-style.
//!
//! - [`Plan::FIXED`]: the default variant everywhere (the shapes the kernels
//!   were tuned with) and the default split ([`k::Split::Steps`]); no timing
//!   at all. Every [`crate::Session`] starts on it.
//! - [`Plan::measure`]: times the variants ([`k::Variant::candidates_for`]:
//!   every tile shape at the two non-zero prefetch distances on products of
//!   weights, every tile shape on attention's) on the products this model and session size
//!   run, once, bounded ([`MEASURE_BUDGET`]), in [`ROUNDS`] rounds, and keeps for each
//!   product the fastest of those that beat the default in every round and
//!   by [`MARGIN`] at the median ([`choose`]): the plan never picks a
//!   variant measured slower than the default.
//! - [`crate::Session::measure_plan`]: the same, and on a session of more
//!   than one thread also the split of each stack's short layers
//!   ([`k::Split`]): one layer timed on the session's threads under each,
//!   at the shortest and the longest call that can run every way
//!   ([`measure_splits`]); [`k::Split::Rows`] or [`k::Split::Handover`] is
//!   kept only where it beats the default at both, by the same rule
//!   ([`beats`]).
//! - [`Plan::save`] / [`Plan::load`]: a small text file keyed by the CPU and
//!   the model's shape, so that a vehicle can use the same plan on every boot
//!   ([`PlanKey`]; a plan for another CPU or model is refused).
//!
//! Every variant computes every element in the same order, so **a plan
//! changes no result, only the time**: the bits are the same on every plan
//! (`tests/plans.rs` runs the golden fixtures on each).

use std::fmt::Write as _;
use std::path::Path as FsPath;
use std::time::{Duration, Instant};

use transmotion_kernels as k;

use crate::config::Config;
use crate::error::{Error, Result};

/// What a [`Plan::measure`] (or a [`crate::Session::measure_plan`], splits
/// included) takes: a deadline, set-up included, that each product's
/// timing shares with the ones after it; only a call that runs past its
/// share overruns it (31-37 ms in all for the fixture models on this
/// project's 2-core Zen 3).
pub const MEASURE_BUDGET: Duration = Duration::from_millis(32);

/// The part of [`MEASURE_BUDGET`] that [`crate::Session::measure_plan`]
/// gives to the splits on a session of more than one thread (the products
/// get the rest).
pub const SPLIT_BUDGET: Duration = Duration::from_millis(10);

/// A variant replaces the default only when measured at least this much
/// faster (a fraction of the default's time): below it the difference is
/// within this host's noise, and the default is kept.
pub const MARGIN: f64 = 0.03;

/// The two encoder stacks a plan covers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stack {
    /// The Cross-Modality Transformer (per agent).
    Cmt,
    /// The Social Transformer (per scene).
    St,
}

impl Stack {
    pub const ALL: [Stack; 2] = [Stack::Cmt, Stack::St];

    pub fn name(self) -> &'static str {
        match self {
            Stack::Cmt => "cmt",
            Stack::St => "st",
        }
    }
}

/// The micro-kernel variant of every product of the CMT's and the ST's
/// layers, and the split of their short layers (all layers of a stack share
/// one [`k::LayerPlan`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Plan {
    pub cmt: k::LayerPlan,
    pub st: k::LayerPlan,
}

impl Default for Plan {
    fn default() -> Self {
        Plan::FIXED
    }
}

/// What a plan is valid for: the CPU (model name, family / model / stepping,
/// the kernel path) and the model's shape. [`Plan::load`] refuses a file
/// written for another key.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PlanKey {
    pub cpu: String,
    pub path: &'static str,
    pub model: String,
}

impl PlanKey {
    /// The key of this machine and `config`.
    pub fn here(config: &Config) -> PlanKey {
        PlanKey {
            cpu: cpu_name(),
            path: k::kernel_path(),
            model: format!(
                "d_model={} heads={} ff={} seq={} frames={} cmt_layers={} st_layers={}",
                config.d_model,
                config.num_heads,
                config.dim_feedforward,
                config.seq_len(),
                config.t_total(),
                config.num_layers_local,
                config.num_layers_global
            ),
        }
    }
}

/// One timed product of [`Plan::measure`].
#[derive(Clone, Debug)]
pub struct SiteTiming {
    pub stack: Stack,
    pub site: k::Site,
    pub shape: k::ProductShape,
    /// Seconds per call of the default variant, and of the chosen one.
    pub default_s: f64,
    pub chosen: k::Variant,
    pub chosen_s: f64,
    /// Every candidate's seconds per call, the default first.
    pub candidates: Vec<(k::Variant, f64)>,
}

/// One timed layer of [`measure_splits`]: a stack's first layer on
/// `sequences` sequences of `len` rows (every row a query row) on the
/// session's threads, under each split.
#[derive(Clone, Debug)]
pub struct SplitTiming {
    pub stack: Stack,
    pub sequences: usize,
    pub len: usize,
    /// Seconds per layer call on [`k::Split::Steps`] (the default), on
    /// [`k::Split::Rows`] and on [`k::Split::Handover`].
    pub steps_s: f64,
    pub rows_s: f64,
    pub handover_s: f64,
}

/// A measured plan and how it was chosen.
#[derive(Clone, Debug)]
pub struct PlanReport {
    pub plan: Plan,
    pub sites: Vec<SiteTiming>,
    /// The split timings ([`crate::Session::measure_plan`] on more than one
    /// thread; empty otherwise).
    pub splits: Vec<SplitTiming>,
    /// Threads the splits were timed on (1 for [`Plan::measure`]).
    pub threads: usize,
    /// Wall time of the measurement.
    pub elapsed: Duration,
}

impl Plan {
    /// The default variant on every product: no timing.
    pub const FIXED: Plan = Plan {
        cmt: k::LayerPlan::DEFAULT,
        st: k::LayerPlan::DEFAULT,
    };

    /// The layer plan of `stack`.
    pub fn layer(&self, stack: Stack) -> &k::LayerPlan {
        match stack {
            Stack::Cmt => &self.cmt,
            Stack::St => &self.st,
        }
    }

    fn layer_mut(&mut self, stack: Stack) -> &mut k::LayerPlan {
        match stack {
            Stack::Cmt => &mut self.cmt,
            Stack::St => &mut self.st,
        }
    }

    /// Times every variant on the products a session of `config` for
    /// scenes of up to `max_agents` agents runs, once each shape, and keeps
    /// the fastest per product where it beats the default by [`MARGIN`]
    /// ([`choose`]). Runs on the calling thread, in about
    /// [`MEASURE_BUDGET`]. On the portable kernel path there is nothing to
    /// choose: the fixed plan, untimed.
    pub fn measure(config: &Config, max_agents: usize) -> PlanReport {
        Plan::measure_within(config, max_agents, MEASURE_BUDGET)
    }

    /// [`Plan::measure`] in about `budget`.
    pub(crate) fn measure_within(
        config: &Config,
        max_agents: usize,
        budget: Duration,
    ) -> PlanReport {
        let start = Instant::now();
        let deadline = start + budget;
        let path = k::selected_path();
        let products = products(config, max_agents.max(1));
        let mut plan = Plan::FIXED;
        if k::Variant::candidates(path).len() < 2 {
            return PlanReport {
                plan,
                sites: Vec::new(),
                splits: Vec::new(),
                threads: 1,
                elapsed: start.elapsed(),
            };
        }
        let shapes: Vec<k::ProductShape> = products.iter().map(|p| p.2).collect();
        let mut bufs = k::TimingBuffers::for_shapes(&shapes);
        // Distinct shapes are timed once, the budget shared among them.
        let mut unique: Vec<k::ProductShape> = Vec::new();
        for s in &shapes {
            if !unique.contains(s) {
                unique.push(*s);
            }
        }
        // Per distinct shape: each candidate's median time, and the choice.
        type Timed = (k::ProductShape, Vec<(k::Variant, f64)>, k::Variant);
        let mut timed: Vec<Timed> = Vec::new();
        for (done, &shape) in unique.iter().enumerate() {
            let candidates = k::Variant::candidates_for(path, shape.cold);
            let probe = k::time_variant(
                k::Gemm {
                    path,
                    variant: k::Variant::DEFAULT,
                },
                shape,
                &mut bufs,
                1,
            );
            // This shape's share of what is left: ROUNDS rounds of every
            // candidate, each `reps` timed calls after one untimed.
            let share = left_until(deadline) / (unique.len() - done) as f64;
            let calls = share / (ROUNDS * candidates.len()) as f64 / probe.max(1e-7);
            let reps = (calls as usize).saturating_sub(1).clamp(1, 200);
            // The candidates in rounds, the order rotated from round to
            // round, so that a slow spell of the host falls on all of them
            // rather than on one, and each is compared with the default
            // round by round ([`choose`]).
            let n = candidates.len();
            let mut by_round = vec![vec![f64::INFINITY; n]; ROUNDS];
            for (round, times) in by_round.iter_mut().enumerate() {
                for j in 0..n {
                    let i = (j + round) % n;
                    let variant = candidates[i];
                    times[i] = k::time_variant(k::Gemm { path, variant }, shape, &mut bufs, reps);
                }
            }
            let timings: Vec<(k::Variant, [f64; ROUNDS])> = candidates
                .iter()
                .enumerate()
                .map(|(i, &v)| (v, std::array::from_fn(|r| by_round[r][i])))
                .collect();
            let chosen = choose(&timings);
            let medians = timings.iter().map(|(v, r)| (*v, median(r))).collect();
            timed.push((shape, medians, chosen));
        }
        let mut sites = Vec::with_capacity(products.len());
        for (stack, site, shape) in products {
            let (_, times, chosen) = timed
                .iter()
                .find(|(s, ..)| *s == shape)
                .expect("timed above");
            let chosen = *chosen;
            plan.layer_mut(stack).set(site, chosen);
            let time_of = |v: k::Variant| {
                times
                    .iter()
                    .find(|(c, _)| *c == v)
                    .map_or(f64::NAN, |c| c.1)
            };
            sites.push(SiteTiming {
                stack,
                site,
                shape,
                default_s: time_of(k::Variant::DEFAULT),
                chosen,
                chosen_s: time_of(chosen),
                candidates: times.clone(),
            });
        }
        PlanReport {
            plan,
            sites,
            splits: Vec::new(),
            threads: 1,
            elapsed: start.elapsed(),
        }
    }

    /// The plan as the text [`Plan::load`] reads, for `key`.
    pub fn to_text(&self, key: &PlanKey) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# transmotion kernel plan (every plan gives the same bits; only speed differs)"
        );
        let _ = writeln!(s, "cpu {}", key.cpu);
        let _ = writeln!(s, "path {}", key.path);
        let _ = writeln!(s, "model {}", key.model);
        for stack in Stack::ALL {
            let _ = writeln!(
                s,
                "{}.split {}",
                stack.name(),
                self.layer(stack).split().name()
            );
            for site in k::Site::ALL {
                let v = self.layer(stack).get(site);
                let _ = writeln!(
                    s,
                    "{}.{} tile={} prefetch={}",
                    stack.name(),
                    site.name(),
                    v.tile,
                    v.prefetch
                );
            }
        }
        s
    }

    /// Parses [`Plan::to_text`]'s output, refusing a plan written for
    /// another key (CPU, kernel path or model shape) or holding an unknown
    /// variant or split. Sites and splits the text does not name keep the
    /// default (a plan file written before splits existed reads as one on
    /// the default split).
    pub fn from_text(text: &str, key: &PlanKey) -> Result<Plan> {
        let bad = |line: usize, problem: String| Error::Plan { line, problem };
        let mut plan = Plan::FIXED;
        let (mut cpu, mut path, mut model) = (None, None, None);
        for (i, raw) in text.lines().enumerate() {
            let n = i + 1;
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let (word, rest) = line.split_once(' ').unwrap_or((line, ""));
            match word {
                "cpu" => cpu = Some(rest.trim().to_string()),
                "path" => path = Some(rest.trim().to_string()),
                "model" => model = Some(rest.trim().to_string()),
                _ => {
                    let (stack, site) = word
                        .split_once('.')
                        .ok_or_else(|| bad(n, format!("unknown line `{word}`")))?;
                    let stack = Stack::ALL
                        .into_iter()
                        .find(|s| s.name() == stack)
                        .ok_or_else(|| bad(n, format!("unknown stack `{stack}`")))?;
                    if site == "split" {
                        let split = k::Split::from_name(rest.trim()).ok_or_else(|| {
                            bad(
                                n,
                                format!("unknown split `{}` (steps or rows)", rest.trim()),
                            )
                        })?;
                        plan.layer_mut(stack).set_split(split);
                        continue;
                    }
                    let site = k::Site::from_name(site)
                        .ok_or_else(|| bad(n, format!("unknown product `{site}`")))?;
                    let mut v = k::Variant::DEFAULT;
                    let (mut tile, mut prefetch) = (false, false);
                    for field in rest.split_whitespace() {
                        let (name, value) = field
                            .split_once('=')
                            .ok_or_else(|| bad(n, format!("expected name=value, got `{field}`")))?;
                        let value: u8 = value
                            .parse()
                            .map_err(|_| bad(n, format!("`{name}` is not a number 0..=255")))?;
                        match name {
                            "tile" => (v.tile, tile) = (value, true),
                            "prefetch" => (v.prefetch, prefetch) = (value, true),
                            _ => return Err(bad(n, format!("unknown field `{name}`"))),
                        }
                    }
                    if !(tile && prefetch && v.is_valid()) {
                        return Err(bad(
                            n,
                            format!("needs tile=0..{} and prefetch=N", k::TILES - 1),
                        ));
                    }
                    plan.layer_mut(stack).set(site, v);
                }
            }
        }
        let check = |what: &str, got: Option<String>, want: &str| match got {
            Some(g) if g == want => Ok(()),
            Some(g) => Err(bad(
                0,
                format!("written for {what} `{g}`, this is `{want}`"),
            )),
            None => Err(bad(0, format!("no `{what}` line"))),
        };
        check("cpu", cpu, &key.cpu)?;
        check("path", path, key.path)?;
        check("model", model, &key.model)?;
        Ok(plan)
    }

    /// Writes the plan for `config` on this machine to `file`.
    pub fn save(&self, file: impl AsRef<FsPath>, config: &Config) -> Result<()> {
        let file = file.as_ref();
        std::fs::write(file, self.to_text(&PlanKey::here(config))).map_err(|source| Error::Io {
            path: file.to_path_buf(),
            source,
        })
    }

    /// Reads a plan [`Plan::save`] wrote for `config` on this machine (an
    /// error for a plan of another CPU, kernel path or model).
    pub fn load(file: impl AsRef<FsPath>, config: &Config) -> Result<Plan> {
        let file = file.as_ref();
        let text = std::fs::read_to_string(file).map_err(|source| Error::Io {
            path: file.to_path_buf(),
            source,
        })?;
        Plan::from_text(&text, &PlanKey::here(config))
    }

    /// One line per stack, the split of its short layers and each
    /// product's variant on this machine's path: `cmt: split steps, kv
    /// 6x16/pf24, q 6x16/pf24, ...`.
    pub fn describe(&self) -> String {
        let path = k::selected_path();
        Stack::ALL
            .iter()
            .map(|&stack| {
                let layer = self.layer(stack);
                let sites: Vec<String> = k::Site::ALL
                    .iter()
                    .map(|&site| format!("{} {}", site.name(), layer.get(site).describe(path)))
                    .collect();
                format!(
                    "{}: split {}, {}",
                    stack.name(),
                    layer.split().name(),
                    sites.join(", ")
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// Timed rounds of the planner: each candidate (and the default) once per
/// round, in rotated order.
pub const ROUNDS: usize = 5;

/// The variant to keep from `times` (each variant's seconds per call in
/// each of the [`ROUNDS`] rounds): of those that beat the default in every
/// round, by at least [`MARGIN`] at the median of their per-round ratios to
/// it ([`beats`]), the one with the lowest median ratio; otherwise the
/// default. Never one measured slower than the default.
///
/// Round by round rather than each variant's best time: on this project's
/// shared Zen 3 a planner that kept the fastest of each variant's calls
/// picked another plan on every run (seven runs of `bench` on 1 and 2
/// threads, seven plans), and one of them ran whole predictions 3.8% slower than the
/// fixed default (benches/notes.md, "sixth session").
pub fn choose(times: &[(k::Variant, [f64; ROUNDS])]) -> k::Variant {
    let Some((_, default)) = times.iter().find(|(v, _)| *v == k::Variant::DEFAULT) else {
        return k::Variant::DEFAULT;
    };
    times
        .iter()
        .filter(|(v, _)| *v != k::Variant::DEFAULT)
        .filter_map(|(v, r)| beats(r, default).map(|ratio| (*v, ratio)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(k::Variant::DEFAULT, |(v, _)| v)
}

/// The median of `candidate`'s per-round time ratios to `default` if the
/// candidate was faster in every round and by at least [`MARGIN`] at that
/// median (faster in every round, its median time is below the default's
/// too); else `None`. A round with a time that is not finite (or a default
/// that is not positive) is a loss.
pub fn beats(candidate: &[f64], default: &[f64]) -> Option<f64> {
    let ratios: Vec<f64> = candidate
        .iter()
        .zip(default)
        .map(|(c, d)| {
            if c.is_finite() && *d > 0.0 && d.is_finite() {
                c / d
            } else {
                f64::NAN
            }
        })
        .collect();
    let every_round = !ratios.is_empty() && ratios.iter().all(|r| *r < 1.0);
    let ratio = median(&ratios);
    (every_round && ratio <= 1.0 - MARGIN).then_some(ratio)
}

/// The median of `v` (the mean of the middle two for an even count); NaN
/// for an empty slice or one holding a NaN.
fn median(v: &[f64]) -> f64 {
    if v.is_empty() || v.iter().any(|x| x.is_nan()) {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let h = s.len() / 2;
    if s.len() % 2 == 1 {
        s[h]
    } else {
        (s[h - 1] + s[h]) / 2.0
    }
}

/// Seconds from now to `deadline` (0 once it has passed).
fn left_until(deadline: Instant) -> f64 {
    deadline
        .saturating_duration_since(Instant::now())
        .as_secs_f64()
}

/// The layer calls whose split [`measure_splits`] times: per stack whose
/// short calls can run either way (at most [`k::TILE_MAX_ROWS`] query rows),
/// the shortest (one agent: one CMT sequence, or a scene of one agent in
/// the ST) and the longest such call (as many agents' sequences or one
/// scene's rows as fit, up to `max_agents`), as (stack, sequences, rows
/// each).
pub(crate) fn split_shapes(c: &Config, max_agents: usize) -> Vec<(Stack, usize, usize)> {
    let most = k::TILE_MAX_ROWS;
    let mut out = Vec::new();
    for stack in Stack::ALL {
        let unit = match stack {
            Stack::Cmt => c.seq_len(),
            Stack::St => c.t_total(),
        };
        if unit == 0 || unit > most {
            continue;
        }
        let fit = (most / unit).clamp(1, max_agents.max(1));
        for agents in [1, fit] {
            let shape = match stack {
                Stack::Cmt => (stack, agents, unit),
                Stack::St => (stack, 1, agents * unit),
            };
            if !out.contains(&shape) {
                out.push(shape);
            }
        }
    }
    out
}

/// Times the split of each stack's short layers ([`split_shapes`]) and
/// sets it in `plan`: a split other than [`k::Split::Steps`] where it beats
/// the default ([`beats`]: in every round, by [`MARGIN`] at the median
/// ratio) at every timed call of the stack (of two that do, the one with the
/// lower sum of medians), else the default. `time(stack, sequences, layer
/// plan, reps)` runs the stack's first layer `reps` times on those sequences
/// (all rows queries) and returns seconds per call. Every split in rotated
/// order each round; the reported times are the medians of the rounds;
/// about `budget` in all.
pub(crate) fn measure_splits(
    config: &Config,
    max_agents: usize,
    plan: &mut Plan,
    budget: Duration,
    mut time: impl FnMut(Stack, &k::Sequences<'_>, &k::LayerPlan, usize) -> f64,
) -> Vec<SplitTiming> {
    const SPLIT_ROUNDS: usize = 5;
    const WARM_CALLS: usize = 4;
    const N: usize = k::Split::ALL.len();
    let shapes = split_shapes(config, max_agents);
    let mut out = Vec::with_capacity(shapes.len());
    // Per timed call: its stack, and per split whether it beat the default.
    let mut wins = Vec::with_capacity(shapes.len());
    if shapes.is_empty() {
        return out;
    }
    let deadline = Instant::now() + budget;
    for (done, &(stack, sequences, len)) in shapes.iter().enumerate() {
        let per_shape = left_until(deadline) / (shapes.len() - done) as f64;
        let seq = k::Sequences::uniform(sequences, len, 0..len);
        let plans = k::Split::ALL.map(|s| plan.layer(stack).with_split(s));
        // Untimed calls first: the pool's workers sleep after the products'
        // timing, and until they spin again a step of the tile schedule may
        // start without them (the first calls measured up to 2x slower).
        let mut probe = f64::INFINITY;
        let warm = Instant::now();
        for _ in 0..WARM_CALLS {
            probe = probe.min(time(stack, &seq, &plans[0], 1));
            if warm.elapsed().as_secs_f64() > per_shape / 3.0 {
                break;
            }
        }
        let left = (per_shape - warm.elapsed().as_secs_f64()).max(0.0);
        let reps = ((left / (N * SPLIT_ROUNDS) as f64 / probe.max(1e-7)) as usize).clamp(1, 50);
        let mut by_round = [[f64::INFINITY; N]; SPLIT_ROUNDS];
        for (round, times) in by_round.iter_mut().enumerate() {
            for j in 0..N {
                let i = (j + round) % N;
                times[i] = time(stack, &seq, &plans[i], reps);
            }
        }
        let rounds: [[f64; SPLIT_ROUNDS]; N] =
            std::array::from_fn(|i| std::array::from_fn(|r| by_round[r][i]));
        let medians = rounds.map(|r| median(&r));
        out.push(SplitTiming {
            stack,
            sequences,
            len,
            steps_s: medians[0],
            rows_s: medians[1],
            handover_s: medians[2],
        });
        let beat: [bool; N] =
            std::array::from_fn(|i| i > 0 && beats(&rounds[i], &rounds[0]).is_some());
        wins.push((stack, beat, medians));
    }
    for stack in Stack::ALL {
        let timed: Vec<_> = wins.iter().filter(|t| t.0 == stack).collect();
        let best = (1..N)
            .filter(|&i| !timed.is_empty() && timed.iter().all(|t| t.1[i]))
            .min_by(|&a, &b| {
                let sum = |i: usize| timed.iter().map(|t| t.2[i]).sum::<f64>();
                sum(a).total_cmp(&sum(b))
            });
        plan.layer_mut(stack)
            .set_split(best.map_or(k::Split::Steps, |i| k::Split::ALL[i]));
    }
    out
}

/// The products a session of `config` for up to `max_agents` agents runs,
/// one per (stack, site), at the size of one kernel call:
///
/// - linear layers: a row block (at most 64 rows: a CMT chunk's rows, or
///   the ST's `max_agents · frames`) times one 64-column weight panel;
/// - attention: a query block against one sequence's keys: the CMT's
///   `seq` tokens, the ST's `max_agents · frames` (in tiles of 256 past
///   512 keys).
fn products(c: &Config, max_agents: usize) -> Vec<(Stack, k::Site, k::ProductShape)> {
    let (d, f, dh) = (c.d_model, c.dim_feedforward, c.d_model / c.num_heads.max(1));
    // One call's rows: a row block or a tile (`k::TILE_MAX_ROWS`); one
    // call's columns: a weight panel (`k::panel()`).
    let panel = |n: usize| n.min(k::panel());
    let mut out = Vec::new();
    for stack in Stack::ALL {
        let (rows, keys) = match stack {
            Stack::Cmt => (c.seq_len().saturating_mul(max_agents), c.seq_len()),
            Stack::St => {
                let rows = c.t_total().saturating_mul(max_agents);
                (rows, rows)
            }
        };
        let m = rows.clamp(1, k::TILE_MAX_ROWS);
        let bq = keys.clamp(1, k::TILE_MAX_ROWS).min(m);
        let keys = if keys > k::ATTENTION_ONE_TILE_MAX {
            k::ATTENTION_KEY_TILE
        } else {
            keys.max(1)
        };
        for site in k::Site::ALL {
            let shape = |m: usize, k: usize, n: usize, b_rs: usize| k::ProductShape {
                m,
                k,
                n,
                b_rs,
                // Weights come from further away than the keys and values just computed.
                cold: !matches!(site, k::Site::Scores | k::Site::Context),
            };
            let s = match site {
                k::Site::KeysValues | k::Site::Queries | k::Site::OutProj => {
                    shape(m, d, panel(d), panel(d))
                }
                k::Site::Ff1 => shape(m, d, panel(f), panel(f)),
                k::Site::Ff2 => shape(m, f, panel(d), panel(d)),
                k::Site::Scores => shape(bq, dh, keys, keys),
                k::Site::Context => shape(bq, keys, dh, 2 * d),
            };
            out.push((stack, site, s));
        }
    }
    out
}

/// `"AMD EPYC (family 25 model 1 stepping 1)"`: the first CPU's model name
/// and numbers from `/proc/cpuinfo`, or the architecture where there is none.
fn cpu_name() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        info.lines()
            .find(|l| l.split(':').next().is_some_and(|k| k.trim() == name))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
    };
    match field("model name") {
        Some(name) => format!(
            "{name} (family {} model {} stepping {})",
            field("cpu family").unwrap_or_default(),
            field("model").unwrap_or_default(),
            field("stepping").unwrap_or_default()
        ),
        None => std::env::consts::ARCH.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The configuration of the committed fixture model `name`.
    fn fixture_config(name: &str) -> Config {
        let path = format!(
            "{}/../tests/fixtures/{name}.weights.safetensors",
            env!("CARGO_MANIFEST_DIR")
        );
        let bytes = std::fs::read(&path).unwrap();
        let (_, md) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        Config::from_metadata(md.metadata().as_ref().unwrap()).unwrap()
    }

    fn v(tile: u8, prefetch: u8) -> k::Variant {
        k::Variant { tile, prefetch }
    }

    #[test]
    fn choose_keeps_the_default_unless_faster_in_every_round() {
        let d = k::Variant::DEFAULT;
        let r = |x: f64| [x; ROUNDS];
        // Faster by more than the margin in every round: taken, the faster
        // of two such.
        assert_eq!(
            choose(&[(d, r(1.0)), (v(1, 24), r(0.9)), (v(2, 0), r(0.95))]),
            v(1, 24)
        );
        // Faster by less than the margin: the default stays.
        assert_eq!(choose(&[(d, r(1.0)), (v(1, 24), r(0.99))]), d);
        // Slower: the default stays.
        assert_eq!(choose(&[(d, r(1.0)), (v(1, 24), r(1.5))]), d);
        // Far faster in four rounds, slower in one: not a clear win.
        let mut once_slower = r(0.5);
        once_slower[2] = 1.1;
        assert_eq!(choose(&[(d, r(1.0)), (v(1, 24), once_slower)]), d);
        // Slow spells fall on both within a round: compared round by round,
        // the candidate wins every one.
        let spell = [1.0, 2.0, 1.0, 1.5, 1.0];
        let paired = [0.9, 1.8, 0.9, 1.35, 0.9];
        assert_eq!(choose(&[(d, spell), (v(1, 24), paired)]), v(1, 24));
        // A NaN round is a loss; no default timed: the default.
        let mut nan = r(0.5);
        nan[0] = f64::NAN;
        assert_eq!(choose(&[(d, r(1.0)), (v(1, 0), nan)]), d);
        assert_eq!(choose(&[(v(1, 0), r(0.5))]), d);
        // Never a variant whose median is not below the default's, whatever
        // the order.
        for times in [
            vec![(v(2, 48), r(0.5)), (d, r(0.4)), (v(1, 0), r(0.6))],
            vec![(d, r(2.0)), (v(1, 0), r(f64::NAN)), (v(2, 0), r(1.0))],
        ] {
            let c = choose(&times);
            let t = |x: k::Variant| median(&times.iter().find(|p| p.0 == x).unwrap().1);
            assert!(c == d || t(c) < t(d), "{c:?} chosen from {times:?}");
        }
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn splits_are_timed_only_where_a_short_layer_can_run_either_way() {
        let c = fixture_config("jrdb-full");
        // jrdb: 30 CMT tokens, 21 frames: one and two CMT sequences, an ST
        // scene of one and of three agents.
        assert_eq!(
            split_shapes(&c, 16),
            vec![
                (Stack::Cmt, 1, 30),
                (Stack::Cmt, 2, 30),
                (Stack::St, 1, 21),
                (Stack::St, 1, 63)
            ]
        );
        assert_eq!(
            split_shapes(&c, 1),
            vec![(Stack::Cmt, 1, 30), (Stack::St, 1, 21)]
        );
        // A long CMT sequence (jta's 435 tokens) never runs on tiles.
        let c = fixture_config("jta-full");
        assert!(c.seq_len() > k::TILE_MAX_ROWS);
        assert_eq!(
            split_shapes(&c, 16),
            vec![(Stack::St, 1, 21), (Stack::St, 1, 63)]
        );
    }

    #[test]
    fn measure_splits_keeps_another_split_only_where_faster_at_every_call() {
        let c = fixture_config("jrdb-full");
        let level = [1.0, 1.0];
        for (rows_cmt, rows_st, handover, want) in [
            // CMT: rows faster at both calls; ST: faster at one only.
            (
                [0.5, 0.5],
                [0.5, 1.2],
                level,
                (k::Split::Rows, k::Split::Steps),
            ),
            // Within the margin: the default.
            (
                [0.99, 0.99],
                [1.0, 1.0],
                [0.99, 0.99],
                (k::Split::Steps, k::Split::Steps),
            ),
            (
                [0.9, 0.9],
                [0.9, 0.9],
                level,
                (k::Split::Rows, k::Split::Rows),
            ),
            // Both faster at every call: the faster of the two; the
            // hand-over alone faster at every call: the hand-over.
            (
                [0.9, 0.9],
                [1.1, 1.1],
                [0.8, 0.95],
                (k::Split::Handover, k::Split::Handover),
            ),
            (
                [0.8, 0.8],
                [1.0, 1.0],
                [0.9, 0.9],
                (k::Split::Rows, k::Split::Handover),
            ),
        ] {
            let mut plan = Plan::FIXED;
            let mut calls = [0usize; 2];
            let timings = measure_splits(
                &c,
                16,
                &mut plan,
                Duration::from_millis(1),
                |stack, seq, p, _| {
                    let (table, i) = match stack {
                        Stack::Cmt => (rows_cmt, 0),
                        Stack::St => (rows_st, 1),
                    };
                    calls[i] += 1;
                    let short = usize::from(seq.total_rows() > 30);
                    match p.split() {
                        k::Split::Steps => 1.0,
                        k::Split::Rows => table[short],
                        k::Split::Handover => handover[short],
                    }
                },
            );
            assert_eq!(timings.len(), 4);
            assert!(calls.iter().all(|&n| n > 0));
            assert_eq!(
                (plan.cmt.split(), plan.st.split()),
                want,
                "{rows_cmt:?} {rows_st:?} {handover:?}"
            );
        }
    }

    #[test]
    fn plan_text_round_trips_and_refuses_other_keys() {
        let key = PlanKey {
            cpu: "Some CPU (family 1 model 2 stepping 3)".into(),
            path: "avx2",
            model: "d_model=64".into(),
        };
        let mut plan = Plan::FIXED;
        plan.cmt.set(k::Site::Ff1, v(1, 0));
        plan.st.set(k::Site::Context, v(2, 48));
        plan.st.set_split(k::Split::Rows);
        let text = plan.to_text(&key);
        assert!(
            text.contains("cmt.split steps") && text.contains("st.split rows"),
            "{text}"
        );
        assert_eq!(Plan::from_text(&text, &key).unwrap(), plan);
        // A file from before splits existed: the default split.
        let old: String = text
            .lines()
            .filter(|l| !l.contains(".split"))
            .map(|l| format!("{l}\n"))
            .collect();
        let mut want = plan;
        want.st.set_split(k::Split::Steps);
        assert_eq!(Plan::from_text(&old, &key).unwrap(), want);
        for other in [
            PlanKey {
                cpu: "Another CPU".into(),
                ..key.clone()
            },
            PlanKey {
                path: "avx512",
                ..key.clone()
            },
            PlanKey {
                model: "d_model=128".into(),
                ..key.clone()
            },
        ] {
            let e = Plan::from_text(&text, &other).unwrap_err().to_string();
            assert!(e.contains("written for"), "{e}");
        }
        for (bad, says) in [
            (
                text.replace("st.context tile=2", "st.context tile=9"),
                "needs tile",
            ),
            (
                text.replace("cmt.ff1 tile=1 prefetch=0", "cmt.ff1 tile=1"),
                "needs tile",
            ),
            (text.replace("cmt.kv", "cmt.kw"), "unknown product `kw`"),
            (text.replace("st.q ", "xt.q "), "unknown stack `xt`"),
            (text.replace("prefetch=0", "prefetch=-1"), "not a number"),
            (
                text.replace("st.split rows", "st.split cols"),
                "unknown split `cols`",
            ),
            (text.replace("cpu ", "# cpu "), "no `cpu` line"),
        ] {
            let e = Plan::from_text(&bad, &key).unwrap_err().to_string();
            assert!(e.contains(says), "{says}: got {e}");
        }
    }
}
