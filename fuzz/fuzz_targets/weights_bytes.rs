//! Raw bytes as a weights file (mapped and in memory). See fuzz/src/lib.rs.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    transmotion_fuzz::weights_bytes(&transmotion_fuzz_scratch(), data);
});

/// One tmpfs file per fuzzing process (no `Model::from_bytes` exists yet).
fn transmotion_fuzz_scratch() -> std::path::PathBuf {
    let dir = if std::path::Path::new("/dev/shm").is_dir() {
        std::path::PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    dir.join(format!(
        "transmotion-fuzz-{}.safetensors",
        std::process::id()
    ))
}
