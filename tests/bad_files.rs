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
        let mut out = vec![[0f32; 2]; c.t_pred];
        m.session(3).unwrap().predict(&scene, &mut out).unwrap();
        out
    };
    assert_eq!(run(&copied), run(&mapped));
    assert_eq!(run(&in_memory), run(&mapped));
}

/// The deliberately broken files written by `converter/fixtures.py`, each with the error it must give.
#[test]
fn committed_broken_files_are_refused_with_the_right_error() {
    let expect: &[(&str, fn(&Error) -> bool)] = &[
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
