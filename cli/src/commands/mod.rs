//! The `transmotion` command line (interfaces.md): one file per subcommand; this
//! one parses options and turns failures into one stderr line.
//! Any error is one line on stderr and a non-zero exit; output files are
//! written whole (to a temporary file renamed into place) or not at all.

mod bench;
mod eval;
mod inspect;
mod planning;
mod plot;
mod predict;
mod stream;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use transmotion::Model;

const USAGE: &str = "usage:
  transmotion predict [--weights FILE] --input SCENE.json|SCENES.jsonl [--output FILE] [--all] [--threads N]
  transmotion inspect [--weights FILE]
  transmotion bench   [--weights FILE] --agents N [--threads N] [--iters K] [--cues LIST]
  transmotion eval    [--weights FILE] --data DIR|FILE.txt [--baseline cv] [--threads N] [--neighbours K] [--radius M]
  transmotion plot    [--weights FILE] --input SCENE.json [--truth FUTURE.json] [--output scene.svg] [--all] [--attention]
  transmotion stream  [--weights FILE] --input TRACKS.txt|FRAMES.jsonl [--output FILE] [--neighbours K] [--radius M] [--threads N]
predict --attention FILE also writes the primary's attention maps (every agent's with --all) as JSON.
Without --weights, $TRANSMOTION_WEIGHTS or the shipped weights/default.safetensors is used.";

/// An error for the user: the message, and whether to append the usage.
pub(crate) struct Failure {
    pub message: String,
    pub usage: bool,
}

impl<E: std::fmt::Display> From<E> for Failure {
    fn from(e: E) -> Self {
        Failure {
            message: e.to_string(),
            usage: false,
        }
    }
}

pub(crate) fn usage_error(message: impl Into<String>) -> Failure {
    Failure {
        message: message.into(),
        usage: true,
    }
}

pub fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("predict") => Options::parse(&args[1..]).and_then(|o| predict::run(&o)),
        Some("inspect") => Options::parse(&args[1..]).and_then(|o| inspect::run(&o)),
        Some("bench") => Options::parse(&args[1..]).and_then(|o| bench::run(&o)),
        Some("eval") => eval::parse(&args[1..]).and_then(|(o, caps)| eval::run(&o, caps)),
        Some("stream") => stream::parse(&args[1..]).and_then(|(o, caps)| stream::run(&o, caps)),
        Some("plot") => plot::parse(&args[1..]).and_then(|(o, attention)| plot::run(&o, attention)),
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
            // One line whatever the message holds (a path may contain a newline).
            let message = f.message.replace('\n', "\\n").replace('\r', "\\r");
            if f.usage {
                eprintln!("transmotion: error: {message} (see `transmotion --help`)");
                ExitCode::from(2)
            } else {
                eprintln!("transmotion: error: {message}");
                ExitCode::FAILURE
            }
        }
    }
}

#[derive(Default)]
pub(crate) struct Options {
    pub weights: Option<PathBuf>,
    pub input: Option<PathBuf>,
    pub output: Option<PathBuf>,
    pub all: bool,
    pub threads: usize,
    pub agents: Option<usize>,
    pub iters: usize,
    pub cues: Option<String>,
    pub attention: Option<PathBuf>,
    pub truth: Option<PathBuf>,
    pub data: Option<PathBuf>,
    pub baseline: Option<String>,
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
                "--attention" => o.attention = Some(value("--attention")?.into()),
                "--truth" => o.truth = Some(value("--truth")?.into()),
                "--data" => o.data = Some(value("--data")?.into()),
                "--baseline" => o.baseline = Some(value("--baseline")?),
                other => return Err(usage_error(format!("unknown option `{other}`"))),
            }
        }
        if o.threads > transmotion::MAX_THREADS {
            return Err(usage_error(format!(
                "--threads {} is more than {}",
                o.threads,
                transmotion::MAX_THREADS
            )));
        }
        Ok(o)
    }

    pub(crate) fn model(&self) -> Result<Model, Failure> {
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

/// Writes `text` to `path` atomically (temp file + rename), or to stdout;
/// a `path` that is not a regular file (a device, a FIFO) is written in place.
pub(crate) fn write_output(path: Option<&Path>, text: &str) -> Result<(), Failure> {
    use std::io::Write;
    match path {
        None => {
            let mut stdout = std::io::stdout().lock();
            stdout
                .write_all(text.as_bytes())
                .and_then(|_| stdout.flush())?;
        }
        Some(path) if std::fs::metadata(path).is_ok_and(|m| !m.is_file() && !m.is_dir()) => {
            // A device, FIFO or socket (`--output /dev/null`, a pipe): written
            // in place; renaming a temporary file over it would replace it.
            std::fs::OpenOptions::new()
                .write(true)
                .open(path)
                .and_then(|mut f| f.write_all(text.as_bytes()).and_then(|_| f.flush()))
                .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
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
