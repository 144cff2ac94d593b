//! Typed errors. Every failure the library can meet on input it did not create
//! (a weights file, a scene) is one of these, never a panic. Each message says
//! what was expected and what was found, so the CLI can print it as one line.

use std::fmt;
use std::path::PathBuf;

/// Anything that can go wrong while loading weights, building a scene or predicting.
#[derive(Debug)]
pub enum Error {
    /// The weights file could not be opened, mapped or read.
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The file is not a valid safetensors file (header, offsets, sizes).
    Format(String),
    /// A `__metadata__` entry is missing, unparsable or inconsistent.
    Metadata { key: String, problem: String },
    /// The file was written by a newer converter than this engine understands.
    UnsupportedVersion { found: u32, supported: u32 },
    /// An expected tensor is not in the file.
    MissingTensor {
        name: String,
        expected_shape: Vec<usize>,
    },
    /// The file holds a tensor the model does not use.
    UnexpectedTensor { name: String },
    /// A tensor has the wrong shape.
    TensorShape {
        name: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    /// A tensor is not float32.
    TensorDtype { name: String, found: String },
    /// A weight is NaN or infinite.
    NonFiniteWeight { name: String, index: usize },
    /// The scene is malformed; `path` points into the scene (e.g. `agents[2].pose_3d[4][7]`).
    Scene { path: String, problem: String },
    /// The scene has more agents than the session (or the model's person table) allows.
    TooManyAgents {
        agents: usize,
        max: usize,
        limit: &'static str,
    },
    /// An argument given to the API is out of range (agent index, output length).
    InvalidArgument(String),
    /// The forward pass produced a NaN or infinite value (inputs of absurd magnitude).
    NonFiniteOutput { agent: usize },
    /// The tracker refused a frame or a request (it is unchanged).
    Tracker(crate::tracker::TrackerError),
    /// A kernel plan file is malformed or was written for another CPU or
    /// model (`line` 1-based; 0 for the file as a whole).
    Plan { line: usize, problem: String },
}

impl Error {
    pub(crate) fn scene(path: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Scene {
            path: path.into(),
            problem: problem.into(),
        }
    }
    pub(crate) fn metadata(key: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Metadata {
            key: key.into(),
            problem: problem.into(),
        }
    }
}

/// Always one line: names and values copied from a file or a scene (a JSON
/// key, a tensor name, a metadata value, a path) may hold newlines or other
/// control characters, which are written escaped (`\n`, `\u{1b}`).
impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use fmt::Write;
        let mut one_line = OneLine(f);
        write!(one_line, "{}", Message(self))
    }
}

/// Escapes control characters on their way to the inner formatter.
struct OneLine<'a, 'b>(&'a mut fmt::Formatter<'b>);

impl fmt::Write for OneLine<'_, '_> {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for c in s.chars() {
            if c.is_control() {
                write!(self.0, "{}", c.escape_default())?;
            } else {
                self.0.write_char(c)?;
            }
        }
        Ok(())
    }
}

/// The message as written, before escaping.
struct Message<'a>(&'a Error);

impl fmt::Display for Message<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Error::Io { path, source } => write!(f, "cannot read {}: {source}", path.display()),
            Error::Format(msg) => write!(f, "not a valid safetensors weights file: {msg}"),
            Error::Metadata { key, problem } => write!(f, "weights metadata `{key}`: {problem}"),
            Error::UnsupportedVersion { found, supported } => write!(
                f,
                "weights file format version {found} is newer than this engine supports ({supported}); upgrade transmotion"
            ),
            Error::MissingTensor { name, expected_shape } => {
                write!(f, "tensor `{name}` is missing (expected shape {expected_shape:?})")
            }
            Error::UnexpectedTensor { name } => {
                write!(f, "tensor `{name}` is not part of this model (unexpected extra tensor)")
            }
            Error::TensorShape { name, expected, found } => {
                write!(f, "tensor `{name}` has shape {found:?}, expected {expected:?}")
            }
            Error::TensorDtype { name, found } => {
                write!(f, "tensor `{name}` has dtype {found}, expected F32")
            }
            Error::NonFiniteWeight { name, index } => {
                write!(f, "tensor `{name}` holds a NaN or infinite value at flat index {index}")
            }
            Error::Scene { path, problem } => {
                if path.is_empty() {
                    write!(f, "invalid scene: {problem}")
                } else {
                    write!(f, "invalid scene: {path}: {problem}")
                }
            }
            Error::TooManyAgents { agents, max, limit } => {
                write!(f, "scene has {agents} agents, more than the {max} {limit} allows")
            }
            Error::InvalidArgument(msg) => write!(f, "invalid argument: {msg}"),
            Error::NonFiniteOutput { agent } => write!(
                f,
                "prediction for agent {agent} is not finite (inputs of absurd magnitude?)"
            ),
            Error::Tracker(e) => write!(f, "tracker: {e}"),
            Error::Plan { line: 0, problem } => write!(f, "kernel plan: {problem}"),
            Error::Plan { line, problem } => write!(f, "kernel plan, line {line}: {problem}"),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io { source, .. } => Some(source),
            Error::Tracker(e) => Some(e),
            _ => None,
        }
    }
}

pub type Result<T> = std::result::Result<T, Error>;
