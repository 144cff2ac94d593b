//! The kernel plan every command's session runs on (`transmotion::plan`),
//! from the `TRANSMOTION_PLAN` environment variable:
//!
//! - unset or `measure`: measured when the first session is made (about
//!   31-37 ms; on more than one thread the split of short layers too), then
//!   reused by the process's later sessions;
//! - `fixed`: the fixed default, no timing;
//! - any other value is a plan file: read if it exists (an error if it was
//!   written for another CPU or model), otherwise measured and written there,
//!   so that the next run (the next boot) uses the same plan.
//!
//! The plan changes no result, only the time.

use std::cell::RefCell;
use std::path::PathBuf;
use transmotion::{Error, Model, Plan, PlanReport, Result, Session};

/// The environment variable naming the plan ([module docs](self)).
pub(crate) const PLAN_ENV: &str = "TRANSMOTION_PLAN";

/// Where a command's plan comes from.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Source {
    Measure,
    Fixed,
    File(PathBuf),
}

impl Source {
    pub(crate) fn from_env() -> Source {
        match std::env::var_os(PLAN_ENV) {
            None => Source::Measure,
            Some(v) if v == "measure" || v.is_empty() => Source::Measure,
            Some(v) if v == "fixed" => Source::Fixed,
            Some(v) => Source::File(PathBuf::from(v)),
        }
    }
}

/// How the plan was obtained, for `inspect` and `bench` to print.
pub(crate) enum Origin {
    Fixed,
    Measured(PlanReport),
    Loaded(PathBuf),
    MeasuredAndSaved(PlanReport, PathBuf),
}

thread_local! {
    /// The plan this process decided on, once decided.
    static DECIDED: RefCell<Option<Plan>> = const { RefCell::new(None) };
}

/// Puts `session` on the plan [`PLAN_ENV`] says (measured on the session
/// itself: its size and threads), and returns it with how it was obtained.
pub(crate) fn decide(session: &mut Session<'_>) -> Result<(Plan, Origin)> {
    // A copy: measuring borrows the session mutably.
    let config = &session.model().config().clone();
    let (plan, origin) = match Source::from_env() {
        Source::Fixed => (Plan::FIXED, Origin::Fixed),
        Source::Measure => {
            let report = session.measure_plan();
            (report.plan, Origin::Measured(report))
        }
        Source::File(path) if path.exists() => {
            let plan = Plan::load(&path, config).map_err(|e| {
                Error::InvalidArgument(format!("{PLAN_ENV}={}: {e}", path.display()))
            })?;
            (plan, Origin::Loaded(path))
        }
        Source::File(path) => {
            let report = session.measure_plan();
            report.plan.save(&path, config).map_err(|e| {
                Error::InvalidArgument(format!("{PLAN_ENV}={}: {e}", path.display()))
            })?;
            (report.plan, Origin::MeasuredAndSaved(report, path))
        }
    };
    session.set_plan(plan);
    DECIDED.with(|d| *d.borrow_mut() = Some(plan));
    Ok((plan, origin))
}

/// A session of `threads` threads for up to `max_agents` agents, on the
/// process's plan (decided now if no session was made before).
pub(crate) fn session(model: &Model, max_agents: usize, threads: usize) -> Result<Session<'_>> {
    let mut session = model.session_with_threads(max_agents, threads)?;
    match DECIDED.with(|d| *d.borrow()) {
        Some(plan) => session.set_plan(plan),
        None => {
            decide(&mut session)?;
        }
    }
    Ok(session)
}

/// Lines describing the plan and where it came from: its variants per
/// stack, and for a measured plan each product's default and chosen time.
pub(crate) fn describe(plan: &Plan, origin: &Origin) -> String {
    let mut out = String::new();
    let how = match origin {
        Origin::Fixed => format!("fixed default ({PLAN_ENV}=fixed)"),
        Origin::Measured(r) => format!("measured in {:.1} ms", r.elapsed.as_secs_f64() * 1e3),
        Origin::Loaded(p) => format!("loaded from {}", p.display()),
        Origin::MeasuredAndSaved(r, p) => format!(
            "measured in {:.1} ms, saved to {}",
            r.elapsed.as_secs_f64() * 1e3,
            p.display()
        ),
    };
    out.push_str(&format!(
        "kernel plan: {how}, {} kernels\n",
        transmotion_kernels::kernel_path()
    ));
    for line in plan.describe().lines() {
        out.push_str(&format!("  {line}\n"));
    }
    if let Origin::Measured(r) | Origin::MeasuredAndSaved(r, _) = origin {
        for s in &r.sites {
            out.push_str(&format!(
                "  {}.{:<8} m={:<3} k={:<4} n={:<4} default {:>7.2} us, chosen {:>7.2} us ({:.2}x)\n",
                s.stack.name(),
                s.site.name(),
                s.shape.m,
                s.shape.k,
                s.shape.n,
                s.default_s * 1e6,
                s.chosen_s * 1e6,
                s.default_s / s.chosen_s
            ));
        }
        for t in &r.splits {
            out.push_str(&format!(
                "  {}.split  {} x {} rows, {} threads: steps {:>7.2} us, rows {:>7.2} us ({:.2}x), handover {:>7.2} us ({:.2}x)\n",
                t.stack.name(),
                t.sequences,
                t.len,
                r.threads,
                t.steps_s * 1e6,
                t.rows_s * 1e6,
                t.steps_s / t.rows_s,
                t.handover_s * 1e6,
                t.steps_s / t.handover_s
            ));
        }
    }
    out
}
