//! Golden tests: every fixture case written by the PyTorch reference
//! (`converter/fixtures.py`), run through the engine; final predictions within
//! 1e-4 m and every stored intermediate within its named tolerance.

mod common;

use common::*;
use transmotion::{Config, Model};

/// Checks the traced intermediates of one case against the fixture.
fn check_intermediates(
    f: &CaseFile,
    case: &CaseInfo,
    config: &Config,
    traced: &Collect,
    failures: &mut Vec<String>,
) {
    let c = &case.name;
    let (n, t, d, s) = (
        case.agents,
        config.t_total(),
        config.d_model,
        config.seq_len(),
    );
    let mut check = |what: String, got: &[f32], want: &[f32], tol| {
        if let Err(e) = compare(&what, got, want, tol) {
            failures.push(e);
        }
    };
    for cue in &config.cues {
        let key = if *cue == transmotion::Cue::Trajectory {
            "trajectory".to_string()
        } else {
            cue.name().to_string()
        };
        let name = format!("{c}.normalised.{key}");
        let (_, want) = f.expect(&name);
        check(
            name,
            &traced.tensors[&format!("normalised.{key}")],
            want,
            INPUTS,
        );
    }
    if !case.intermediates {
        return;
    }
    let (_, embed) = f.expect(&format!("{c}.embed"));
    for m in 0..n {
        check(
            format!("{c}.embed[agent {m}]"),
            &traced.tensors[&format!("embed@{m}")],
            &embed[m * s * d..(m + 1) * s * d],
            EMBED,
        );
    }
    for layer in 0..config.num_layers_local {
        let name = format!("{c}.cmt.{layer}");
        let (_, want) = f.expect(&name);
        check(
            name,
            &traced.tensors[&format!("cmt.{layer}")],
            want,
            ACTIVATIONS,
        );
    }
    let name = format!("{c}.cmt_out");
    check(
        name.clone(),
        &traced.tensors["cmt_out"],
        &f.expect(&name).1[..n * t * d],
        ACTIVATIONS,
    );
    for layer in 0..config.num_layers_global {
        let name = format!("{c}.st.{layer}");
        let (_, want) = f.expect(&name);
        // The pruned last layer computes only the primary's rows of the
        // predicted frames, T_obs..T (the primary's rows come first).
        let want = if layer + 1 == config.num_layers_global {
            &want[config.t_obs * d..t * d]
        } else {
            want
        };
        check(
            name,
            &traced.tensors[&format!("st.{layer}")],
            want,
            ACTIVATIONS,
        );
    }
}

#[test]
fn every_fixture_case_matches_the_reference() {
    let mut failures = Vec::new();
    let mut checked = 0;
    for path in case_files(|name| !name.contains("-orig.")) {
        let f = CaseFile::read(&path);
        let weights = fixtures_dir().join(f.weights_name());
        let model = Model::load(&weights).unwrap_or_else(|e| panic!("{}: {e}", weights.display()));
        let config = model.config().clone();
        let cases = f.cases();
        let max_n = cases.iter().map(|c| c.agents).max().unwrap_or(1);
        let mut session = model.session(max_n).unwrap();
        let mut future = vec![[0f64; 2]; config.t_pred];
        for case in &cases {
            let scene = f.scene(case, &config);
            let mut traced = Collect::default();
            session
                .predict_traced(&scene, case.primary, &mut future, &mut traced)
                .unwrap_or_else(|e| panic!("{}: {e}", case.name));
            check_intermediates(&f, case, &config, &traced, &mut failures);
            let name = format!("{}.prediction_normalised", case.name);
            if let Err(e) = compare(
                &name,
                &traced.tensors["prediction_normalised"],
                &f.expect(&name).1,
                PREDICTION_M,
            ) {
                failures.push(e);
            }
            let name = format!("{}.prediction", case.name);
            if let Err(e) = compare(&name, &flatten(&future), &f.expect(&name).1, PREDICTION_M) {
                failures.push(e);
            }
            if case.all {
                let mut all = vec![[0f64; 2]; case.agents * config.t_pred];
                session.predict_all(&scene, &mut all).unwrap();
                let name = format!("{}.prediction_all", case.name);
                if let Err(e) = compare(&name, &flatten(&all), &f.expect(&name).1, PREDICTION_M) {
                    failures.push(e);
                }
            }
            checked += 1;
        }
        eprintln!("{}: {} cases", path.display(), cases.len());
    }
    assert!(checked > 0, "no fixture cases were checked");
    assert!(
        failures.is_empty(),
        "{} mismatches:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn batches_equal_scenes_run_alone() {
    let mut batches = 0;
    for path in case_files(|name| !name.contains("-orig.")) {
        let f = CaseFile::read(&path);
        let model = Model::load(fixtures_dir().join(f.weights_name())).unwrap();
        let config = model.config().clone();
        let cases = f.cases();
        for (batch, names) in f.batches() {
            let infos: Vec<&CaseInfo> = names
                .iter()
                .map(|n| {
                    cases
                        .iter()
                        .find(|c| &c.name == n)
                        .expect("batch names a case")
                })
                .collect();
            let scenes: Vec<_> = infos.iter().map(|c| f.scene(c, &config)).collect();
            let max_n = infos.iter().map(|c| c.agents).max().unwrap();
            let mut session = model.session(max_n).unwrap();
            let mut out = vec![[0f64; 2]; scenes.len() * config.t_pred];
            session.predict_batch(&scenes, &mut out).unwrap();
            // Against the reference's padded batched forward.
            let name = format!("batch.{batch}.prediction");
            compare(&name, &flatten(&out), &f.expect(&name).1, PREDICTION_M).unwrap();
            // And bit for bit against each scene alone, in a fresh session.
            for (k, scene) in scenes.iter().enumerate() {
                let mut alone = vec![[0f64; 2]; config.t_pred];
                model
                    .session(scene.agents())
                    .unwrap()
                    .predict(scene, &mut alone)
                    .unwrap();
                assert_eq!(
                    &out[k * config.t_pred..(k + 1) * config.t_pred],
                    &alone[..],
                    "{batch}: scene {k} differs from alone"
                );
            }
            batches += 1;
        }
    }
    assert!(batches > 0, "no fixture batches were checked");
}
