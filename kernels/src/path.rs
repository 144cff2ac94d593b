//! The kernel paths and which one this process runs.
//!
//! A path is a family of implementations chosen together: the GEMM
//! micro-kernel, the softmax rows' exponential and the layer norm's build.
//! It is detected once (`is_x86_feature_detected!`, cached in an atomic) and
//! the [`PATH_ENV`] environment variable can ask for a slower one, so that
//! the other paths can be put through the whole engine's tests.

#[cfg(target_arch = "x86_64")]
use core::sync::atomic::{AtomicU8, Ordering};

/// One family of kernel implementations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Path {
    /// AVX-512F: the 6 × 64 / 8 × 32 micro-kernel, 16-lane softmax.
    Avx512,
    /// AVX2 + FMA: the 6 × 16 micro-kernel.
    Avx2Fma,
    /// faer's GEMM (`Par::Seq`) and plain Rust: the portable fallback, for
    /// machines without AVX2+FMA and every non-x86-64 target.
    Faer,
}

impl Path {
    /// Every path, fastest first.
    pub const ALL: [Path; 3] = [Path::Avx512, Path::Avx2Fma, Path::Faer];

    /// Whether this machine can run the path.
    pub fn is_supported(self) -> bool {
        match self {
            Path::Faer => true,
            #[cfg(target_arch = "x86_64")]
            Path::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            Path::Avx2Fma => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The path's name as [`PATH_ENV`] and [`crate::kernel_path`] spell it:
    /// `"avx512"`, `"avx2"` or `"portable"`.
    pub fn name(self) -> &'static str {
        match self {
            Path::Avx512 => "avx512",
            Path::Avx2Fma => "avx2",
            Path::Faer => "portable",
        }
    }
}

#[cfg(target_arch = "x86_64")]
const UNKNOWN: u8 = 0;

/// The detected path, as `Path as u8 + 1` (0 = not detected yet).
#[cfg(target_arch = "x86_64")]
static SELECTED: AtomicU8 = AtomicU8::new(UNKNOWN);

/// The path this machine uses: the first supported of [`Path::ALL`] (or the
/// one [`PATH_ENV`] names, if supported), detected on the first call and
/// then read from an atomic (a load and a compare per call).
#[inline]
pub(crate) fn selected() -> Path {
    #[cfg(target_arch = "x86_64")]
    {
        match SELECTED.load(Ordering::Relaxed) {
            1 => Path::Avx512,
            2 => Path::Avx2Fma,
            3 => Path::Faer,
            _ => detect(),
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        Path::Faer
    }
}

#[cfg(target_arch = "x86_64")]
#[cold]
fn detect() -> Path {
    let path = requested()
        .filter(|p| p.is_supported())
        .or_else(|| Path::ALL.into_iter().find(|p| p.is_supported()))
        .unwrap_or(Path::Faer);
    let code = match path {
        Path::Avx512 => 1,
        Path::Avx2Fma => 2,
        Path::Faer => 3,
    };
    // Racing first calls store the same value.
    SELECTED.store(code, Ordering::Relaxed);
    path
}

/// The environment variable that can pick a slower path than the best one
/// this machine supports, for tests of the other paths through the whole
/// engine (`avx512`, `avx2` or `portable`; anything else, or a path the CPU
/// lacks, is ignored). Read once, on the first kernel call.
pub const PATH_ENV: &str = "TRANSMOTION_KERNELS";

#[cfg(target_arch = "x86_64")]
fn requested() -> Option<Path> {
    let name = std::env::var_os(PATH_ENV)?;
    Path::ALL
        .into_iter()
        .find(|p| Some(p.name()) == name.to_str())
}
