//! Kernel plans against each other, prediction by prediction, in one process:
//! a plain program (harness = false) for A/B tests of plans on a host whose
//! speed swings.
//!
//! ```sh
//! cargo bench --bench plan_ab -- --weights W --plans fixed,FILE[,...] [--agents N] [--threads T]
//!                                [--cycles K]
//! ```
//!
//! One session, switched from plan to plan (`--plans`: `fixed`, `measure`
//! or a plan file, as `engine_times --plan` takes them; `Session::set_plan`
//! between calls), so that every plan runs on the same workspace and, on
//! more than one thread, the same pool (sessions of their own would each
//! have a worker, and one's spinning worker would take a core from the
//! next). Each cycle runs one prediction on every plan, the order rotated
//! from cycle to cycle, so a slow spell of the host (on
//! the development VM they last seconds to minutes and cost up to 1.5x)
//! falls on all plans alike; `ab.py`'s alternating processes can only
//! interleave runs of about a second, across which the spells still differ.
//!
//! Printed per plan: the median and the 10th percentile of its times, and
//! the median over cycles of its time divided by the first plan's time in
//! the same cycle (the paired ratio: < 1 is faster than the first plan),
//! with the share of cycles in which it was the faster. Every plan's
//! prediction is checked to be the same bits as the first's (every plan
//! gives the same bits).

use std::hint::black_box;
use std::time::Instant;
use transmotion::Model;

mod common;
use common::{session, synthetic_scene};

fn main() {
    let mut args = std::env::args().skip(1);
    let (mut weights, mut plans, mut agents, mut threads, mut cycles) =
        (None, None::<String>, 1usize, 1usize, 400usize);
    while let Some(a) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--weights" => weights = Some(value()),
            "--plans" => plans = Some(value()),
            "--agents" => agents = value().parse().expect("--agents N"),
            "--threads" => threads = value().parse().expect("--threads N"),
            "--cycles" => cycles = value().parse().expect("--cycles K"),
            "--bench" => {} // passed by `cargo bench`
            other => panic!("unknown argument {other}"),
        }
    }
    let weights = weights.expect("--weights FILE");
    let plans: Vec<String> = plans
        .expect("--plans A,B[,...]")
        .split(',')
        .map(str::to_string)
        .collect();
    assert!(plans.len() >= 2, "--plans needs at least two plans");
    let model = Model::load(&weights).unwrap_or_else(|e| panic!("{weights}: {e}"));
    let c = model.config();
    let scene = synthetic_scene(c, agents);
    let mut session = session(&model, agents, threads);
    let plans: Vec<_> = plans
        .iter()
        .map(|how| {
            let described = common::apply_plan(&mut session, how, &model);
            println!("plan {how}: {described}");
            (how.as_str(), session.plan())
        })
        .collect();
    let p = plans.len();
    let mut futures = vec![vec![[0f64; 2]; c.t_pred]; p];
    for _ in 0..20.max(cycles / 20) {
        for ((_, plan), f) in plans.iter().zip(&mut futures) {
            session.set_plan(*plan);
            session.predict(&scene, f).unwrap();
        }
    }
    for f in &futures[1..] {
        assert!(
            f.iter()
                .flatten()
                .zip(futures[0].iter().flatten())
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "plans gave different predictions"
        );
    }
    let mut times = vec![Vec::with_capacity(cycles); p];
    for cycle in 0..cycles {
        for k in 0..p {
            let i = (cycle + k) % p;
            session.set_plan(plans[i].1);
            let start = Instant::now();
            session.predict(black_box(&scene), &mut futures[i]).unwrap();
            times[i].push(start.elapsed().as_secs_f64() * 1e6);
            black_box(&futures[i]);
        }
    }
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "?".into());
    println!(
        "CPU {cpu}; {agents} agents, {} threads, {cycles} cycles of {p} predictions",
        session.threads()
    );
    println!(
        "{:>28} {:>10} {:>10} {:>12} {:>8}",
        "plan", "median", "p10", "paired", "faster"
    );
    for (i, (how, _)) in plans.iter().enumerate() {
        let ratios: Vec<f64> = times[i]
            .iter()
            .zip(&times[0])
            .map(|(t, t0)| t / t0)
            .collect();
        let faster = ratios.iter().filter(|&&r| r < 1.0).count() as f64 / cycles as f64;
        println!(
            "{:>28} {:>8.1}us {:>8.1}us {:>12.4} {:>7.0}%",
            short(how),
            quantile(&times[i], 0.5),
            quantile(&times[i], 0.1),
            quantile(&ratios, 0.5),
            100.0 * faster
        );
    }
}

/// The last 28 characters of a plan's name (a file path's end).
fn short(how: &str) -> &str {
    let skip = how.chars().count().saturating_sub(28);
    how.char_indices().nth(skip).map_or(how, |(i, _)| &how[i..])
}

fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}
