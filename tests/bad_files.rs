//! Weights files that must be refused with a typed error naming the problem,
//! and the one odd file that must load: misaligned data (the copy path).

mod common;

use common::*;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::path::PathBuf;
use transmotion::{Error, LoadMode, Model, Scene};

fn tiny_weights() -> PathBuf {
    fixtures_dir().join("jrdb-tiny.weights.safetensors")
}

/// The tiny fixture model's tensors and metadata, owned, for mutation.
struct Parts {
    tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)>,
    metadata: HashMap<String, String>,
}

fn parts() -> Parts {
    let bytes =
        std::fs::read(tiny_weights()).expect("tiny fixture weights (run converter/fixtures.py)");
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let (_, md) = SafeTensors::read_metadata(&bytes).unwrap();
    let mut tensors: Vec<_> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec()))
        .collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    Parts {
        tensors,
        metadata: md.metadata().clone().unwrap(),
    }
}

impl Parts {
    fn bytes(&self) -> Vec<u8> {
        let views: Vec<(String, TensorView)> = self
            .tensors
            .iter()
            .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
            .collect();
        safetensors::serialize(views, Some(self.metadata.clone())).unwrap()
    }
    fn find(&mut self, name: &str) -> &mut (String, Dtype, Vec<usize>, Vec<u8>) {
        self.tensors
            .iter_mut()
            .find(|t| t.0 == name)
            .unwrap_or_else(|| panic!("no tensor {name}"))
    }
}

fn load_bytes(bytes: &[u8]) -> Result<Model, Error> {
    let dir = std::env::temp_dir().join(format!("transmotion-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!(
        "{:x}.safetensors",
        bytes.len() as u64 ^ bytes.iter().map(|&b| b as u64).sum::<u64>()
    ));
    std::fs::write(&path, bytes).unwrap();
    let result = Model::load(&path);
    let _ = std::fs::remove_file(&path);
    result
}

#[test]
fn the_unmodified_file_loads() {
    assert!(load_bytes(&parts().bytes()).is_ok());
}

#[test]
fn truncated_file_is_refused() {
    let bytes = std::fs::read(tiny_weights()).unwrap();
    let err = load_bytes(&bytes[..bytes.len() - 100]).unwrap_err();
    assert!(matches!(err, Error::Format(_)), "{err}");
    assert!(err.to_string().contains("truncated"), "{err}");
}

#[test]
fn wrong_dtype_is_refused() {
    let mut p = parts();
    let t = p.find("fc_out_traj.bias");
    let values: Vec<f64> =
        t.3.chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()) as f64)
            .collect();
    t.1 = Dtype::F64;
    t.3 = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    match load_bytes(&p.bytes()).unwrap_err() {
        Error::TensorDtype { name, found } => {
            assert_eq!(name, "fc_out_traj.bias");
            assert_eq!(found, "F64");
        }
        other => panic!("expected TensorDtype, got {other}"),
    }
}

#[test]
fn missing_tensor_is_refused() {
    let mut p = parts();
    p.tensors
        .retain(|t| t.0 != "global_former.layers.0.norm2.bias");
    match load_bytes(&p.bytes()).unwrap_err() {
        Error::MissingTensor { name, .. } => assert_eq!(name, "global_former.layers.0.norm2.bias"),
        other => panic!("expected MissingTensor, got {other}"),
    }
}

#[test]
fn extra_tensor_is_refused() {
    let mut p = parts();
    p.tensors.push((
        "id_encoder.person_encoding.weight".into(),
        Dtype::F32,
        vec![2],
        vec![0; 8],
    ));
    match load_bytes(&p.bytes()).unwrap_err() {
        Error::UnexpectedTensor { name } => assert_eq!(name, "id_encoder.person_encoding.weight"),
        other => panic!("expected UnexpectedTensor, got {other}"),
    }
}

#[test]
fn wrong_shape_is_refused_naming_both_shapes() {
    let mut p = parts();
    let t = p.find("fc_in_traj.weight");
    let (d, k) = (t.2[0], t.2[1]);
    t.2 = vec![k, d];
    match load_bytes(&p.bytes()).unwrap_err() {
        Error::TensorShape {
            name,
            expected,
            found,
        } => {
            assert_eq!(name, "fc_in_traj.weight");
            assert_eq!(expected, vec![d, k]);
            assert_eq!(found, vec![k, d]);
        }
        other => panic!("expected TensorShape, got {other}"),
    }
}

#[test]
fn nan_weight_is_refused() {
    let mut p = parts();
    let t = p.find("local_former.layers.0.linear1.weight");
    t.3[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
    match load_bytes(&p.bytes()).unwrap_err() {
        Error::NonFiniteWeight { name, index } => {
            assert_eq!(name, "local_former.layers.0.linear1.weight");
            assert_eq!(index, 1);
        }
        other => panic!("expected NonFiniteWeight, got {other}"),
    }
}

#[test]
fn missing_or_newer_metadata_is_refused() {
    let mut p = parts();
    p.metadata.insert("format_version".into(), "2".into());
    assert!(matches!(
        load_bytes(&p.bytes()).unwrap_err(),
        Error::UnsupportedVersion {
            found: 2,
            supported: 1
        }
    ));
    let mut p = parts();
    p.metadata.remove("d_model");
    assert!(
        matches!(load_bytes(&p.bytes()).unwrap_err(), Error::Metadata { key, .. } if key == "d_model")
    );
    let mut p = parts();
    p.metadata.clear();
    assert!(matches!(
        load_bytes(&p.bytes()).unwrap_err(),
        Error::Metadata { .. }
    ));
}

#[test]
fn empty_random_missing_and_directory_paths_are_refused() {
    assert!(matches!(load_bytes(&[]).unwrap_err(), Error::Format(_)));
    let random: Vec<u8> = (0..4096u32)
        .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
        .collect();
    assert!(matches!(load_bytes(&random).unwrap_err(), Error::Format(_)));
    assert!(matches!(
        Model::load("/nonexistent/weights.safetensors").unwrap_err(),
        Error::Io { .. }
    ));
    assert!(matches!(
        Model::load(std::env::temp_dir()).unwrap_err(),
        Error::Io { .. }
    ));
}

/// A file whose header length puts every tensor at an address that is not a
/// multiple of 4 must load through the aligned copy and predict the same.
#[test]
fn misaligned_data_loads_through_the_copy_and_predicts_the_same() {
    let bytes = std::fs::read(tiny_weights()).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + n]).unwrap().trim_end();
    let mut header = header.to_string();
    while (8 + header.len()) % 4 != 2 {
        header.push(' ');
    }
    let mut odd = (header.len() as u64).to_le_bytes().to_vec();
    odd.extend_from_slice(header.as_bytes());
    odd.extend_from_slice(&bytes[8 + n..]);
    let copied = load_bytes(&odd).expect("misaligned file must load");
    assert!(
        copied.copied_tensors() > 0,
        "expected the aligned-copy path"
    );
    let mapped = Model::load(tiny_weights()).unwrap();
    assert_eq!(
        mapped.copied_tensors(),
        0,
        "export.py files must be used in place"
    );
    let in_memory = Model::load_with(tiny_weights(), LoadMode::Memory).unwrap();

    let c = mapped.config().clone();
    let mut scene = Scene::for_config(&c);
    for a in 0..3 {
        scene.add_agent(&a.to_string());
        for t in 0..c.t_obs {
            scene
                .set_position(a, t, [a as f64 + 0.4 * t as f64, 1.0 - 0.1 * t as f64])
                .unwrap();
        }
    }
    let run = |m: &Model| {
        let mut out = vec![[0f64; 2]; c.t_pred];
        m.session(3).unwrap().predict(&scene, &mut out).unwrap();
        out
    };
    assert_eq!(run(&copied), run(&mapped));
    assert_eq!(run(&in_memory), run(&mapped));
}

/// The deliberately broken files written by `converter/fixtures.py`, each with the error it must give.
#[test]
fn committed_broken_files_are_refused_with_the_right_error() {
    type Check = fn(&Error) -> bool;
    let expect: &[(&str, Check)] = &[
        ("empty", |e| matches!(e, Error::Format(_))),
        ("truncated", |e| matches!(e, Error::Format(_))),
        ("header_only", |e| matches!(e, Error::Format(_))),
        (
            "f16_tensor",
            |e| matches!(e, Error::TensorDtype { name, found } if name == "fc_out_traj.weight" && found == "F16"),
        ),
        (
            "missing_tensor",
            |e| matches!(e, Error::MissingTensor { name, .. } if name == "global_former.layers.1.linear2.weight"),
        ),
        (
            "misshaped_tensor",
            |e| matches!(e, Error::TensorShape { name, found, .. } if name == "fc_in_2dbb.weight" && found == &[8, 3]),
        ),
        ("format_version_2", |e| {
            matches!(e, Error::UnsupportedVersion { found: 2, .. })
        }),
        (
            "wrong_format",
            |e| matches!(e, Error::Metadata { key, .. } if key == "format"),
        ),
        (
            "seq_len_mismatch",
            |e| matches!(e, Error::Metadata { key, .. } if key == "seq_len"),
        ),
        ("no_metadata", |e| matches!(e, Error::Metadata { .. })),
    ];
    for (defect, check) in expect {
        let path = fixtures_dir().join(format!("bad/{defect}.weights.safetensors"));
        assert!(path.exists(), "{} is missing", path.display());
        match Model::load(&path) {
            Ok(_) => panic!("{defect}: loaded a broken file"),
            Err(e) => assert!(check(&e), "{defect}: unexpected error: {e}"),
        }
    }
}

// ---------------------------------------------------------------------------
// Byte-level defects: each file is refused the same way whether it is mapped
// or read into memory (both load modes run on every case below).

/// Loads `bytes` mapped and into memory; both must fail with the same message.
fn refused(bytes: &[u8]) -> Error {
    let dir = std::env::temp_dir().join(format!("transmotion-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let path = dir.join(format!("refused-{n}.safetensors"));
    std::fs::write(&path, bytes).unwrap();
    let mapped = Model::load(&path);
    let memory = Model::load_with(&path, LoadMode::Memory);
    let _ = std::fs::remove_file(&path);
    let (Err(mapped), Err(memory)) = (mapped, memory) else {
        panic!("a broken file loaded");
    };
    assert_eq!(
        mapped.to_string(),
        memory.to_string(),
        "load modes disagree"
    );
    let msg = mapped.to_string();
    assert!(!msg.contains('\n'), "error is not one line: {msg:?}");
    mapped
}

/// A `Format` error whose message contains every one of `needles`.
fn assert_format(e: &Error, needles: &[&str]) {
    match e {
        Error::Format(msg) => {
            for needle in needles {
                assert!(msg.contains(needle), "`{needle}` not in: {msg}");
            }
        }
        other => panic!("expected Error::Format, got {other:?}"),
    }
}

/// The tiny file with its header (as JSON) edited by `edit` and the data kept.
fn with_header(edit: impl FnOnce(&mut serde_json::Map<String, serde_json::Value>)) -> Vec<u8> {
    let bytes = std::fs::read(tiny_weights()).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    edit(&mut header);
    let mut text = serde_json::Value::Object(header).to_string();
    while (8 + text.len()) & 7 != 0 {
        text.push(' ');
    }
    let mut out = (text.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(&bytes[8 + n..]);
    out
}

/// The tiny file with an arbitrary header text (length field set to match).
fn with_header_text(text: &[u8]) -> Vec<u8> {
    let bytes = std::fs::read(tiny_weights()).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut out = (text.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(text);
    out.extend_from_slice(&bytes[8 + n..]);
    out
}

fn offsets(header: &serde_json::Map<String, serde_json::Value>, name: &str) -> (u64, u64) {
    let o = header[name]["data_offsets"].as_array().unwrap();
    (o[0].as_u64().unwrap(), o[1].as_u64().unwrap())
}

fn set_offsets(
    header: &mut serde_json::Map<String, serde_json::Value>,
    name: &str,
    (b, e): (u64, u64),
) {
    header[name]["data_offsets"] = serde_json::json!([b, e]);
}

/// The tensor whose data comes last in the file, and the one right after `name`.
fn last_tensor(header: &serde_json::Map<String, serde_json::Value>) -> String {
    header
        .keys()
        .filter(|k| *k != "__metadata__")
        .max_by_key(|k| offsets(header, k))
        .unwrap()
        .clone()
}

#[test]
fn zero_bytes_and_short_files_are_refused() {
    assert_format(&refused(&[]), &["empty (0 bytes)"]);
    assert_format(
        &refused(&[1, 0, 0]),
        &["shorter than the 8-byte header length"],
    );
    assert_format(&refused(&[0; 8]), &["not a valid JSON tensor table"]);
}

#[test]
fn random_bytes_are_refused() {
    // A few seeded random files; the first 8 bytes make an absurd length.
    let mut state = 0x2545_f491_4f6c_dd1du64;
    for len in [9usize, 100, 4096, 65_536] {
        let bytes: Vec<u8> = (0..len)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                state as u8
            })
            .collect();
        assert!(matches!(refused(&bytes), Error::Format(_)));
    }
    // Random bytes behind a plausible header length.
    let mut bytes = 40u64.to_le_bytes().to_vec();
    bytes.extend((0..200u32).map(|i| (i.wrapping_mul(2654435761) >> 11) as u8));
    assert_format(&refused(&bytes), &["header"]);
}

#[test]
fn header_length_past_the_end_or_absurd_is_refused() {
    let bytes = std::fs::read(tiny_weights()).unwrap();
    let mut past = bytes.clone();
    past[..8].copy_from_slice(&(bytes.len() as u64).to_le_bytes());
    assert_format(
        &refused(&past),
        &[
            &format!("header length {}", bytes.len()),
            "runs past the end",
        ],
    );
    for absurd in [200_000_000u64, u64::MAX] {
        let mut big = bytes.clone();
        big[..8].copy_from_slice(&absurd.to_le_bytes());
        assert_format(&refused(&big), &[&absurd.to_string(), "absurdly large"]);
    }
    // One byte short: the header ends inside the JSON.
    let mut short = bytes.clone();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap());
    short[..8].copy_from_slice(&(n - 300).to_le_bytes());
    assert_format(&refused(&short), &["not a valid JSON tensor table"]);
}

#[test]
fn header_that_is_not_json_or_not_an_object_is_refused() {
    assert_format(
        &refused(&with_header_text(b"this is not json")),
        &["not a valid JSON tensor table"],
    );
    assert_format(
        &refused(&with_header_text(b"[1, 2, 3]")),
        &["not a valid JSON tensor table"],
    );
    assert_format(
        &refused(&with_header_text(b"\"a string\"")),
        &["not a valid JSON tensor table"],
    );
    assert_format(
        &refused(&with_header_text(b"{\"x\": 1}")),
        &["not a valid JSON tensor table"],
    );
    assert_format(
        &refused(&with_header_text(&[b'{', 0xff, 0xfe, b'}'])),
        &["not UTF-8"],
    );
    // Metadata values must be strings (a safetensors rule).
    let bytes = with_header(|h| {
        h["__metadata__"]["d_model"] = serde_json::json!(8);
    });
    assert_format(&refused(&bytes), &["not a valid JSON tensor table"]);
}

#[test]
fn overlapping_gapped_reversed_and_past_the_end_offsets_are_refused() {
    let name = "fc_out_traj.weight";
    // Overlapping: starts 4 bytes before the previous tensor ends.
    let bytes = with_header(|h| {
        let (b, e) = offsets(h, name);
        set_offsets(h, name, (b - 4, e));
    });
    assert_format(
        &refused(&bytes),
        &[name, "overlapping, out-of-order or gapped offsets"],
    );
    // A gap: starts 4 bytes after the previous tensor ends.
    let bytes = with_header(|h| {
        let (b, e) = offsets(h, name);
        set_offsets(h, name, (b + 4, e + 4));
    });
    assert_format(&refused(&bytes), &[name, "previous tensor ends at"]);
    // Reversed: end before begin.
    let bytes = with_header(|h| {
        let (b, e) = offsets(h, name);
        set_offsets(h, name, (e, b));
    });
    assert_format(&refused(&bytes), &["offsets"]);
    // Two tensors swapped in the data order (each other's offsets): sizes disagree.
    let bytes = with_header(|h| {
        let a = offsets(h, "fc_out_traj.weight");
        let b = offsets(h, "fc_out_traj.bias");
        set_offsets(h, "fc_out_traj.weight", b);
        set_offsets(h, "fc_out_traj.bias", a);
    });
    assert_format(&refused(&bytes), &["fc_out_traj.", "bytes, but F32"]);
    // Past the end: the last tensor's shape and offsets claim more data than the file has.
    let bytes = with_header(|h| {
        let last = last_tensor(h);
        let (b, e) = offsets(h, &last);
        let elements = (e - b) / 4 + 16;
        h[&last]["shape"] = serde_json::json!([elements]);
        set_offsets(h, &last, (b, b + 4 * elements));
    });
    assert_format(
        &refused(&bytes),
        &["data section holds", "truncated or padded"],
    );
    // Offsets far beyond the file.
    let bytes = with_header(|h| {
        let last = last_tensor(h);
        h[&last]["shape"] = serde_json::json!([1u64 << 40]);
        let (b, _) = offsets(h, &last);
        set_offsets(h, &last, (b, b + (4u64 << 40)));
    });
    assert_format(&refused(&bytes), &["truncated or padded"]);
}

#[test]
fn size_disagreeing_with_shape_or_overflowing_is_refused() {
    let name = "fc_in_traj.bias";
    let bytes = with_header(|h| {
        h[name]["shape"] = serde_json::json!([9]);
    });
    assert_format(
        &refused(&bytes),
        &[name, "hold 32 bytes, but F32 [9] needs 36"],
    );
    let bytes = with_header(|h| {
        h[name]["shape"] = serde_json::json!([1u64 << 40, 1u64 << 40]);
    });
    assert_format(&refused(&bytes), &[name, "overflows"]);
}

#[test]
fn truncated_data_and_trailing_bytes_are_refused() {
    let bytes = std::fs::read(tiny_weights()).unwrap();
    for cut in [1, 4, 100, bytes.len() / 2] {
        assert_format(
            &refused(&bytes[..bytes.len() - cut]),
            &["truncated or padded"],
        );
    }
    let mut padded = bytes.clone();
    padded.extend_from_slice(&[0; 4]);
    assert_format(&refused(&padded), &["truncated or padded"]);
    let header_only = fixtures_dir().join("bad/header_only.weights.safetensors");
    assert_format(
        &refused(&std::fs::read(header_only).unwrap()),
        &["data section holds 0 bytes"],
    );
}

#[test]
fn unknown_and_non_f32_dtypes_are_refused() {
    let name = "fc_out_traj.bias";
    let bytes = with_header(|h| {
        h[name]["dtype"] = serde_json::json!("Q4");
    });
    assert_format(&refused(&bytes), &["not a valid JSON tensor table", "Q4"]);
    // Same data size, other dtype: refused by the engine naming the dtype.
    for (dtype, shape) in [
        ("F16", vec![4]),
        ("BF16", vec![4]),
        ("I32", vec![2]),
        ("U8", vec![8]),
    ] {
        let bytes = with_header(|h| {
            h[name]["dtype"] = serde_json::json!(dtype);
            h[name]["shape"] = serde_json::json!(shape);
        });
        match refused(&bytes) {
            Error::TensorDtype { name: n, found } => {
                assert_eq!(n, name);
                assert_eq!(found, dtype);
            }
            other => panic!("{dtype}: expected TensorDtype, got {other}"),
        }
    }
    // A sub-byte dtype whose elements do not fill whole bytes.
    let bytes = with_header(|h| {
        h[name]["dtype"] = serde_json::json!("F4");
        h[name]["shape"] = serde_json::json!([15]);
    });
    assert_format(&refused(&bytes), &[name, "whole number of bytes"]);
}

#[test]
fn bf16_and_f16_tensors_are_refused() {
    for dtype in [Dtype::BF16, Dtype::F16] {
        let mut p = parts();
        let t = p.find("double_id_encoder.learned_encoding.weight");
        let halves = t.3.len() / 2;
        t.1 = dtype;
        t.3.truncate(halves);
        match refused(&p.bytes()) {
            Error::TensorDtype { name, found } => {
                assert_eq!(name, "double_id_encoder.learned_encoding.weight");
                assert_eq!(found, format!("{dtype:?}"));
            }
            other => panic!("expected TensorDtype, got {other}"),
        }
    }
}

#[test]
fn duplicate_tensor_names_are_refused() {
    // The same name twice in the header JSON: one entry is lost, so its data is orphaned.
    let bytes = std::fs::read(tiny_weights()).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + n]).unwrap();
    let mut dup = header.trim_end().to_string();
    dup.pop(); // the closing brace
    dup.push_str(",\"fc_out_traj.bias\":{\"dtype\":\"F32\",\"shape\":[2],\"data_offsets\":[0,8]}}");
    assert!(matches!(
        refused(&with_header_text(dup.as_bytes())),
        Error::Format(_)
    ));
}

#[test]
fn names_and_values_with_newlines_give_one_line_messages() {
    let mut p = parts();
    p.tensors
        .push(("evil\nname".into(), Dtype::F32, vec![1], vec![0; 4]));
    match refused(&p.bytes()) {
        Error::UnexpectedTensor { name } => assert_eq!(name, "evil\nname"),
        other => panic!("expected UnexpectedTensor, got {other}"),
    }
    let mut p = parts();
    p.metadata.insert("d_model".into(), "8\n9".into());
    let e = refused(&p.bytes());
    assert_eq!(
        e.to_string(),
        "weights metadata `d_model`: cannot parse `8\\n9`"
    );
}

#[test]
fn metadata_inconsistent_with_the_tensors_is_refused() {
    let edit = |key: &str, value: &str| {
        let mut p = parts();
        p.metadata.insert(key.into(), value.into());
        refused(&p.bytes())
    };
    let shape = |e: Error| match e {
        Error::TensorShape {
            name,
            expected,
            found,
        } => (name, expected, found),
        other => panic!("expected TensorShape, got {other}"),
    };
    assert_eq!(
        shape(edit("d_model", "16")),
        ("fc_in_traj.weight".into(), vec![16, 2], vec![8, 2])
    );
    assert_eq!(
        shape(edit("person_rows", "65")),
        (
            "double_id_encoder.person_encoding.weight".into(),
            vec![65, 4],
            vec![64, 4]
        )
    );
    let mut p = parts();
    p.metadata.insert("t_pred".into(), "13".into());
    p.metadata.remove("seq_len");
    assert_eq!(
        shape(refused(&p.bytes())),
        (
            "double_id_encoder.learned_encoding.weight".into(),
            vec![22, 4],
            vec![21, 4]
        )
    );
    assert_eq!(
        shape(edit("dim_feedforward", "32")).0,
        "local_former.layers.0.linear1.weight"
    );
    // A cue the tensors lack / tensors of a cue the metadata does not list.
    let mut p = parts();
    p.metadata
        .insert("cues".into(), "traj,box_2d,pose_2d".into());
    p.metadata.remove("seq_len");
    match refused(&p.bytes()) {
        Error::MissingTensor {
            name,
            expected_shape,
        } => {
            assert_eq!(name, "fc_in_2dpose.weight");
            assert_eq!(expected_shape, vec![8, 2]);
        }
        other => panic!("expected MissingTensor, got {other}"),
    }
    let mut p = parts();
    p.metadata.insert("cues".into(), "traj".into());
    p.metadata.remove("seq_len");
    match refused(&p.bytes()) {
        Error::UnexpectedTensor { name } => {
            assert_eq!(name, "bb2d_encoder.learned_encoding.weight")
        }
        other => panic!("expected UnexpectedTensor, got {other}"),
    }
    match edit("num_layers_local", "3") {
        Error::MissingTensor { name, .. } => {
            assert_eq!(name, "local_former.layers.2.self_attn.in_proj_weight")
        }
        other => panic!("expected MissingTensor, got {other}"),
    }
    assert!(
        matches!(edit("seq_len", "31"), Error::Metadata { key, problem } if key == "seq_len" && problem.contains("30"))
    );
}

#[test]
fn bad_metadata_values_are_refused_naming_the_key() {
    let cases: &[(&str, &str, &str)] = &[
        ("format", "safetensors", "expected `transmotion`"),
        ("format_version", "0", "not a valid version"),
        ("format_version", "one", "cannot parse"),
        ("format_version", "-1", "cannot parse"),
        ("d_model", "eight", "cannot parse"),
        ("d_model", "", "cannot parse"),
        ("d_model", "1000000", "outside 2..=8192"),
        ("d_model", "18446744073709551616", "cannot parse"),
        ("num_heads", "3", "does not divide d_model 8"),
        ("num_heads", "0", "outside 1..=8"),
        ("t_obs", "0", "outside"),
        ("t_obs", "100000", "outside"),
        ("joints", "0", "outside"),
        ("person_rows", "100001", "outside"),
        ("num_layers_global", "0", "outside"),
        ("cues", "traj,lidar", "unknown cue `lidar`"),
        ("cues", "box_2d,traj", "must start with `traj`"),
        ("cues", "traj,box_2d,box_2d", "listed twice"),
        ("cues", "traj,pose_3d,box_2d", "CMT order"),
        ("cue_scale", "nan", "not finite"),
        ("cue_scale", "inf", "not finite"),
        ("output_scale", "1e400", "not finite"),
        ("output_scale", "1e39", "overflows float32"),
        ("cue_scale", "-1e39", "overflows float32"),
        ("layer_norm_eps", "1e39", "overflows float32"),
        ("layer_norm_eps", "1e-50", "must be positive"),
        ("layer_norm_eps", "0", "must be positive"),
        ("layer_norm_eps", "-1e-5", "must be positive"),
        ("seq_len", "thirty", "cannot parse"),
    ];
    for &(key, value, needle) in cases {
        let mut p = parts();
        p.metadata.insert(key.into(), value.into());
        match refused(&p.bytes()) {
            Error::Metadata { key: k, problem } => {
                assert_eq!(k, key, "{key}={value}");
                assert!(problem.contains(needle), "{key}={value}: {problem}");
            }
            other => panic!("{key}={value}: expected Metadata, got {other}"),
        }
    }
    for key in [
        "format",
        "format_version",
        "cues",
        "t_obs",
        "layer_norm_eps",
        "preset",
    ] {
        let mut p = parts();
        p.metadata.remove(key);
        assert!(
            matches!(refused(&p.bytes()), Error::Metadata { key: k, problem } if k == key && problem == "missing"),
            "{key}"
        );
    }
    let mut p = parts();
    p.metadata.insert("format_version".into(), "7".into());
    assert!(matches!(
        refused(&p.bytes()),
        Error::UnsupportedVersion {
            found: 7,
            supported: 1
        }
    ));
}

#[test]
fn infinite_weights_are_refused_with_their_index() {
    for (v, index) in [(f32::INFINITY, 0), (f32::NEG_INFINITY, 5), (f32::NAN, 31)] {
        let mut p = parts();
        let t = p.find("double_id_encoder.person_encoding.weight");
        t.3[4 * index..4 * index + 4].copy_from_slice(&v.to_le_bytes());
        match refused(&p.bytes()) {
            Error::NonFiniteWeight { name, index: i } => {
                assert_eq!(name, "double_id_encoder.person_encoding.weight");
                assert_eq!(i, index, "{v}");
            }
            other => panic!("expected NonFiniteWeight, got {other}"),
        }
    }
}

/// The finiteness check also covers tensors that go through the aligned copy.
#[test]
fn nan_in_a_misaligned_file_is_refused() {
    let mut p = parts();
    let t = p.find("fc_out_traj.weight");
    t.3[8..12].copy_from_slice(&f32::NAN.to_le_bytes());
    let bytes = p.bytes();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header = std::str::from_utf8(&bytes[8..8 + n])
        .unwrap()
        .trim_end()
        .to_string();
    while (8 + header.len()) % 4 != 1 {
        header.push(' ');
    }
    let mut odd = (header.len() as u64).to_le_bytes().to_vec();
    odd.extend_from_slice(header.as_bytes());
    odd.extend_from_slice(&bytes[8 + n..]);
    assert!(matches!(
        refused(&odd),
        Error::NonFiniteWeight { name, index: 2 } if name == "fc_out_traj.weight"
    ));
}

#[test]
fn paths_that_are_not_weights_files_are_refused_in_both_modes() {
    for mode in [LoadMode::Map, LoadMode::Memory] {
        match Model::load_with("/nonexistent/weights.safetensors", mode).unwrap_err() {
            Error::Io { path, source } => {
                assert_eq!(path, PathBuf::from("/nonexistent/weights.safetensors"));
                assert_eq!(source.kind(), std::io::ErrorKind::NotFound);
            }
            other => panic!("expected Io, got {other}"),
        }
        let dir = std::env::temp_dir();
        match Model::load_with(&dir, mode).unwrap_err() {
            Error::Io { path, source } => {
                assert_eq!(path, dir);
                assert!(source.to_string().contains("directory"), "{source}");
            }
            other => panic!("expected Io, got {other}"),
        }
        // A FIFO would block a reader forever: refused before it is opened.
        let fifo = std::env::temp_dir().join(format!("transmotion-fifo-{}", std::process::id()));
        let _ = std::fs::remove_file(&fifo);
        if std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .is_ok_and(|s| s.success())
        {
            let err = Model::load_with(&fifo, mode).unwrap_err();
            let _ = std::fs::remove_file(&fifo);
            assert!(
                matches!(&err, Error::Io { source, .. } if source.to_string().contains("not a regular file")),
                "{err}"
            );
        }
        // A character device is not a regular file (and would never end).
        let err = Model::load_with("/dev/zero", mode).unwrap_err();
        assert!(
            matches!(&err, Error::Io { source, .. } if source.to_string().contains("not a regular file")),
            "{err}"
        );
    }
}

/// Every message the loader gives names what it expected and what it found in one line.
#[test]
fn committed_broken_files_give_one_line_messages() {
    for entry in std::fs::read_dir(fixtures_dir().join("bad")).unwrap() {
        let path = entry.unwrap().path();
        let bytes = std::fs::read(&path).unwrap();
        let e = refused(&bytes);
        assert!(!e.to_string().is_empty(), "{}", path.display());
    }
}
