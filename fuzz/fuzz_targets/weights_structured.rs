//! A valid tiny weights file (jrdb-tiny) with header fields and data mutated
//! as the fuzzer's bytes choose (dtype, shape, offsets, metadata, names,
//! special values, alignment, length). See fuzz/src/lib.rs.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;
use transmotion_fuzz::RawFile;

static BASE: OnceLock<RawFile> = OnceLock::new();

fuzz_target!(|data: &[u8]| {
    let base = BASE.get_or_init(|| {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/fixtures/jrdb-tiny.weights.safetensors"
        );
        RawFile::parse(&std::fs::read(path).expect("tiny fixture"))
    });
    let dir = if std::path::Path::new("/dev/shm").is_dir() {
        std::path::PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    let scratch = dir.join(format!(
        "transmotion-fuzz-s-{}.safetensors",
        std::process::id()
    ));
    transmotion_fuzz::weights_structured(&scratch, base, data);
});
