//! Replays the committed fuzz corpus (`fuzz/corpus/<target>/`) and the inputs
//! of fixed findings (`fuzz/regressions/<target>/`) through the fuzz targets'
//! own bodies (`fuzz/src/lib.rs`), so `cargo test` keeps checking them where
//! cargo-fuzz is not installed. Each body asserts its invariants itself: no
//! panic, one-line errors, map and memory loads agreeing, no NaN output.

mod common;

#[path = "../fuzz/src/lib.rs"]
#[allow(dead_code)]
mod fuzz_paths;

use common::*;
use std::path::{Path, PathBuf};
use transmotion::Model;

/// The corpus files of `target`, sorted; `min` guards against an emptied folder.
fn inputs(target: &str, min: usize) -> Vec<(PathBuf, Vec<u8>)> {
    let mut files = Vec::new();
    for dir in ["corpus", "regressions"] {
        let dir = root().join("fuzz").join(dir).join(target);
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries {
            let path = e.unwrap().path();
            if path.is_file() {
                let bytes = std::fs::read(&path).unwrap();
                files.push((path, bytes));
            }
        }
    }
    files.sort();
    assert!(
        files.len() >= min,
        "{target}: only {} corpus files in fuzz/corpus/{target}",
        files.len()
    );
    files
}

/// Runs `f` on each input, naming the input that fails.
fn replay(target: &str, min: usize, mut f: impl FnMut(&[u8])) {
    for (path, bytes) in inputs(target, min) {
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(&bytes)));
        if let Err(e) = r {
            std::panic::resume_unwind(Box::new(format!(
                "fuzz input {} failed: {:?}",
                path.display(),
                e.downcast_ref::<String>()
                    .map(String::as_str)
                    .or_else(|| e.downcast_ref::<&str>().copied())
            )));
        }
    }
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("transmotion-fuzz-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn tiny(name: &str) -> PathBuf {
    fixtures_dir().join(format!("{name}.weights.safetensors"))
}

#[test]
fn weights_bytes_corpus() {
    let path = scratch("bytes.safetensors");
    replay("weights_bytes", 10, |bytes| {
        fuzz_paths::weights_bytes(&path, bytes)
    });
}

#[test]
fn weights_structured_corpus() {
    let base = fuzz_paths::RawFile::parse(&std::fs::read(tiny("jrdb-tiny")).unwrap());
    // The unmodified rebuild must be a loadable model identical to the fixture.
    let path = scratch("structured.safetensors");
    std::fs::write(&path, base.bytes()).unwrap();
    let rebuilt = Model::load(&path).unwrap();
    let fixture = Model::load(tiny("jrdb-tiny")).unwrap();
    assert_eq!(rebuilt.config(), fixture.config());
    assert_eq!(
        fuzz_paths::exercise(&rebuilt),
        fuzz_paths::exercise(&fixture)
    );
    replay("weights_structured", 10, |ops| {
        fuzz_paths::weights_structured(&path, &base, ops)
    });
}

#[test]
fn scene_bytes_corpus() {
    let models: Vec<Model> = ["jrdb-tiny", "jta-tiny", "traj-tiny"]
        .iter()
        .map(|n| Model::load(tiny(n)).unwrap())
        .collect();
    replay("scene_bytes", 10, |bytes| {
        fuzz_paths::scene_bytes(&models, bytes)
    });
}

fn tiny_models() -> Vec<Model> {
    ["jrdb-tiny", "jta-tiny", "traj-tiny"]
        .iter()
        .map(|n| Model::load(tiny(n)).unwrap())
        .collect()
}

#[test]
fn tracker_calls_corpus() {
    let models = tiny_models();
    replay("tracker_calls", 10, |bytes| {
        fuzz_paths::tracker_calls(&models, bytes)
    });
}

#[test]
fn stream_frames_corpus() {
    let models = tiny_models();
    replay("stream_frames", 10, |bytes| {
        fuzz_paths::stream_frames(&models, bytes)
    });
}

#[test]
fn the_fuzz_project_stays_outside_the_workspace() {
    // `cargo test` must not need cargo-fuzz or nightly: fuzz/ is its own workspace.
    let manifest = std::fs::read_to_string(Path::new(&root()).join("fuzz/Cargo.toml")).unwrap();
    assert!(
        manifest.contains("[workspace]"),
        "fuzz/Cargo.toml needs its own [workspace]"
    );
}
