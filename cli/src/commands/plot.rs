//! `transmotion plot`: a scene (and its predictions) as an SVG picture.

use super::{usage_error, write_output, Failure, Options};
use transmotion::{json, AttentionMaps, Scene};
use transmotion_cli::plot::Plot;

/// `plot [--weights W] --input SCENE.json [--truth FUTURE.json] [--output scene.svg] [--all] [--attention]`.
/// `--attention` is a flag here (a file name in `predict`), so it is taken
/// out before the shared option parser sees the rest.
pub(crate) fn parse(args: &[String]) -> Result<(Options, bool), Failure> {
    let attention = args.iter().any(|a| a == "--attention");
    let rest: Vec<String> = args
        .iter()
        .filter(|a| *a != "--attention")
        .cloned()
        .collect();
    Ok((Options::parse(&rest)?, attention))
}

pub(crate) fn run(o: &Options, attention: bool) -> Result<(), Failure> {
    let input = o
        .input
        .as_ref()
        .ok_or_else(|| usage_error("plot needs --input SCENE.json"))?;
    if input.extension().is_some_and(|e| e == "jsonl") {
        return Err(usage_error(
            "plot draws one scene: give a .json file, not .jsonl",
        ));
    }
    let model = o.model()?;
    let c = model.config();
    let text = std::fs::read_to_string(input)
        .map_err(|e| format!("cannot read {}: {e}", input.display()))?;
    let mut scene = Scene::for_config(c);
    json::parse_scene(&text, c, &mut scene).map_err(|e| format!("{}: {e}", input.display()))?;
    let truth = match &o.truth {
        None => None,
        Some(path) => Some(read_truth(path, scene.id(scene.primary()))?),
    };

    let n = scene.agents();
    let mut session = model.session(n)?;
    let mut plot = Plot::from_scene(&scene);
    let primary = scene.primary();
    let mut future = vec![[0f64; 2]; c.t_pred];
    let mut maps = AttentionMaps::new(&model, n)?;
    session
        .predict_with_attention(&scene, primary, &mut future, &mut maps)
        .map_err(|e| format!("{}: {e}", input.display()))?;
    plot.agents[primary].prediction = Some(future.clone());
    if o.all {
        for agent in (0..n).filter(|&a| a != primary) {
            if !scene.has_last_position(agent) {
                continue; // cannot be a primary: drawn without a prediction
            }
            session
                .predict_agent(&scene, agent, &mut future)
                .map_err(|e| format!("{}: {e}", input.display()))?;
            plot.agents[agent].prediction = Some(future.clone());
        }
    }
    if attention {
        let mut temporal = vec![0f32; c.t_obs];
        maps.temporal(c.num_layers_local - 1, &mut temporal)?;
        plot.temporal = Some(temporal);
        plot.temporal_label = format!(
            "temporal attention of {} (last CMT layer, mean over heads and latent queries)",
            scene.id(primary)
        );
    }
    plot.truth = truth;
    plot.title = format!(
        "{} · {} ({} preset) · {n} agents",
        input
            .file_name()
            .and_then(|f| f.to_str())
            .unwrap_or("scene"),
        o.weights
            .as_ref()
            .and_then(|w| w.file_name())
            .and_then(|f| f.to_str())
            .unwrap_or("default model"),
        c.preset
    );
    write_output(o.output.as_deref(), &plot.to_svg())
}

/// `{"trajectory": [[x, y], ...]}` (other keys ignored; an `id`, if given,
/// must be the primary's).
fn read_truth(path: &std::path::Path, primary_id: &str) -> Result<Vec<[f64; 2]>, Failure> {
    let here = |msg: String| Failure::from(format!("{}: {msg}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| here(format!("cannot read: {e}")))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| here(format!("not valid JSON: {e}")))?;
    if let Some(id) = v.get("id").and_then(|i| i.as_str()) {
        if id != primary_id {
            return Err(here(format!(
                "the ground truth is for `{id}`, the scene's primary is `{primary_id}`"
            )));
        }
    }
    let list = v
        .get("trajectory")
        .and_then(|t| t.as_array())
        .ok_or_else(|| here("expected {\"trajectory\": [[x, y], ...]}".into()))?;
    list.iter()
        .enumerate()
        .map(|(i, p)| match p.as_array().map(|a| a.as_slice()) {
            Some([x, y]) => match (x.as_f64(), y.as_f64()) {
                (Some(x), Some(y)) if x.is_finite() && y.is_finite() => Ok([x, y]),
                _ => Err(here(format!("trajectory[{i}]: expected two numbers"))),
            },
            _ => Err(here(format!("trajectory[{i}]: expected [x, y]"))),
        })
        .collect()
}
