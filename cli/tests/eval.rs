//! `transmotion eval` agrees with the Python evaluation through the reference
//! (`converter/evaluate.py`) to 1e-4, on a small ETH-UCY-format file made here
//! (gaps in frame ids, pedestrians entering and leaving, missing frames).

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("TRANSMOTION_PYTHON") {
        return p.into();
    }
    let venv = root().join(".venv/bin/python");
    assert!(
        venv.exists(),
        "{} is missing: run `bash converter/setup_venv.sh` first",
        venv.display()
    );
    venv
}

/// Last line `ade=<f> fde=<f> samples=<n>` as numbers.
fn metrics(stdout: &[u8]) -> (f64, f64, usize) {
    let text = String::from_utf8_lossy(stdout);
    let last = text
        .trim_end()
        .lines()
        .last()
        .unwrap_or_default()
        .to_string();
    let field = |k: &str| {
        last.split(' ')
            .find_map(|p| p.strip_prefix(k))
            .unwrap_or_else(|| panic!("no {k} in {last:?}"))
            .to_string()
    };
    (
        field("ade=").parse().unwrap(),
        field("fde=").parse().unwrap(),
        field("samples=").parse().unwrap(),
    )
}

fn write_data(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    let mut text = String::new();
    for step in 0..45u32 {
        // a gap of several hundred ids after step 30, as in the real files
        let frame = if step < 30 {
            step * 10
        } else {
            step * 10 + 700
        };
        for ped in 1..=7u32 {
            let (enter, leave) = (ped * 3 % 11, 25 + ped * 4);
            if step < enter || step > leave || (ped == 4 && step % 6 == 2) {
                continue; // not there yet, gone, or occluded
            }
            let t = step as f64;
            let x = ped as f64 * 1.3
                + 0.42 * t * if ped % 2 == 0 { 1.0 } else { -0.8 }
                + 0.05 * (t * 0.7 + ped as f64).sin();
            let y = 3.0 - ped as f64 * 0.6 + 0.11 * t + 0.2 * (t * 0.3).cos();
            text.push_str(&format!("{frame}\t{ped}.0\t{x:.5}\t{y:.5}\n"));
        }
    }
    std::fs::write(dir.join("made_up.txt"), text).unwrap();
}

#[test]
fn rust_and_python_evaluations_agree() {
    let dir = std::env::temp_dir().join(format!("transmotion-eval-{}", std::process::id()));
    write_data(&dir);
    let weights = root().join("tests/fixtures/traj-tiny.weights.safetensors");
    for baseline in [false, true] {
        let mut rust = Command::new(env!("CARGO_BIN_EXE_transmotion"));
        rust.args(["eval", "--weights"])
            .arg(&weights)
            .arg("--data")
            .arg(&dir);
        let mut py = Command::new(python());
        py.arg(root().join("converter/evaluate.py"))
            .arg("--weights")
            .arg(&weights)
            .arg("--data")
            .arg(&dir);
        if baseline {
            rust.args(["--baseline", "cv"]);
            py.args(["--baseline", "cv"]);
        }
        let (r, p) = (rust.output().unwrap(), py.output().unwrap());
        assert!(
            r.status.success(),
            "rust eval: {}",
            String::from_utf8_lossy(&r.stderr)
        );
        assert!(
            p.status.success(),
            "python eval: {}",
            String::from_utf8_lossy(&p.stderr)
        );
        let (ra, rf, rn) = metrics(&r.stdout);
        let (pa, pf, pn) = metrics(&p.stdout);
        assert!(rn > 10, "too few samples ({rn}) to mean anything");
        assert_eq!(rn, pn, "sample counts (baseline {baseline})");
        assert!(
            (ra - pa).abs() <= 1e-4 && (rf - pf).abs() <= 1e-4,
            "baseline {baseline}: rust {ra}/{rf}, python {pa}/{pf}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
