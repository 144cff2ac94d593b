//! Bytes decoded into a sequence of tracker calls (observe, fill_scene_with,
//! clear, predictions) on the three tiny models' configs, with the
//! invariants checked after each. See fuzz/src/lib.rs.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;
use transmotion::Model;

static MODELS: OnceLock<Vec<Model>> = OnceLock::new();

fuzz_target!(|data: &[u8]| {
    let models = MODELS.get_or_init(|| {
        ["jrdb-tiny", "jta-tiny", "traj-tiny"]
            .iter()
            .map(|name| {
                let path = format!(
                    "{}/../tests/fixtures/{name}.weights.safetensors",
                    env!("CARGO_MANIFEST_DIR")
                );
                Model::load(&path).expect("tiny fixture")
            })
            .collect()
    });
    transmotion_fuzz::tracker_calls(models, data);
});
