//! The kernel path a process runs, and the `TRANSMOTION_KERNELS` override
//! that lets `.ci/run` put the AVX2 and portable paths through the golden
//! and thread tests on a machine whose best path is AVX-512.

use transmotion_kernels::{Path, PATH_ENV};

#[test]
fn the_requested_path_runs_when_the_cpu_has_it() {
    let name = transmotion_kernels::kernel_path();
    let requested = std::env::var(PATH_ENV).ok();
    println!("kernel path {name} ({PATH_ENV}={requested:?})");
    let path = |n: &str| match n {
        "avx512" => Some(Path::Avx512),
        "avx2" => Some(Path::Avx2Fma),
        "portable" => Some(Path::Faer),
        _ => None,
    };
    let running = path(name).expect("kernel_path names a path");
    assert!(running.is_supported());
    match requested.as_deref().and_then(path) {
        Some(want) if want.is_supported() => assert_eq!(running, want),
        // Nothing (or nothing this CPU can run) requested: the fastest supported path.
        _ => assert_eq!(
            Some(running),
            Path::ALL.into_iter().find(|p| p.is_supported())
        ),
    }
}
