//! Helpers shared by the CLI's integration tests (each test file is its own
//! crate and includes this module with `mod common;`, so a file may use only
//! some of them).
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

/// A path named `name` in a folder of its own: every call gets a new folder
/// (per test file, process and call). The tests of a file run in parallel
/// threads of one process (`cargo test`), and with one folder per process a
/// test could truncate a file of the same name that another test's
/// `transmotion` was reading (seen in `plot.rs`), so no two calls share one.
pub fn tmp(name: &str) -> PathBuf {
    static CALLS: AtomicUsize = AtomicUsize::new(0);
    let call = CALLS.fetch_add(1, Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!(
        "transmotion-{}-{}-{call}",
        env!("CARGO_CRATE_NAME"),
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// The `transmotion` binary with `args`, its output captured.
pub fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_transmotion"))
        .args(args)
        .output()
        .expect("run transmotion")
}
