//! Kernel plans change no bits: every golden fixture case, predicted on every
//! plan (each micro-kernel variant on every product, plans mixing variants
//! across products and splits of short layers across stacks, and one
//! measured on this machine), gives exactly the
//! fixed plan's output, which is itself within the golden tolerance of the
//! PyTorch reference. One and two threads; `predict` and `predict_all`.

mod common;

use common::*;
use transmotion::plan::Stack;
use transmotion::{Model, Plan};
use transmotion_kernels::{selected_path, LayerPlan, Path, Site, Split, Variant};

/// The plans to run: each variant everywhere, the default variant with
/// short layers split by rows everywhere, then plans giving each product
/// of each stack a different variant, and the CMT or the ST (alternately)
/// the rows split.
fn plans(path: Path) -> Vec<(String, Plan)> {
    let variants = Variant::candidates(path);
    let mut out: Vec<(String, Plan)> = variants
        .iter()
        .map(|&v| {
            let layer = LayerPlan::uniform(v);
            (
                v.describe(path),
                Plan {
                    cmt: layer,
                    st: layer,
                },
            )
        })
        .collect();
    for split in [Split::Rows, Split::Handover] {
        let layer = LayerPlan::DEFAULT.with_split(split);
        out.push((
            format!("split {}", split.name()),
            Plan {
                cmt: layer,
                st: layer,
            },
        ));
    }
    for shift in 1..variants.len() {
        let mut plan = Plan::FIXED;
        match shift % 4 {
            0 => plan.st.set_split(Split::Rows),
            1 => plan.cmt.set_split(Split::Rows),
            2 => plan.st.set_split(Split::Handover),
            _ => plan.cmt.set_split(Split::Handover),
        }
        for (s, stack) in Stack::ALL.into_iter().enumerate() {
            for (i, site) in Site::ALL.into_iter().enumerate() {
                let v = variants[(i + s + shift) % variants.len()];
                match stack {
                    Stack::Cmt => plan.cmt.set(site, v),
                    Stack::St => plan.st.set(site, v),
                }
            }
        }
        out.push((format!("mixed {shift}"), plan));
    }
    out
}

#[test]
fn every_plan_gives_the_fixed_plans_bits_on_the_golden_fixtures() {
    let path = selected_path();
    let plans = plans(path);
    println!("kernel path {path:?}: {} plans", plans.len());
    let mut checked = 0;
    for file in case_files(|name| !name.contains("-orig.")) {
        let f = CaseFile::read(&file);
        let model = Model::load(fixtures_dir().join(f.weights_name())).unwrap();
        let config = model.config().clone();
        let cases = f.cases();
        let max_n = cases.iter().map(|c| c.agents).max().unwrap_or(1);
        // On two threads, so that the splits are measured too.
        let mut measured = model.session_with_threads(max_n, 2).unwrap();
        let report = measured.measure_plan();
        let mut all_plans = plans.clone();
        all_plans.push(("measured".into(), report.plan));
        for threads in [1, 2] {
            let mut session = model.session_with_threads(max_n, threads).unwrap();
            for case in &cases {
                let scene = f.scene(case, &config);
                let run = |session: &mut transmotion::Session<'_>| {
                    let mut one = vec![[0f64; 2]; config.t_pred];
                    session
                        .predict_agent(&scene, case.primary, &mut one)
                        .unwrap();
                    let mut all = vec![[0f64; 2]; case.agents * config.t_pred];
                    if case.all {
                        session.predict_all(&scene, &mut all).unwrap();
                    }
                    (one, all)
                };
                session.set_plan(Plan::FIXED);
                let want = run(&mut session);
                // The fixed plan is the reference's prediction.
                let name = format!("{}.prediction", case.name);
                compare(&name, &flatten(&want.0), &f.expect(&name).1, PREDICTION_M).unwrap();
                for (label, plan) in &all_plans {
                    session.set_plan(*plan);
                    assert_eq!(session.plan(), *plan);
                    let got = run(&mut session);
                    assert!(
                        got == want,
                        "{}: plan {label} ({threads} threads) differs from the fixed plan",
                        case.name
                    );
                    checked += 1;
                }
            }
        }
    }
    assert!(checked > 0, "no fixture case was run");
    println!("{checked} (case, plan, threads) runs, all bit-identical");
}

#[test]
fn a_measured_plan_is_reported_and_saved() {
    let file = case_files(|name| !name.contains("-orig."))
        .into_iter()
        .next()
        .expect("a fixture file");
    let f = CaseFile::read(&file);
    let model = Model::load(fixtures_dir().join(f.weights_name())).unwrap();
    let config = model.config();
    let report = Plan::measure(config, 16);
    println!(
        "measured in {:?}:\n{}",
        report.elapsed,
        report.plan.describe()
    );
    if selected_path() == Path::Faer {
        assert!(report.sites.is_empty() && report.plan == Plan::FIXED);
        return;
    }
    // Every product of both stacks timed, the default among the candidates,
    // and no choice measured slower than the default.
    assert_eq!(report.sites.len(), 2 * Site::ALL.len());
    for s in &report.sites {
        assert_eq!(s.candidates[0].0, Variant::DEFAULT);
        assert!(s.candidates.len() > 1);
        assert!(
            s.chosen == Variant::DEFAULT || s.chosen_s < s.default_s,
            "{:?} {:?}: chose {:?} at {} s over the default's {} s",
            s.stack,
            s.site,
            s.chosen,
            s.chosen_s,
            s.default_s
        );
        assert_eq!(report.plan.layer(s.stack).get(s.site), s.chosen);
    }
    // Saved and loaded: the same plan; refused for another model's shape.
    let dir = std::env::temp_dir().join(format!("transmotion-plan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("plan.txt");
    report.plan.save(&path, config).unwrap();
    assert_eq!(Plan::load(&path, config).unwrap(), report.plan);
    let mut other = config.clone();
    other.dim_feedforward += 1;
    let e = Plan::load(&path, &other).unwrap_err().to_string();
    assert!(e.contains("written for model"), "{e}");
    let e = Plan::load(dir.join("missing.txt"), config)
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.txt"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_measured_split_is_never_slower_than_the_default() {
    for file in case_files(|name| !name.contains("-orig.")) {
        let f = CaseFile::read(&file);
        let model = Model::load(fixtures_dir().join(f.weights_name())).unwrap();
        let config = model.config().clone();
        // One thread: nothing to split, nothing timed.
        let one = model.session(16).unwrap().measure_plan();
        assert!(one.splits.is_empty() && one.threads == 1);
        assert_eq!(
            (one.plan.cmt.split(), one.plan.st.split()),
            (Split::Steps, Split::Steps)
        );
        let report = model.session_with_threads(16, 2).unwrap().measure_plan();
        println!("{}: measured in {:?}", f.weights_name(), report.elapsed);
        for t in &report.splits {
            println!(
                "  {}.split {} x {}: steps {:.1} us, rows {:.1} us, handover {:.1} us",
                t.stack.name(),
                t.sequences,
                t.len,
                t.steps_s * 1e6,
                t.rows_s * 1e6,
                t.handover_s * 1e6
            );
        }
        if selected_path() == Path::Faer {
            assert!(report.splits.is_empty() && report.plan == Plan::FIXED);
            continue;
        }
        assert_eq!(report.threads, 2);
        for stack in Stack::ALL {
            let unit = match stack {
                Stack::Cmt => config.seq_len(),
                Stack::St => config.t_total(),
            };
            let timed: Vec<_> = report.splits.iter().filter(|t| t.stack == stack).collect();
            // Timed exactly where a short layer can run either way: one
            // agent, and as many as fit in a short layer.
            assert_eq!(
                timed.is_empty(),
                unit > transmotion_kernels::TILE_MAX_ROWS,
                "{stack:?}"
            );
            for t in &timed {
                assert!(t.sequences * t.len <= transmotion_kernels::TILE_MAX_ROWS);
                assert!(t.steps_s.is_finite() && t.steps_s > 0.0, "{t:?}");
            }
            // Another split only where it was faster at every timed call.
            match report.plan.layer(stack).split() {
                Split::Steps => {}
                Split::Rows => assert!(
                    timed.iter().all(|t| t.rows_s < t.steps_s),
                    "{stack:?}: {timed:?}"
                ),
                Split::Handover => assert!(
                    timed.iter().all(|t| t.handover_s < t.steps_s),
                    "{stack:?}: {timed:?}"
                ),
            }
        }
    }
}
