//! The bodies of the fuzz targets. `fuzz_targets/*.rs` call them from
//! libFuzzer; `tests/fuzz_corpus.rs` (in `cargo test`) includes this file and
//! replays the committed corpus (`fuzz/corpus/<target>/`) through exactly the
//! same functions, so the corpus keeps being checked where cargo-fuzz is not
//! installed.
//!
//! Every function returns normally for every input. A finding is a panic, an
//! abort (out-of-memory, stack overflow), a sanitizer report, or a failed
//! `assert!` of the invariants below:
//! - an error's message is one non-empty line (the CLI prints it as one line);
//! - the memory-mapped and the in-memory load of the same bytes agree;
//! - a prediction is finite or `Error::NonFiniteOutput`, never NaN or Inf;
//! - a tracker call that is refused changes nothing, and every scene a
//!   tracker fills is finite (`tracker_calls`, `stream_frames`: see them).
//!
//! Only `transmotion`, `transmotion_cli` (stream's frame parser) and
//! `serde_json` are used, so the test crate can include it.

use serde_json::{Map, Value};
use std::path::Path;
use transmotion::tracker::{MAX_TIME_STEPS, TIME_TOLERANCE};
use transmotion::{
    json, Config, Cue, Error, LoadMode, Model, Neighbours, Observation, Scene, Tracker,
    TrackerCapacity, TrackerError,
};
use transmotion_cli::frames::Track;

/// Every error must be one clear line.
pub fn check_error(e: &Error) {
    let msg = e.to_string();
    assert!(!msg.trim().is_empty(), "empty error message: {e:?}");
    assert!(!msg.contains('\n'), "multi-line error message: {msg:?}");
}

/// A prediction result must be finite, or the typed non-finite error.
fn check_prediction(result: transmotion::Result<()>, out: &[[f64; 2]]) {
    match result {
        Ok(()) => assert!(
            out.iter().flatten().all(|v| v.is_finite()),
            "non-finite prediction returned as Ok: {out:?}"
        ),
        Err(e) => check_error(&e),
    }
}

/// Target `weights_bytes`: `bytes` as a weights file, written to `scratch`
/// (a tmpfs path when fuzzing) and loaded both mapped and into memory.
pub fn weights_bytes(scratch: &Path, bytes: &[u8]) {
    std::fs::write(scratch, bytes).expect("cannot write the fuzz scratch file");
    let mapped = Model::load(scratch);
    let memory = Model::load_with(scratch, LoadMode::Memory);
    match (&mapped, &memory) {
        (Ok(a), Ok(b)) => {
            assert_eq!(a.config(), b.config());
            assert_eq!(a.tensors().len(), b.tensors().len());
            let full = exercise(a);
            // The in-memory model once, against the mapped one's primary rows.
            let c = b.config();
            let n = c.person_rows.min(3);
            let mut out = vec![[0f64; 2]; c.t_pred];
            let r = b
                .session(n)
                .map(|mut s| s.predict(&synthetic_scene(c, n), &mut out));
            if let (Ok(Ok(())), false) = (&r, full.is_empty()) {
                let bits: Vec<u64> = out.iter().flatten().map(|v| v.to_bits()).collect();
                assert_eq!(
                    bits[..],
                    full[..bits.len()],
                    "mapped and in-memory models differ"
                );
            }
        }
        (Err(a), Err(b)) => {
            check_error(a);
            assert_eq!(a.to_string(), b.to_string(), "load modes disagree");
        }
        (a, b) => panic!(
            "load modes disagree: map {:?}, memory {:?}",
            a.as_ref().err(),
            b.as_ref().err()
        ),
    }
}

/// Predicts a small synthetic scene that gives every cue of `model`; returns
/// the predictions (bits) so two models can be compared.
pub fn exercise(model: &Model) -> Vec<u64> {
    let c = model.config();
    let n = c.person_rows.min(3);
    let scene = synthetic_scene(c, n);
    let mut session = match model.session(n) {
        Ok(s) => s,
        Err(e) => {
            check_error(&e);
            return Vec::new();
        }
    };
    let mut out = vec![[0f64; 2]; n * c.t_pred];
    let r = session.predict(&scene, &mut out[..c.t_pred]);
    check_prediction(r, &out[..c.t_pred]);
    let r = session.predict_all(&scene, &mut out);
    let ok = r.is_ok();
    check_prediction(r, &out);
    if ok {
        out.iter().flatten().map(|v| v.to_bits()).collect()
    } else {
        Vec::new()
    }
}

/// `n` walking agents with every cue `c` has, the last agent's first frame missing.
pub fn synthetic_scene(c: &Config, n: usize) -> Scene {
    let mut scene = Scene::for_config(c);
    for a in 0..n {
        scene.add_agent(&format!("p{a}"));
        for t in 0..c.t_obs {
            if a + 1 == n && t == 0 && n > 1 {
                continue;
            }
            let (x, y) = (a as f64 * 0.7 + 0.4 * t as f64, 1.0 - 0.2 * a as f64);
            scene.set_position(a, t, [x, y]).unwrap();
            for &cue in &c.cues {
                let joints = if cue.is_pose() { c.joints } else { 1 };
                for j in 0..joints {
                    let v = [x + j as f64 * 0.05, y, 1.5, 0.3];
                    if cue != Cue::Trajectory {
                        scene.set(cue, a, t, j, &v[..cue.channels()]).unwrap();
                    }
                }
            }
        }
    }
    scene
}

/// Target `scene_bytes`: `bytes` as scene JSON for each of `models`; each
/// scene that parses is predicted (primary, and every agent for small scenes).
pub fn scene_bytes(models: &[Model], bytes: &[u8]) {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return;
    };
    for model in models {
        let c = model.config();
        let mut scene = Scene::for_config(c);
        if let Err(e) = json::parse_scene(text, c, &mut scene) {
            check_error(&e);
            assert!(
                matches!(e, Error::Scene { .. } | Error::TooManyAgents { .. }),
                "parse_scene gave a non-scene error: {e}"
            );
            continue;
        }
        let n = scene.agents();
        assert!(n >= 1 && n <= c.person_rows && scene.primary() < n);
        assert!(scene.has_last_position(scene.primary()));
        let mut session = model.session(n).expect("a parsed scene fits a session");
        let mut out = vec![[0f64; 2]; n * c.t_pred];
        let r = session.predict(&scene, &mut out[..c.t_pred]);
        check_prediction(r, &out[..c.t_pred]);
        if n <= 4 {
            let r = session.predict_all(&scene, &mut out);
            check_prediction(r, &out);
        }
        // A scene that parsed once parses again into the reused scene identically.
        let mut again = Scene::for_config(c);
        json::parse_scene(text, c, &mut again).unwrap();
        json::parse_scene(text, c, &mut again).unwrap();
        assert_eq!(again.agents(), n);
    }
}

/// One tensor of a weights file under construction.
#[derive(Clone, Debug)]
pub struct RawTensor {
    pub name: String,
    pub dtype: String,
    pub shape: Vec<u64>,
    pub data: Vec<u8>,
    /// Written instead of the computed `data_offsets` when set.
    pub offsets: Option<(u64, u64)>,
}

/// A safetensors file built field by field, so that any field can be made
/// wrong on its own (offsets, dtype, shape, duplicate names, header length).
#[derive(Clone, Debug)]
pub struct RawFile {
    pub metadata: Option<Map<String, Value>>,
    pub tensors: Vec<RawTensor>,
    /// Extra spaces after the header JSON (0 keeps the data 8-byte aligned).
    pub pad: usize,
    /// Bytes appended after the data.
    pub trailing: Vec<u8>,
    /// Bytes cut from the end of the file.
    pub truncate: usize,
    /// Written instead of the true header length when set.
    pub header_len: Option<HeaderLen>,
}

/// A wrong header length.
#[derive(Clone, Copy, Debug)]
pub enum HeaderLen {
    Exact(u64),
    /// Added (wrapping) to the true length.
    Delta(i64),
}

impl RawFile {
    /// Splits a valid safetensors file into its parts (tensors in offset order).
    pub fn parse(bytes: &[u8]) -> RawFile {
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header: Map<String, Value> = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
        let data = &bytes[8 + n..];
        let mut metadata = None;
        let mut tensors: Vec<(u64, RawTensor)> = Vec::new();
        for (name, v) in header {
            if name == "__metadata__" {
                metadata = v.as_object().cloned();
                continue;
            }
            let o = v["data_offsets"].as_array().unwrap();
            let (b, e) = (o[0].as_u64().unwrap(), o[1].as_u64().unwrap());
            tensors.push((
                b,
                RawTensor {
                    name,
                    dtype: v["dtype"].as_str().unwrap().to_string(),
                    shape: v["shape"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|d| d.as_u64().unwrap())
                        .collect(),
                    data: data[b as usize..e as usize].to_vec(),
                    offsets: None,
                },
            ));
        }
        // The file's data order, so an unmodified file round-trips.
        tensors.sort_by_key(|t| t.0);
        RawFile {
            metadata,
            tensors: tensors.into_iter().map(|t| t.1).collect(),
            pad: 0,
            trailing: Vec::new(),
            truncate: 0,
            header_len: None,
        }
    }

    /// The file's bytes. Offsets are the running positions of the tensors'
    /// data unless overridden; the header is padded to keep the data 8-byte
    /// aligned, then by `pad` more spaces.
    pub fn bytes(&self) -> Vec<u8> {
        let mut header = String::from("{");
        let mut first = true;
        let mut sep = |h: &mut String| {
            if !first {
                h.push(',');
            }
            first = false;
        };
        if let Some(md) = &self.metadata {
            sep(&mut header);
            header.push_str("\"__metadata__\":");
            header.push_str(&Value::Object(md.clone()).to_string());
        }
        let mut pos = 0u64;
        for t in &self.tensors {
            let computed = (pos, pos + t.data.len() as u64);
            pos = computed.1;
            let (b, e) = t.offsets.unwrap_or(computed);
            sep(&mut header);
            header.push_str(&Value::String(t.name.clone()).to_string());
            header.push_str(":{\"dtype\":");
            header.push_str(&Value::String(t.dtype.clone()).to_string());
            header.push_str(",\"shape\":");
            header.push_str(&Value::from(t.shape.clone()).to_string());
            header.push_str(&format!(",\"data_offsets\":[{b},{e}]}}"));
        }
        header.push('}');
        while (8 + header.len()) & 7 != 0 {
            header.push(' ');
        }
        header.extend(std::iter::repeat_n(' ', self.pad));
        let true_len = header.len() as u64;
        let len = match self.header_len {
            None => true_len,
            Some(HeaderLen::Exact(n)) => n,
            Some(HeaderLen::Delta(d)) => true_len.wrapping_add_signed(d),
        };
        let mut out = len.to_le_bytes().to_vec();
        out.extend_from_slice(header.as_bytes());
        for t in &self.tensors {
            out.extend_from_slice(&t.data);
        }
        out.extend_from_slice(&self.trailing);
        out.truncate(out.len().saturating_sub(self.truncate));
        out
    }
}

/// Reads the fuzzer's bytes as small numbers; runs dry as zeros' absence.
struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn byte(&mut self) -> Option<u8> {
        let (&b, rest) = self.0.split_first()?;
        self.0 = rest;
        Some(b)
    }
    fn index(&mut self, len: usize) -> Option<usize> {
        if len == 0 {
            return None;
        }
        let hi = self.byte()? as usize;
        let lo = self.byte()? as usize;
        Some(((hi << 8) | lo) % len)
    }
    fn pick<'t, T>(&mut self, items: &'t [T]) -> Option<&'t T> {
        Some(&items[self.index(items.len())?])
    }
    fn string(&mut self) -> Option<String> {
        let n = self.byte()? as usize % 12;
        let mut s = String::new();
        for _ in 0..n {
            s.push(char::from(self.byte()? % 95 + 32));
        }
        Some(s)
    }
}

const DTYPES: &[&str] = &[
    "F32", "F16", "BF16", "F64", "I32", "I64", "U8", "I8", "BOOL", "F8_E4M3", "F8_E5M2", "F4",
    "F6_E2M3", "C64", "U32", "Q4", "", "f32",
];

const NUMBERS: &[u64] = &[
    0,
    1,
    2,
    3,
    4,
    7,
    8,
    9,
    16,
    21,
    22,
    24,
    30,
    64,
    65,
    255,
    1000,
    4096,
    65_536,
    100_000,
    100_001,
    1 << 31,
    u32::MAX as u64,
    1 << 32,
    1 << 40,
    u64::MAX / 2,
    u64::MAX,
];

const META_KEYS: &[&str] = &[
    "format",
    "format_version",
    "preset",
    "cues",
    "t_obs",
    "t_pred",
    "d_model",
    "num_heads",
    "dim_feedforward",
    "num_layers_local",
    "num_layers_global",
    "joints",
    "person_rows",
    "seq_len",
    "cue_scale",
    "output_scale",
    "layer_norm_eps",
    "embedding_max_norm",
    "source",
];

const META_VALUES: &[&str] = &[
    "0",
    "1",
    "2",
    "3",
    "4",
    "8",
    "9",
    "12",
    "16",
    "30",
    "31",
    "64",
    "65",
    "-1",
    "1000",
    "100001",
    "8192",
    "8193",
    "1e9",
    "18446744073709551616",
    "4294967297",
    "nan",
    "inf",
    "-inf",
    "1e-05",
    "0.0",
    "-1e-05",
    "1e39",
    "0.25",
    "",
    " 8 ",
    "traj",
    "traj,box_2d",
    "traj,box_2d,box_2d",
    "box_2d,traj",
    "traj,pose_3d",
    "traj,box_3d,box_2d,pose_3d,pose_2d",
    "traj,,box_2d",
    "transmotion",
    "jrdb",
    "jta",
];

const SPECIAL_F32: &[f32] = &[
    f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    f32::MAX,
    -f32::MAX,
    1e30,
    -1e30,
    f32::MIN_POSITIVE,
    1e-45,
    0.0,
    -0.0,
];

fn element_bits(dtype: &str) -> Option<u64> {
    Some(match dtype {
        "F64" | "I64" | "C64" => 64,
        "F32" | "I32" | "U32" => 32,
        "F16" | "BF16" => 16,
        "U8" | "I8" | "BOOL" | "F8_E4M3" | "F8_E5M2" => 8,
        "F6_E2M3" => 6,
        "F4" => 4,
        _ => return None,
    })
}

/// Resizes `t.data` to what its dtype and shape need, if that is small.
fn fit_data(t: &mut RawTensor) {
    let Some(bits) = element_bits(&t.dtype) else {
        return;
    };
    let elements = t.shape.iter().try_fold(1u64, |a, &d| a.checked_mul(d));
    let Some(bytes) = elements
        .and_then(|e| e.checked_mul(bits))
        .map(|b| b.div_ceil(8))
    else {
        return;
    };
    if bytes <= 1 << 20 {
        t.data.resize(bytes as usize, 0);
    }
}

/// Applies the mutations the fuzzer's bytes describe to `file`.
pub fn mutate(file: &mut RawFile, ops: &[u8]) {
    let mut r = Reader(ops);
    let mut steps = 0;
    while let Some(op) = r.byte() {
        steps += 1;
        if steps > 64 {
            break;
        }
        let n = file.tensors.len();
        let applied = (|| -> Option<()> {
            match op % 14 {
                0 => {
                    let t = &mut file.tensors[r.index(n)?];
                    t.dtype = r.pick(DTYPES)?.to_string();
                    if r.byte()? & 1 == 0 {
                        fit_data(t);
                    }
                }
                1 => {
                    let t = &mut file.tensors[r.index(n)?];
                    let v = *r.pick(NUMBERS)?;
                    match r.byte()? % 4 {
                        0 => t.shape.push(v),
                        1 => {
                            t.shape.pop();
                        }
                        _ if t.shape.is_empty() => t.shape.push(v),
                        _ => {
                            let k = r.index(t.shape.len())?;
                            t.shape[k] = v;
                        }
                    }
                    if r.byte()? & 1 == 0 {
                        fit_data(t);
                    }
                }
                2 => {
                    let i = r.index(n)?;
                    let start: u64 = file.tensors[..i].iter().map(|t| t.data.len() as u64).sum();
                    let end = start + file.tensors[i].data.len() as u64;
                    let pick = |r: &mut Reader, base: u64| -> Option<u64> {
                        Some(match r.byte()? % 3 {
                            0 => *r.pick(NUMBERS)?,
                            1 => base.wrapping_add(r.byte()? as u64 % 9),
                            _ => base.wrapping_sub(r.byte()? as u64 % 9),
                        })
                    };
                    let b = pick(&mut r, start)?;
                    let e = pick(&mut r, end)?;
                    file.tensors[i].offsets = Some((b, e));
                }
                3 => {
                    let md = file.metadata.get_or_insert_with(Map::new);
                    let key = match r.byte()? % 8 {
                        0 => r.string()?,
                        _ => r.pick(META_KEYS)?.to_string(),
                    };
                    let value = match r.byte()? % 8 {
                        0 => Value::String(r.string()?),
                        1 => Value::from(*r.pick(NUMBERS)?), // not a string: invalid safetensors
                        _ => Value::String(r.pick(META_VALUES)?.to_string()),
                    };
                    md.insert(key, value);
                }
                4 => {
                    let md = file.metadata.as_mut()?;
                    let key = r.pick(META_KEYS)?;
                    md.remove(*key);
                }
                5 => file.metadata = None,
                6 => {
                    file.tensors.remove(r.index(n)?);
                }
                7 => {
                    let name = match r.byte()? % 3 {
                        0 => r.string()?,
                        1 => "id_encoder.person_encoding.weight".to_string(),
                        _ => file.tensors[r.index(n)?].name.clone(), // a duplicate name
                    };
                    let len = r.byte()? as u64 % 17;
                    file.tensors.push(RawTensor {
                        name,
                        dtype: "F32".into(),
                        shape: vec![len],
                        data: vec![0; 4 * len as usize],
                        offsets: None,
                    });
                }
                8 => {
                    let i = r.index(n)?;
                    let j = r.index(n)?;
                    file.tensors[i].name = file.tensors[j].name.clone();
                }
                9 => {
                    let t = &mut file.tensors[r.index(n)?];
                    let v = *r.pick(SPECIAL_F32)?;
                    let k = r.index(t.data.len() / 4)?;
                    t.data[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
                }
                10 => file.pad = r.byte()? as usize % 16,
                11 => file
                    .trailing
                    .extend(std::iter::repeat_n(0, r.byte()? as usize % 9)),
                12 => file.truncate = r.byte()? as usize % 64,
                _ => {
                    file.header_len = Some(match r.byte()? % 2 {
                        0 => HeaderLen::Exact(*r.pick(NUMBERS)?),
                        _ => HeaderLen::Delta(r.byte()? as i8 as i64),
                    });
                }
            }
            Some(())
        })();
        if applied.is_none() {
            break;
        }
    }
}

/// Target `weights_structured`: a valid weights file (`base`) with the header
/// fields and data the fuzzer's bytes choose mutated, then loaded as in
/// [`weights_bytes`].
pub fn weights_structured(scratch: &Path, base: &RawFile, ops: &[u8]) {
    let mut file = base.clone();
    mutate(&mut file, ops);
    weights_bytes(scratch, &file.bytes());
}

// ------------------------------------------------------------- the tracker

/// A predicted point, whichever float type `Session::predict` writes.
pub trait Point: Copy + Default + std::fmt::Debug {
    fn finite(&self) -> bool;
}
impl Point for [f32; 2] {
    fn finite(&self) -> bool {
        self.iter().all(|v| v.is_finite())
    }
}
impl Point for [f64; 2] {
    fn finite(&self) -> bool {
        self.iter().all(|v| v.is_finite())
    }
}

/// Appends everything `scene` holds to `out` (agent count, ids, the primary,
/// each cue's given flag, and per point whether present and its value
/// bits), asserting every present value is finite and fits float32.
pub fn scene_bits(scene: &Scene, out: &mut Vec<u64>) {
    out.push(scene.agents() as u64);
    out.push(scene.primary() as u64);
    for cue in Cue::VISUAL {
        out.push(scene.given_cues().any(|c| c == cue) as u64);
    }
    for a in 0..scene.agents() {
        out.extend(scene.id(a).bytes().map(u64::from));
        out.push(u64::MAX);
        for cue in Cue::ALL {
            let joints = if cue.is_pose() { scene.joints() } else { 1 };
            for k in 0..scene.t_obs() {
                for j in 0..joints {
                    match scene.get(cue, a, k, j) {
                        None => out.push(0),
                        Some(v) => {
                            out.push(1);
                            for &x in v {
                                assert!(
                                    x.is_finite() && x.abs() <= f32::MAX as f64,
                                    "scene value {x} of agent {a} {cue:?} frame {k} joint {j}"
                                );
                                out.push(x.to_bits());
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Everything a tracker shows: its time, tracks, frame tracks and (`scenes`)
/// for each track the scene it fills with every neighbour and with the
/// nearest two.
pub fn tracker_state(tracker: &Tracker, scene: &mut Scene, scenes: bool) -> Vec<u64> {
    let mut out = vec![tracker.time().map_or(u64::MAX, f64::to_bits)];
    out.extend(tracker.tracks());
    out.push(u64::MAX);
    out.extend_from_slice(tracker.frame_tracks());
    out.push(u64::MAX);
    if !scenes {
        return out;
    }
    let near = Neighbours {
        nearest: Some(2),
        radius: Some(10.0),
    };
    for id in tracker.tracks().collect::<Vec<_>>() {
        for n in [Neighbours::ALL, near] {
            tracker
                .fill_scene_with(id, n, scene)
                .expect("a live track fills");
            scene_bits(scene, &mut out);
        }
    }
    out
}

/// The invariants of an accepted frame: the time, the frame's tracks, each
/// one a primary whose last observed position is the one just given.
fn check_accepted(tracker: &Tracker, t: f64, frame: &[Observation], scene: &mut Scene) {
    assert_eq!(tracker.time(), Some(t));
    let mut ids: Vec<u64> = frame.iter().map(|o| o.id).collect();
    ids.sort_unstable();
    assert_eq!(tracker.frame_tracks(), &ids[..]);
    let live: Vec<u64> = tracker.tracks().collect();
    assert!(
        live.windows(2).all(|w| w[0] < w[1]),
        "tracks not increasing"
    );
    assert!(live.len() <= tracker.capacity().tracks);
    assert!(ids.iter().all(|id| live.binary_search(id).is_ok()));
    for o in frame {
        tracker
            .fill_scene(o.id, scene)
            .expect("a frame track fills");
        assert_eq!(scene.id(0), o.id.to_string());
        assert!(scene.agents() <= live.len());
        let last = scene.get(Cue::Trajectory, 0, scene.t_obs() - 1, 0);
        assert_eq!(
            last.map(|v| [v[0].to_bits(), v[1].to_bits()]),
            Some([o.xy[0].to_bits(), o.xy[1].to_bits()]),
            "track {}: the last observed position is not the observation",
            o.id
        );
    }
}

/// Checks that the session takes `scene` with agent 0 as the primary and,
/// while `budget` lasts and the model is small (at most two cues: the jta
/// model's 435 tokens make a forward pass cost a whole fuzz run), predicts
/// it: finite values, or `NonFiniteOutput` (absurd but finite inputs).
fn predict_checked(session: &mut transmotion::Session, scene: &Scene, budget: &mut usize) {
    if let Err(e) = session.check_scene(scene, 0) {
        panic!("the session refuses a tracker's scene: {e}");
    }
    let c = session.model().config();
    if *budget == 0 || c.cues.len() > 2 {
        return;
    }
    *budget -= 1;
    let mut out = vec![Default::default(); c.t_pred];
    match session.predict(scene, &mut out) {
        Ok(()) => assert!(
            out.iter().all(Point::finite),
            "non-finite prediction: {out:?}"
        ),
        Err(e) => {
            check_error(&e);
            assert!(
                matches!(e, Error::NonFiniteOutput { .. }),
                "a tracker's scene refused: {e}"
            );
        }
    }
}

/// The same error (by `Debug`, which is exact for floats and NaN).
fn same(e: &TrackerError, expected: &TrackerError) {
    assert_eq!(format!("{e:?}"), format!("{expected:?}"));
}

/// A value: mostly ordinary, sometimes NaN, ±Inf, beyond float32, huge,
/// tiny or any bit pattern.
fn value(r: &mut Reader) -> Option<f64> {
    let b = r.byte()?;
    if b < 200 {
        let lo = r.byte()?;
        return Some((b as f64 - 100.0) / 8.0 + lo as f64 / 4096.0);
    }
    Some(match b % 12 {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => f64::NEG_INFINITY,
        3 => 1e39,
        4 => f32::MAX as f64,
        5 => -(f32::MAX as f64),
        6 => 1e30,
        7 => -0.0,
        8 => f64::MIN_POSITIVE / 2.0,
        9 => 3.5e38,
        10 => -1e20,
        _ => {
            let mut bits = 0u64;
            for _ in 0..8 {
                bits = bits << 8 | r.byte()? as u64;
            }
            f64::from_bits(bits)
        }
    })
}

/// A frame time relative to the tracker's latest: mostly a step forward of
/// dt/8 .. 4·dt, sometimes the same, backwards, non-finite or out of range.
fn frame_time(r: &mut Reader, last: Option<f64>, dt: f64) -> Option<f64> {
    let b = r.byte()?;
    let last = last.unwrap_or(0.0);
    Some(match b {
        0..=159 => last + (1 + b % 32) as f64 * dt / 8.0,
        160..=175 => last,
        176..=191 => last - (b - 175) as f64 * dt / 4.0,
        _ => match b % 10 {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => f64::NEG_INFINITY,
            3 => 1e11 * dt,
            4 => -1e11 * dt,
            5 => 1e11 * dt * (1.0 + 1e-12),
            6 => last + TIME_TOLERANCE * dt / 2.0,
            7 => last + 1e-300,
            8 => last + 100.0 * dt,
            _ => value(r)?,
        },
    })
}

fn values<const N: usize>(r: &mut Reader) -> Option<[f64; N]> {
    let mut v = [0.0; N];
    for x in &mut v {
        *x = value(r)?;
    }
    Some(v)
}

/// A pose of `joints` joints (sometimes one more or fewer): whole, empty,
/// joint by joint, or whole with one joint decoded.
fn pose<const N: usize>(r: &mut Reader, joints: usize) -> Option<Vec<Option<[f64; N]>>> {
    let b = r.byte()?;
    let n = match b >> 6 {
        0 if joints > 0 => joints - 1,
        1 => joints + 1,
        _ => joints,
    };
    let base = value(r)?;
    let plain = |j: usize| Some([base + j as f64 * 0.1; N]);
    Some(match b % 4 {
        0 => (0..n).map(plain).collect(),
        1 => vec![None; n],
        2 => {
            let mut p = Vec::with_capacity(n);
            for _ in 0..n {
                p.push(if r.byte()? < 64 {
                    None
                } else {
                    Some(values(r)?)
                });
            }
            p
        }
        _ => {
            let mut p: Vec<_> = (0..n).map(plain).collect();
            if n > 0 {
                let j = r.byte()? as usize % n;
                p[j] = Some(values(r)?);
            }
            p
        }
    })
}

/// One observation, owning its poses (stream's own type for a track of a frame).
fn given(r: &mut Reader, joints: usize) -> Option<Track> {
    let b = r.byte()?;
    let id = match b {
        0..=239 => (b % 10) as u64,
        240..=247 => u64::MAX - (b - 240) as u64,
        _ => {
            let mut id = 0u64;
            for _ in 0..8 {
                id = id << 8 | r.byte()? as u64;
            }
            id
        }
    };
    let xy = values(r)?;
    let cues = r.byte()?;
    Some(Track {
        id,
        xy,
        box_3d: if cues & 1 != 0 {
            Some(values(r)?)
        } else {
            None
        },
        box_2d: if cues & 2 != 0 {
            Some(values(r)?)
        } else {
            None
        },
        pose_3d: if cues & 4 != 0 {
            Some(pose(r, joints)?)
        } else {
            None
        },
        pose_2d: if cues & 8 != 0 {
            Some(pose(r, joints)?)
        } else {
            None
        },
    })
}

/// Target `tracker_calls`: the bytes as a tracker (one of `models`' configs,
/// 1..=6 tracks, a history of 1..=24) and a sequence of calls: `observe` with
/// times that may go backwards or be NaN/Inf/huge, duplicate ids, bad values,
/// more tracks than capacity, wrong poses; `fill_scene_with` with any id, any
/// `Neighbours` (NaN / negative / infinite radius), a scene of the wrong
/// shape; `clear`; predictions of the frame's scenes. Invariants: no panic;
/// an error is one line, the one the time rules predict, and leaves the
/// tracker (time, tracks, frame tracks, every scene it fills) as a twin
/// tracker fed only the accepted frames, and the scene, unchanged; an accepted frame is the latest with its tracks as primaries;
/// every filled value is finite; a frame track's scene predicts finite
/// values or `NonFiniteOutput`.
pub fn tracker_calls(models: &[Model], bytes: &[u8]) {
    let mut r = Reader(bytes);
    let Some(b) = r.byte() else { return };
    let model = &models[b as usize % models.len()];
    let c = model.config();
    let Some(b) = r.byte() else { return };
    let capacity = TrackerCapacity {
        tracks: 1 + (b % 6) as usize,
        history: 1 + (b / 6 % 24) as usize,
    };
    let mut tracker = Tracker::new(c, capacity).expect("a small tracker");
    // Takes only the frames `tracker` accepts: what `tracker` must equal.
    let mut twin = Tracker::new(c, capacity).expect("a small tracker");
    let mut scene = tracker.scene();
    let mut probe = tracker.scene();
    let mut wrong = Scene::new(c.t_obs + 1, c.joints);
    let mut session = model
        .session(capacity.tracks.min(c.person_rows))
        .expect("a small session");
    let limit = MAX_TIME_STEPS * c.dt;
    let mut budget = 4;
    let mut full_checks = 8usize;
    'calls: while let Some(op) = r.byte() {
        match op % 8 {
            0..=3 => {
                let Some(t) = frame_time(&mut r, tracker.time(), c.dt) else {
                    break 'calls;
                };
                let Some(n) = r.byte() else { break 'calls };
                let mut frame = Vec::new();
                for _ in 0..n % 10 {
                    let Some(g) = given(&mut r, c.joints) else {
                        break 'calls;
                    };
                    frame.push(g);
                }
                let obs: Vec<Observation> = frame.iter().map(Track::observation).collect();
                let last = tracker.time();
                match tracker.observe(t, &obs) {
                    Ok(()) => {
                        twin.observe(t, &obs)
                            .expect("the twin takes the same frame");
                        assert!(t.is_finite() && t.abs() <= limit && last.is_none_or(|l| t > l));
                        check_accepted(&tracker, t, &obs, &mut probe);
                    }
                    Err(e) => {
                        let message = e.to_string();
                        assert!(
                            !message.is_empty() && !message.contains('\n'),
                            "{message:?}"
                        );
                        if !t.is_finite() || t.abs() > limit {
                            same(&e, &TrackerError::BadTime { t, limit });
                        } else if let Some(last) = last.filter(|&l| t <= l) {
                            same(&e, &TrackerError::TimeNotIncreasing { t, last });
                        } else {
                            assert!(
                                matches!(
                                    e,
                                    TrackerError::BadValue { .. }
                                        | TrackerError::CueNotInModel { .. }
                                        | TrackerError::PoseJoints { .. }
                                        | TrackerError::DuplicateId { .. }
                                        | TrackerError::TooManyTracks { .. }
                                        | TrackerError::HistoryFull { .. }
                                ),
                                "observe: {e:?}"
                            );
                        }
                        // the twin never saw the bad frame
                        // (the scenes too for the first few errors: they
                        // cost most of a run; the end of the run compares all)
                        full_checks = full_checks.saturating_sub(1);
                        let scenes = full_checks > 0;
                        let unchanged = tracker_state(&twin, &mut probe, scenes);
                        let after = tracker_state(&tracker, &mut probe, scenes);
                        assert!(
                            unchanged == after,
                            "observe: {message}: the tracker changed"
                        );
                    }
                }
            }
            4 => {
                // one request, any id, any neighbours, maybe the wrong scene
                let (Some(b), Some(k), Some(which)) = (r.byte(), r.byte(), r.byte()) else {
                    break 'calls;
                };
                let live: Vec<u64> = tracker.tracks().collect();
                let id = match live.get(b as usize % 8) {
                    Some(&id) if b < 200 => id,
                    _ => b as u64 % 12,
                };
                let radius = match k % 8 {
                    0..=2 => None,
                    3 => Some(-1.0),
                    4 => Some(f64::NAN),
                    5 => Some(f64::INFINITY),
                    6 => Some(0.0),
                    _ => Some((k / 8) as f64 / 4.0),
                };
                let neighbours = Neighbours {
                    nearest: (which & 1 == 0).then_some((which >> 2) as usize % 5),
                    radius,
                };
                let target = if which & 2 == 0 {
                    &mut scene
                } else {
                    &mut wrong
                };
                let mut before = Vec::new();
                scene_bits(target, &mut before);
                let expected = if target.t_obs() != c.t_obs {
                    Some(TrackerError::SceneShape {
                        t_obs: c.t_obs + 1,
                        joints: c.joints,
                        expected_t_obs: c.t_obs,
                        expected_joints: c.joints,
                    })
                } else if let Some(radius) = radius.filter(|r| !(r.is_finite() && *r >= 0.0)) {
                    Some(TrackerError::BadRadius { radius })
                } else if !live.contains(&id) {
                    Some(TrackerError::UnknownTrack { id })
                } else {
                    None
                };
                match tracker.fill_scene_with(id, neighbours, target) {
                    Ok(()) => {
                        assert!(expected.is_none(), "filled, expected {expected:?}");
                        let mut bits = Vec::new();
                        scene_bits(target, &mut bits);
                        assert_eq!(target.id(0), id.to_string());
                        let cap = neighbours.nearest.map_or(live.len(), |k| k + 1);
                        assert!(target.agents() <= cap.min(live.len()));
                        let ids: Vec<u64> = (1..target.agents())
                            .map(|a| target.id(a).parse().unwrap())
                            .collect();
                        assert!(ids.windows(2).all(|w| w[0] < w[1]) && !ids.contains(&id));
                    }
                    Err(e) => {
                        same(&e, &expected.expect("an error where none was expected"));
                        let mut after = Vec::new();
                        scene_bits(target, &mut after);
                        assert!(before == after, "fill_scene_with: {e}: the scene changed");
                    }
                }
            }
            5 => {
                let Some(b) = r.byte() else { break 'calls };
                if b % 4 == 0 {
                    tracker.clear();
                    twin.clear();
                    assert_eq!(tracker.time(), None);
                    assert_eq!(tracker.tracks().count(), 0);
                    assert!(tracker.frame_tracks().is_empty());
                }
            }
            _ => {
                // every frame track's scene, predicted (as stream does)
                let ids = tracker.frame_tracks().to_vec();
                for id in ids {
                    tracker
                        .fill_scene(id, &mut scene)
                        .expect("a frame track fills");
                    assert!(scene.has_last_position(0));
                    predict_checked(&mut session, &scene, &mut budget);
                }
            }
        }
    }
    // Whatever was refused on the way, the tracker is the twin.
    assert!(
        tracker_state(&tracker, &mut probe, true) == tracker_state(&twin, &mut probe, true),
        "the tracker differs from its twin at the end"
    );
}

// ---------------------------------------------------------- stream frames

/// Target `stream_frames`: the bytes as a JSONL frame stream for each of
/// `models`, through `transmotion stream`'s own parser
/// (`transmotion_cli::frames::read_jsonl`) and, when it parses, through a
/// tracker sized as stream sizes it, every frame's tracks filled (capped at
/// the session as stream caps them) and predicted. Invariants: no panic; a
/// parse error names `FILE:LINE:` of an existing line; a parsed
/// stream has increasing times and ids indexing its name table; observe
/// refuses only what the parser cannot see (a time beyond the tracker's
/// range, more live tracks than 1024), never a full history; the scenes are
/// finite and predict finite values or `NonFiniteOutput`.
pub fn stream_frames(models: &[Model], bytes: &[u8]) {
    use transmotion_cli::frames::{history_needed, read_jsonl};
    let Ok(text) = std::str::from_utf8(bytes) else {
        return;
    };
    let path = Path::new("fuzz.jsonl");
    let lines = text.lines().count();
    for model in models {
        let c = model.config();
        let input = match read_jsonl(path, text, c) {
            Ok(input) => input,
            Err(message) => {
                // (No one-line check: a key is copied as it is, `\n` and
                // all; the CLI escapes `\n` and `\r` when it prints.)
                let rest = message
                    .strip_prefix("fuzz.jsonl:")
                    .unwrap_or_else(|| panic!("error without FILE: {message:?}"));
                let (line, what) = rest.split_once(": ").expect("FILE:LINE: message");
                let line: usize = line.parse().expect("a line number");
                assert!(
                    line >= 1 && line <= lines && !what.is_empty(),
                    "{message:?}"
                );
                continue;
            }
        };
        assert!(input.frames.windows(2).all(|w| w[0].t < w[1].t));
        let mut seen = vec![false; input.names.len()];
        for f in &input.frames {
            assert!(f.t.is_finite());
            for tr in &f.tracks {
                seen[tr.id as usize] = true;
            }
        }
        assert!(seen.iter().all(|&s| s), "a name no track uses");
        if input.frames.is_empty() {
            continue;
        }
        // stream's tracker, session and neighbour cap (commands/stream.rs)
        let capacity = TrackerCapacity {
            tracks: input.names.len().clamp(1, 1024),
            history: history_needed(&input.frames, c),
        };
        let mut tracker = Tracker::new(c, capacity).expect("stream's tracker");
        let mut scene = tracker.scene();
        let max_agents = capacity.tracks.min(c.person_rows).max(1);
        let mut session = model.session(max_agents).expect("stream's session");
        let neighbours = Neighbours {
            nearest: Some(max_agents - 1),
            radius: None,
        };
        let limit = MAX_TIME_STEPS * c.dt;
        let mut budget = 4;
        for f in &input.frames {
            let obs: Vec<Observation> = f.tracks.iter().map(Track::observation).collect();
            if let Err(e) = tracker.observe(f.t, &obs) {
                assert!(
                    matches!(e, TrackerError::BadTime { t, .. } if t.abs() > limit)
                        || matches!(e, TrackerError::TooManyTracks { .. }),
                    "stream's tracker refused line {}: {e:?}",
                    f.line
                );
                break;
            }
            for &id in tracker.frame_tracks() {
                tracker
                    .fill_scene_with(id, neighbours, &mut scene)
                    .expect("a frame track fills");
                let mut bits = Vec::new();
                scene_bits(&scene, &mut bits);
                assert!(scene.agents() <= max_agents && scene.has_last_position(0));
                predict_checked(&mut session, &scene, &mut budget);
            }
        }
    }
}
