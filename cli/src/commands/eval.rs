//! `transmotion eval --weights W --data DIR [--baseline cv] [--neighbours K]
//! [--radius M]`: ADE / FDE on ETH-UCY text files through the engine, on the
//! samples of `transmotion_cli::eth_ucy` (the Social-GAN windowing of
//! `converter/data.py`), each primary's neighbours capped by `--neighbours`
//! / `--radius` (`eth_ucy::select_neighbours` has the rule).
//! `--data` may also be TrajNet++ ndjson (a `*.ndjson` file or a folder
//! holding them): the samples of `transmotion_cli::trajnet`, end-aligned as
//! `converter/data.py`'s `load_ndjson`.
//! The last line is exactly `ade=<f> fde=<f> samples=<n>`.

use super::{usage_error, Failure, Options};
use transmotion::Scene;
use transmotion_cli::eth_ucy::{self, NeighbourCaps, DEFAULT_T_OBS, DEFAULT_T_PRED};
use transmotion_cli::trajnet;

/// The common options, and `--neighbours K` / `--radius M` (eval's own).
pub(crate) fn parse(args: &[String]) -> Result<(Options, NeighbourCaps), Failure> {
    let mut caps = NeighbourCaps::default();
    let mut rest = Vec::with_capacity(args.len());
    let mut it = args.iter();
    while let Some(flag) = it.next() {
        let mut value = |name: &str| {
            it.next()
                .ok_or_else(|| usage_error(format!("{name} needs a value")))
        };
        match flag.as_str() {
            "--neighbours" => {
                caps.nearest =
                    Some(NeighbourCaps::parse_nearest(value(flag)?).map_err(usage_error)?)
            }
            "--radius" => {
                caps.radius = Some(NeighbourCaps::parse_radius(value(flag)?).map_err(usage_error)?)
            }
            _ => rest.push(flag.clone()),
        }
    }
    Ok((Options::parse(&rest)?, caps))
}

pub(crate) fn run(o: &Options, caps: NeighbourCaps) -> Result<(), Failure> {
    let data = o
        .data
        .as_ref()
        .ok_or_else(|| usage_error("eval needs --data DIR"))?;
    let baseline = match o.baseline.as_deref() {
        None => false,
        Some("cv") => true,
        Some(other) => {
            return Err(usage_error(format!(
                "unknown --baseline `{other}` (only `cv`)"
            )))
        }
    };
    let model = if baseline && o.weights.is_none() {
        None
    } else {
        Some(o.model()?)
    };
    let (t_obs, t_pred, max_agents) = match &model {
        Some(m) => (m.config().t_obs, m.config().t_pred, m.config().person_rows),
        None => (DEFAULT_T_OBS, DEFAULT_T_PRED, 1000),
    };
    if let Some(m) = &model {
        if !baseline && m.config().cues.len() > 1 {
            eprintln!(
                "note: the {} model has visual cues; eval reads trajectories only, so they are absent",
                m.config().preset
            );
        }
    }
    let ndjson = trajnet::is_ndjson(data);
    let samples = if ndjson {
        trajnet::load_with(data, t_obs, t_pred, max_agents, caps)?
    } else {
        eth_ucy::load_with(data, t_obs, t_pred, max_agents, caps)?
    };
    if samples.is_empty() {
        return Err(format!(
            "{}: no evaluation {} (need {} {}frames)",
            data.display(),
            if ndjson { "scenes" } else { "windows" },
            t_obs + t_pred,
            if ndjson { "" } else { "consecutive " }
        )
        .into());
    }

    let (mut ade, mut fde) = (0f64, 0f64);
    let mut pred = vec![[0f64; 2]; t_pred];
    match (&model, baseline) {
        (_, true) => {
            for s in &samples {
                s.constant_velocity(t_obs, &mut pred);
                eth_ucy::accumulate(&pred, &s.future, &mut ade, &mut fde);
            }
        }
        (Some(model), false) => {
            let most = samples.iter().map(|s| s.agents).max().unwrap_or(1);
            let mut session = super::planning::session(model, most, o.threads)?;
            // Samples in batches (`predict_batch`: one forward over many scenes,
            // group-parallel on several threads); each prediction is bit for bit
            // the scene's alone, and the sums run in sample order as before.
            const BATCH: usize = 64;
            let mut scenes: Vec<Scene> = (0..BATCH.min(samples.len()))
                .map(|_| Scene::for_config(model.config()))
                .collect();
            let mut preds = vec![[0f64; 2]; scenes.len() * t_pred];
            for chunk in samples.chunks(BATCH) {
                for (s, scene) in chunk.iter().zip(&mut scenes) {
                    s.fill_scene(scene)?;
                }
                let out = &mut preds[..chunk.len() * t_pred];
                session.predict_batch(&scenes[..chunk.len()], out)?;
                for (s, pred) in chunk.iter().zip(out.chunks_exact(t_pred)) {
                    eth_ucy::accumulate(pred, &s.future, &mut ade, &mut fde);
                }
            }
        }
        (None, false) => unreachable!("a model is loaded unless --baseline is given"),
    }
    let n = samples.len() as f64;
    println!(
        "ade={:.4} fde={:.4} samples={}",
        ade / n,
        fde / n,
        samples.len()
    );
    Ok(())
}
