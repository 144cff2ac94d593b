//! `transmotion predict`: scene JSON (or one scene per line of a `.jsonl`) in,
//! world-coordinate predictions out.

use super::{usage_error, write_output, Failure, Options};
use transmotion::{json, Model, Scene};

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
            match predictor.run(line) {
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
        out = predictor
            .run(&text)
            .map_err(|e| format!("{}: {e}", input.display()))?;
        out.push('\n');
        if let Some(path) = &o.attention {
            let maps = super::plot::attention_json(&model, &text, o.all)
                .map_err(|e| format!("{}: {e}", input.display()))?;
            write_output(Some(path), &maps)?;
        }
        write_output(o.output.as_deref(), &out)?;
    }
    Ok(())
}

/// Parses scenes and predicts them, reusing one scene, one session and one output buffer.
struct Predictor<'m> {
    model: &'m Model,
    all: bool,
    threads: usize,
    scene: Scene,
    session: Option<transmotion::Session<'m>>,
    future: Vec<[f32; 2]>,
}

impl<'m> Predictor<'m> {
    fn new(model: &'m Model, all: bool, threads: usize) -> Self {
        Predictor {
            model,
            all,
            threads,
            scene: Scene::for_config(model.config()),
            session: None,
            future: Vec::new(),
        }
    }

    /// One scene's JSON text to its `{"predictions": [...]}` line.
    fn run(&mut self, text: &str) -> transmotion::Result<String> {
        let config = self.model.config();
        json::parse_scene(text, config, &mut self.scene)?;
        let n = self.scene.agents();
        if self.session.as_ref().is_none_or(|s| s.max_agents() < n) {
            self.session = Some(self.model.session_with_threads(n, self.threads)?);
        }
        let session = self.session.as_mut().expect("session was just made");
        let t_pred = config.t_pred;
        let agents: Vec<usize> = if self.all {
            (0..n).collect()
        } else {
            vec![self.scene.primary()]
        };
        self.future.resize(t_pred, [0.0; 2]);
        let mut out = String::from("{\"predictions\":[");
        for (k, &agent) in agents.iter().enumerate() {
            session.predict_agent(&self.scene, agent, &mut self.future)?;
            if k > 0 {
                out.push(',');
            }
            json::write_prediction(&mut out, self.scene.id(agent), &self.future);
        }
        out.push_str("]}");
        Ok(out)
    }
}
