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
//! - a prediction is finite or `Error::NonFiniteOutput`, never NaN or Inf.
//!
//! Only `transmotion` and `serde_json` are used, so the test crate can include it.

use serde_json::{Map, Value};
use std::path::Path;
use transmotion::{json, Config, Cue, Error, LoadMode, Model, Scene};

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
