//! `transmotion predict`: scene JSON (or one scene per line of a `.jsonl`) in,
//! world-coordinate predictions out.

use super::{usage_error, write_output, Failure, Options};
use transmotion::{json, AttentionMaps, Model, Scene};
use transmotion_cli::json::{write_attention, write_prediction};

pub(crate) fn run(o: &Options) -> Result<(), Failure> {
    let input = o
        .input
        .as_ref()
        .ok_or_else(|| usage_error("predict needs --input SCENE.json"))?;
    let model = o.model()?;
    let text = std::fs::read_to_string(input)
        .map_err(|e| format!("cannot read {}: {e}", input.display()))?;
    let jsonl = input.extension().is_some_and(|e| e == "jsonl");
    if jsonl && o.attention.is_some() {
        return Err(usage_error("--attention needs a single-scene .json input"));
    }
    let mut predictor = Predictor::new(&model, o.all, o.threads);
    let mut out = String::new();
    if jsonl {
        let mut failed = None;
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            match predictor.run(line, None) {
                Ok(predictions) => out.push_str(&predictions),
                Err(e) => {
                    // The other lines' results are kept; this line records its error.
                    let msg = format!("line {}: {e}", i + 1);
                    out.push_str(&format!(
                        "{{\"error\":{},\"line\":{}}}",
                        serde_json::Value::String(e.to_string()),
                        i + 1
                    ));
                    failed.get_or_insert(msg);
                }
            }
            out.push('\n');
        }
        write_output(o.output.as_deref(), &out)?;
        if let Some(msg) = failed {
            return Err(format!("{}: {msg}", input.display()).into());
        }
    } else {
        // `--attention FILE`: `{"attention": [...]}`, one entry per predicted
        // agent, from the same predictions (each agent is predicted once).
        let mut attention = o
            .attention
            .as_ref()
            .map(|p| (p, String::from("{\"attention\":[")));
        out = predictor
            .run(&text, attention.as_mut().map(|(_, list)| list))
            .map_err(|e| format!("{}: {e}", input.display()))?;
        out.push('\n');
        if let Some((path, mut list)) = attention {
            list.push_str("]}\n");
            write_output(Some(path), &list)?;
        }
        write_output(o.output.as_deref(), &out)?;
    }
    Ok(())
}

/// Parses scenes and predicts them, reusing one scene, one session, one output
/// buffer and (with `--attention`) one set of attention maps.
struct Predictor<'m> {
    model: &'m Model,
    all: bool,
    threads: usize,
    scene: Scene,
    session: Option<transmotion::Session<'m>>,
    maps: Option<AttentionMaps>,
    future: Vec<[f64; 2]>,
}

impl<'m> Predictor<'m> {
    fn new(model: &'m Model, all: bool, threads: usize) -> Self {
        Predictor {
            model,
            all,
            threads,
            scene: Scene::for_config(model.config()),
            session: None,
            maps: None,
            future: Vec::new(),
        }
    }

    /// One scene's JSON text to its `{"predictions": [...]}` line. With
    /// `attention`, also appends each predicted agent's attention maps to that
    /// `{"attention": [...]}` list being written, from the same predictions.
    fn run(&mut self, text: &str, attention: Option<&mut String>) -> transmotion::Result<String> {
        let config = self.model.config();
        json::parse_scene(text, config, &mut self.scene)?;
        let n = self.scene.agents();
        if self.session.as_ref().is_none_or(|s| s.max_agents() < n) {
            self.session = Some(super::planning::session(self.model, n, self.threads)?);
        }
        if attention.is_some() && self.maps.as_ref().is_none_or(|m| m.max_agents() < n) {
            self.maps = Some(AttentionMaps::new(self.model, n)?);
        }
        let session = self.session.as_mut().expect("session was just made");
        let mut attention = attention.zip(self.maps.as_mut());
        let t_pred = config.t_pred;
        let agents: Vec<usize> = if self.all {
            (0..n).collect()
        } else {
            vec![self.scene.primary()]
        };
        self.future.resize(t_pred, [0.0; 2]);
        let mut out = String::from("{\"predictions\":[");
        for (k, &agent) in agents.iter().enumerate() {
            match attention.as_mut() {
                Some((list, maps)) => {
                    session.predict_with_attention(&self.scene, agent, &mut self.future, maps)?;
                    if k > 0 {
                        list.push(',');
                    }
                    write_attention(list, maps, &self.scene);
                }
                None => session.predict_agent(&self.scene, agent, &mut self.future)?,
            }
            if k > 0 {
                out.push(',');
            }
            write_prediction(&mut out, self.scene.id(agent), &self.future);
        }
        out.push_str("]}");
        Ok(out)
    }
}
