//! The `transmotion` command line (interfaces.md): `predict`, `inspect`, `bench`.
//! Any error is one line on stderr and a non-zero exit; output files are
//! written whole (to a temporary file renamed into place) or not at all.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;
use transmotion::{json, Cue, Model, Scene};

const USAGE: &str = "usage:
  transmotion predict [--weights FILE] --input SCENE.json|SCENES.jsonl [--output FILE] [--all] [--threads N]
  transmotion inspect [--weights FILE]
  transmotion bench   [--weights FILE] --agents N [--threads N] [--iters K] [--cues LIST]
Without --weights, $TRANSMOTION_WEIGHTS or the shipped weights/default.safetensors is used.";

/// An error for the user: the message, and whether to append the usage.
struct Failure {
    message: String,
    usage: bool,
}

impl<E: std::fmt::Display> From<E> for Failure {
    fn from(e: E) -> Self {
        Failure {
            message: e.to_string(),
            usage: false,
        }
    }
}

fn usage_error(message: impl Into<String>) -> Failure {
    Failure {
        message: message.into(),
        usage: true,
    }
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("predict") => Options::parse(&args[1..]).and_then(|o| predict(&o)),
        Some("inspect") => Options::parse(&args[1..]).and_then(|o| inspect(&o)),
        Some("bench") => Options::parse(&args[1..]).and_then(|o| bench(&o)),
        Some("-h" | "--help" | "help") => {
            println!("{USAGE}");
            Ok(())
        }
        Some(other) => Err(usage_error(format!("unknown command `{other}`"))),
        None => Err(usage_error("no command given")),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            if f.usage {
                eprintln!(
                    "transmotion: error: {} (see `transmotion --help`)",
                    f.message
                );
                ExitCode::from(2)
            } else {
                eprintln!("transmotion: error: {}", f.message);
                ExitCode::FAILURE
            }
        }
    }
}

#[derive(Default)]
struct Options {
    weights: Option<PathBuf>,
    input: Option<PathBuf>,
    output: Option<PathBuf>,
    all: bool,
    threads: usize,
    agents: Option<usize>,
    iters: usize,
    cues: Option<String>,
}

impl Options {
    fn parse(args: &[String]) -> Result<Options, Failure> {
        let mut o = Options {
            threads: 1,
            iters: 200,
            ..Default::default()
        };
        let mut it = args.iter();
        while let Some(flag) = it.next() {
            let mut value = |name: &str| {
                it.next()
                    .cloned()
                    .ok_or_else(|| usage_error(format!("{name} needs a value")))
            };
            match flag.as_str() {
                "--weights" => o.weights = Some(value("--weights")?.into()),
                "--input" => o.input = Some(value("--input")?.into()),
                "--output" => o.output = Some(value("--output")?.into()),
                "--all" => o.all = true,
                "--threads" => o.threads = positive(&value("--threads")?, "--threads")?,
                "--agents" => o.agents = Some(positive(&value("--agents")?, "--agents")?),
                "--iters" => o.iters = positive(&value("--iters")?, "--iters")?,
                "--cues" => o.cues = Some(value("--cues")?),
                other => return Err(usage_error(format!("unknown option `{other}`"))),
            }
        }
        if o.threads > 2 {
            // The persistent pool (1 or 2 threads) is sized for the target's two cores.
            return Err(usage_error(format!(
                "--threads {} is not supported (1 or 2)",
                o.threads
            )));
        }
        Ok(o)
    }

    fn model(&self) -> Result<Model, Failure> {
        let path = match &self.weights {
            Some(p) => p.clone(),
            None => default_weights()?,
        };
        Ok(Model::load(&path).map_err(|e| format!("{}: {e}", path.display()))?)
    }
}

fn positive(s: &str, name: &str) -> Result<usize, Failure> {
    match s.parse::<usize>() {
        Ok(n) if n > 0 => Ok(n),
        _ => Err(usage_error(format!(
            "{name} expects a positive integer, got `{s}`"
        ))),
    }
}

/// `--weights` absent: `$TRANSMOTION_WEIGHTS`, then the shipped default model.
fn default_weights() -> Result<PathBuf, Failure> {
    if let Some(p) = std::env::var_os("TRANSMOTION_WEIGHTS") {
        return Ok(PathBuf::from(p));
    }
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/default.safetensors");
    if shipped.is_file() {
        return Ok(shipped);
    }
    Err(Failure {
        message: format!(
            "no --weights given and the shipped default model {} is not there; pass --weights FILE \
             (convert a checkpoint with converter/export.py)",
            shipped.display()
        ),
        usage: false,
    })
}

fn predict(o: &Options) -> Result<(), Failure> {
    let input = o
        .input
        .as_ref()
        .ok_or_else(|| usage_error("predict needs --input SCENE.json"))?;
    let model = o.model()?;
    let text = std::fs::read_to_string(input)
        .map_err(|e| format!("cannot read {}: {e}", input.display()))?;
    let jsonl = input.extension().is_some_and(|e| e == "jsonl");
    let mut predictor = Predictor::new(&model, o.all);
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
        write_output(o.output.as_deref(), &out)?;
    }
    Ok(())
}

/// Parses scenes and predicts them, reusing one scene, one session and one output buffer.
struct Predictor<'m> {
    model: &'m Model,
    all: bool,
    scene: Scene,
    session: Option<transmotion::Session<'m>>,
    future: Vec<[f32; 2]>,
}

impl<'m> Predictor<'m> {
    fn new(model: &'m Model, all: bool) -> Self {
        Predictor {
            model,
            all,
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
            self.session = Some(self.model.session(n)?);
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

/// Writes `text` to `path` atomically (temp file + rename), or to stdout.
fn write_output(path: Option<&Path>, text: &str) -> Result<(), Failure> {
    use std::io::Write;
    match path {
        None => {
            let mut stdout = std::io::stdout().lock();
            stdout
                .write_all(text.as_bytes())
                .and_then(|_| stdout.flush())?;
        }
        Some(path) => {
            let name = path
                .file_name()
                .ok_or_else(|| format!("{}: not a file name", path.display()))?;
            let mut tmp_name = std::ffi::OsString::from(".");
            tmp_name.push(name);
            tmp_name.push(".tmp");
            let tmp = path.with_file_name(tmp_name);
            std::fs::write(&tmp, text)
                .map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
            std::fs::rename(&tmp, path).map_err(|e| {
                let _ = std::fs::remove_file(&tmp);
                format!("cannot write {}: {e}", path.display())
            })?;
        }
    }
    Ok(())
}

fn inspect(o: &Options) -> Result<(), Failure> {
    let model = o.model()?;
    let c = model.config();
    println!("preset            {}", c.preset);
    println!(
        "cues              {}",
        c.cues
            .iter()
            .map(|c| c.name())
            .collect::<Vec<_>>()
            .join(",")
    );
    println!(
        "frames            {} observed + {} predicted",
        c.t_obs, c.t_pred
    );
    println!(
        "width             d_model {} · heads {} · feed-forward {}",
        c.d_model, c.num_heads, c.dim_feedforward
    );
    println!(
        "layers            CMT {} · ST {}",
        c.num_layers_local, c.num_layers_global
    );
    println!("cmt tokens/agent  {}", c.seq_len());
    println!("max agents        {}", c.person_rows);
    println!("cue scale         {}", c.cue_scale);
    println!("parameters        {}", model.parameters());
    println!(
        "storage           {} ({} tensors copied for alignment)",
        if model.is_mapped() {
            "memory-mapped"
        } else {
            "in memory"
        },
        model.copied_tensors()
    );
    println!("metadata:");
    for (k, v) in &c.raw {
        println!("  {k} = {v}");
    }
    println!("tensors:");
    for t in model.tensors() {
        println!("  {:<55} {:<5} {:?}", t.name, t.dtype, t.shape);
    }
    Ok(())
}

fn bench(o: &Options) -> Result<(), Failure> {
    let n = o
        .agents
        .ok_or_else(|| usage_error("bench needs --agents N"))?;
    let model = o.model()?;
    let c = model.config();
    let cues: Vec<Cue> = match &o.cues {
        None => c.cues.clone(),
        Some(list) => {
            let mut cues = Vec::new();
            for name in list.split(',').map(str::trim) {
                let cue = Cue::from_name(name)
                    .ok_or_else(|| usage_error(format!("unknown cue `{name}`")))?;
                if !c.has_cue(cue) {
                    return Err(format!(
                        "the model ({} preset) has no {} cue",
                        c.preset,
                        cue.name()
                    )
                    .into());
                }
                cues.push(cue);
            }
            cues
        }
    };
    let scene = synthetic_scene(c, n, &cues)?;
    let mut session = model.session(n)?;
    let mut future = vec![[0f32; 2]; c.t_pred];
    let warmup = (o.iters / 10).clamp(3, 50);
    for _ in 0..warmup {
        session.predict(&scene, &mut future)?;
    }
    let mut times = Vec::with_capacity(o.iters);
    for _ in 0..o.iters {
        let start = Instant::now();
        session.predict(&scene, &mut future)?;
        times.push(start.elapsed().as_secs_f64() * 1e6);
    }
    times.sort_by(f64::total_cmp);
    let pick = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
    let cue_names: Vec<&str> = cues.iter().map(|c| c.name()).collect();
    println!(
        "{} agents · cues {} · {} threads · {} iterations after {} warm-up",
        n,
        cue_names.join(","),
        o.threads,
        o.iters,
        warmup
    );
    println!(
        "min_us={:.1} mean_us={:.1} max_us={:.1}",
        times[0],
        times.iter().sum::<f64>() / times.len() as f64,
        times[times.len() - 1]
    );
    println!("median_us={:.1} p99_us={:.1}", pick(0.5), pick(0.99));
    Ok(())
}

/// N agents walking in parallel lines with every requested cue present.
fn synthetic_scene(c: &transmotion::Config, n: usize, cues: &[Cue]) -> transmotion::Result<Scene> {
    let mut scene = Scene::for_config(c);
    for a in 0..n {
        let agent = scene.add_agent(&format!("agent-{a}"));
        let (x0, y0) = (a as f64 * 0.7, (a % 5) as f64 * 1.1);
        for t in 0..c.t_obs {
            let (x, y) = (x0 + 0.4 * t as f64, y0 + 0.05 * t as f64);
            scene.set_position(agent, t, [x, y])?;
            for &cue in cues {
                match cue {
                    Cue::Trajectory => {}
                    Cue::Box3d => scene.set_box_3d(agent, t, [1.7, 0.6, 0.5, 0.1 * t as f64])?,
                    Cue::Box2d => {
                        scene.set_box_2d(agent, t, [300.0 + 10.0 * t as f64, 200.0, 60.0, 160.0])?
                    }
                    Cue::Pose3d | Cue::Pose2d => {
                        for j in 0..c.joints {
                            let v = [x + 0.01 * j as f64, y - 0.02 * j as f64, 0.08 * j as f64];
                            scene.set(cue, agent, t, j, &v[..cue.channels()])?;
                        }
                    }
                }
            }
        }
    }
    Ok(scene)
}
