//! `transmotion eval` agrees with the Python evaluation through the reference
//! (`converter/evaluate.py`) to 1e-4, on a small ETH-UCY-format file made here
//! (gaps in frame ids, pedestrians entering and leaving, missing frames) and
//! on the Hotel fold's test scene with its shipped model, with and without the
//! neighbour caps (`--neighbours K`, `--radius M`); bad cap values are
//! one-line usage errors.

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

/// `eval` through the engine and through the reference with the same options
/// (run side by side); both must succeed. Returns (rust, python) metrics.
fn both(weights: &Path, data: &Path, extra: &[&str]) -> ((f64, f64, usize), (f64, f64, usize)) {
    let rust = spawn(
        Command::new(env!("CARGO_BIN_EXE_transmotion"))
            .args(["eval", "--weights"])
            .arg(weights)
            .arg("--data")
            .arg(data)
            .args(extra),
    );
    let py = spawn(
        Command::new(python())
            .arg(root().join("converter/evaluate.py"))
            .arg("--weights")
            .arg(weights)
            .arg("--data")
            .arg(data)
            .args(extra),
    );
    let (r, p) = (
        rust.wait_with_output().unwrap(),
        py.wait_with_output().unwrap(),
    );
    assert!(
        r.status.success(),
        "rust eval {extra:?}: {}",
        String::from_utf8_lossy(&r.stderr)
    );
    assert!(
        p.status.success(),
        "python eval {extra:?}: {}",
        String::from_utf8_lossy(&p.stderr)
    );
    (metrics(&r.stdout), metrics(&p.stdout))
}

/// Starts `cmd` with its output captured (collected by `wait_with_output`).
fn spawn(cmd: &mut Command) -> std::process::Child {
    use std::process::Stdio;
    cmd.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[track_caller]
fn agree(what: &str, r: (f64, f64, usize), p: (f64, f64, usize)) {
    let ((ra, rf, rn), (pa, pf, pn)) = (r, p);
    assert_eq!(rn, pn, "sample counts ({what})");
    assert!(
        (ra - pa).abs() <= 1e-4 && (rf - pf).abs() <= 1e-4,
        "{what}: rust {ra}/{rf}, python {pa}/{pf}"
    );
}

#[test]
fn rust_and_python_evaluations_agree() {
    let dir = std::env::temp_dir().join(format!("transmotion-eval-{}", std::process::id()));
    write_data(&dir);
    let weights = root().join("tests/fixtures/traj-tiny.weights.safetensors");
    let cases: [&[&str]; 7] = [
        &[],
        &["--baseline", "cv"],
        &["--neighbours", "0"],
        &["--neighbours", "2"],
        &["--radius", "1.5"],
        &["--neighbours", "1", "--radius", "3"],
        &["--baseline", "cv", "--neighbours", "1"],
    ];
    let mut uncapped = None;
    for extra in cases {
        let (r, p) = both(&weights, &dir, extra);
        assert!(r.2 > 10, "too few samples ({}) to mean anything", r.2);
        agree(&format!("{extra:?}"), r, p);
        let base = *uncapped.get_or_insert(r);
        assert_eq!(r.2, base.2, "{extra:?}: the caps never change the samples");
        if extra.first() == Some(&"--neighbours") || extra.first() == Some(&"--radius") {
            assert_ne!((r.0, r.1), (base.0, base.1), "{extra:?} changed nothing");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The Hotel fold's test scene (1053 samples) with its shipped model: the
/// caps choose the same neighbours in Rust and Python (the engine's numbers
/// depend on which agents and in what order). About 15 s in all. The data
/// is `$TRANSMOTION_ETH_UCY` (default `../shared/data/eth-ucy`); skipped
/// where it is not there.
#[test]
fn capped_evaluations_agree_on_a_real_fold() {
    let data = std::env::var_os("TRANSMOTION_ETH_UCY")
        .map_or_else(|| root().join("../shared/data/eth-ucy"), PathBuf::from)
        .join("hotel/test");
    if !data.is_dir() {
        eprintln!("skipped: {} is not there", data.display());
        return;
    }
    let weights = root().join("weights/eth-ucy-hotel.safetensors");
    let uncapped = Command::new(env!("CARGO_BIN_EXE_transmotion"))
        .args(["eval", "--weights"])
        .arg(&weights)
        .arg("--data")
        .arg(&data)
        .output()
        .unwrap();
    assert!(uncapped.status.success());
    let base = metrics(&uncapped.stdout);
    for extra in [
        &["--neighbours", "2"][..],
        &["--radius", "1.5"],
        &["--neighbours", "3", "--radius", "2.5"],
    ] {
        let (r, p) = both(&weights, &data, extra);
        agree(&format!("hotel {extra:?}"), r, p);
        assert_eq!(r.2, base.2, "{extra:?}: the caps never change the samples");
        assert!(
            (r.0 - base.0).abs() > 2e-4 || (r.1 - base.1).abs() > 2e-4,
            "{extra:?} changed too little to test anything: {r:?} vs {base:?}"
        );
    }
}

#[test]
fn bad_cap_values_are_one_line_usage_errors() {
    let weights = root().join("tests/fixtures/traj-tiny.weights.safetensors");
    for (flag, value) in [
        ("--neighbours", Some("-1")),
        ("--neighbours", Some("1.5")),
        ("--neighbours", Some("many")),
        ("--neighbours", None),
        ("--radius", Some("nan")),
        ("--radius", Some("0")),
        ("--radius", Some("-2")),
        ("--radius", Some("inf")),
        ("--radius", None),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_transmotion"))
            .args(["eval", "--weights"])
            .arg(&weights)
            .args(["--data", "nowhere"])
            .arg(flag)
            .args(value)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag} {value:?}: {err}");
        assert!(out.stdout.is_empty(), "{flag} {value:?}");
        assert_eq!(err.lines().count(), 1, "not one line: {err:?}");
        assert!(
            err.starts_with(&format!("transmotion: error: {flag} ")),
            "{err}"
        );
        if let Some(v) = value {
            assert!(err.contains(&format!("`{v}`")), "{err}");
        }
    }
}

/// A TrajNet++-format file made here: 21-frame scenes (9 + 12), longer ones
/// (their first frames unused), one of 20 frames (too short for 9 + 12,
/// taken whole by an 8-frame window), two too short for any, neighbours
/// entering, leaving and with null positions, frame ids stepping by 10 with a
/// gap, one scene whose range starts before its primary's first frame.
fn write_ndjson(path: &Path) {
    let mut lines = Vec::new();
    let mut tracks = Vec::new();
    let frame = |k: u32| if k < 40 { k * 10 } else { k * 10 + 500 };
    for ped in 1..=6u32 {
        let (enter, leave) = (ped * 4 % 9, 28 + ped * 3);
        for k in enter..=leave {
            let t = k as f64;
            let x = ped as f64 * 1.1
                + 0.37 * t * if ped % 2 == 0 { 1.0 } else { -0.9 }
                + 0.06 * (t * 0.8 + ped as f64).sin();
            let y = 2.0 - ped as f64 * 0.7 + 0.09 * t + 0.25 * (t * 0.35).cos();
            let pos = if ped == 5 && k % 5 == 1 {
                "\"x\": null, \"y\": null".to_string()
            } else {
                format!("\"x\": {x:.5}, \"y\": {y:.5}")
            };
            tracks.push(format!(
                "{{\"track\": {{\"f\": {}, \"p\": {ped}, {pos}}}}}",
                frame(k)
            ));
        }
    }
    for (id, (p, s, n)) in [
        (1, 8, 21),
        (2, 8, 21),
        (3, 4, 25),
        (4, 9, 20),
        (6, 6, 21),
        (2, 0, 34),
        (6, 26, 21),
        (6, 30, 17),
        (1, 20, 21),
    ]
    .into_iter()
    .enumerate()
    {
        // frames k = s .. s + n - 1 of pedestrian p: (2, 0, 34) starts before ped 2 enters
        // (frames 8-33 are its, end-aligned), (6, 26, 21) crosses the frame-id gap, (6, 30, 17)
        // and (1, 20, 21) (ped 1 leaves at 31) are too short
        lines.push(format!(
            "{{\"scene\": {{\"id\": {id}, \"p\": {p}, \"s\": {}, \"e\": {}, \"fps\": 2.5}}}}",
            frame(s),
            frame(s + n - 1)
        ));
    }
    lines.extend(tracks);
    std::fs::write(path, lines.join("\n") + "\n").unwrap();
}

/// eval on TrajNet++ ndjson gives the samples, ADE and FDE of evaluate.py
/// (end-aligned windows), for a file and for a folder, with a model and the
/// constant-velocity baseline, with and without caps.
#[test]
fn ndjson_evaluations_agree_with_python() {
    let dir = std::env::temp_dir().join(format!("transmotion-eval-nd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("made_up.ndjson");
    write_ndjson(&file);
    let weights = root().join("tests/fixtures/traj-tiny.weights.safetensors");
    for data in [&file, &dir] {
        for extra in [
            &[][..],
            &["--baseline", "cv"],
            &["--neighbours", "1"],
            &["--radius", "2"],
            &["--baseline", "cv", "--neighbours", "0"],
        ] {
            let (r, p) = both(&weights, data, extra);
            eprintln!("{} {extra:?}: rust {r:?} python {p:?}", data.display());
            agree(&format!("ndjson {extra:?}"), r, p);
            assert!(r.2 >= 5, "{extra:?}: too few samples ({})", r.2);
        }
    }
    // a 9-frame model with cues (none in the file: masked in Python, absent here)
    let jrdb = root().join("tests/fixtures/jrdb-tiny.weights.safetensors");
    for extra in [&[][..], &["--neighbours", "2"]] {
        let (r, p) = both(&jrdb, &file, extra);
        eprintln!("jrdb-tiny {extra:?}: rust {r:?} python {p:?}");
        agree(&format!("ndjson jrdb-tiny {extra:?}"), r, p);
        assert!(r.2 >= 5, "{extra:?}: too few samples ({})", r.2);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// By hand: a 21-frame scene, the primary at x = f for frames 0-8, then
/// speeding to 2 m a frame (x = 8 + 2 (f - 8)). The CV baseline (t_obs = 8)
/// observes frames 1-8 (velocity 1) and predicts frames 9-20 as x = f; the
/// truth is 2 f - 8, off by f - 8 = 1 .. 12: ADE 6.5, FDE 12. (A window
/// starting at frame 0 would predict frames 8-19: ADE 5.5, FDE 11.)
#[test]
fn ndjson_cv_window_is_end_aligned_by_hand() {
    let dir = std::env::temp_dir().join(format!("transmotion-eval-nd1-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("one.ndjson");
    let mut text = String::from("{\"scene\": {\"id\": 0, \"p\": 7, \"s\": 0, \"e\": 20}}\n");
    for f in 0..=20 {
        let x = if f <= 8 {
            f as f64
        } else {
            8.0 + 2.0 * (f - 8) as f64
        };
        text.push_str(&format!(
            "{{\"track\": {{\"f\": {f}, \"p\": 7, \"x\": {x}, \"y\": 1.5}}}}\n"
        ));
    }
    std::fs::write(&file, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_transmotion"))
        .args(["eval", "--baseline", "cv", "--data"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(metrics(&out.stdout), (6.5, 12.0, 1));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Bad ndjson: one line naming FILE:LINE, exit 1, never a panic.
#[test]
fn bad_ndjson_is_a_one_line_error_naming_the_line() {
    let dir = std::env::temp_dir().join(format!("transmotion-eval-nd2-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = "{\"scene\": {\"id\": 0, \"p\": 1, \"s\": 0, \"e\": 20}}\n\n";
    for (i, bad) in [
        "{\"track\": {\"f\": 0, \"p\": 1, \"x\": 1.0",
        "[1, 2]",
        "{\"track\": {\"p\": 1, \"x\": 1.0, \"y\": 2.0}}",
        "{\"track\": {\"f\": 0, \"p\": \"a\", \"x\": 1.0, \"y\": 2.0}}",
        "{\"track\": {\"f\": 0, \"p\": 1, \"x\": \"1.0\", \"y\": 2.0}}",
        "{\"track\": 3}",
        "{\"scene\": {\"id\": 1, \"p\": 1, \"s\": 0}}",
    ]
    .into_iter()
    .enumerate()
    {
        let file = dir.join(format!("bad{i}.ndjson"));
        std::fs::write(&file, format!("{good}{bad}\n")).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_transmotion"))
            .args(["eval", "--baseline", "cv", "--data"])
            .arg(&file)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{bad}: {err}");
        assert_eq!(err.lines().count(), 1, "not one line: {err:?}");
        assert!(err.contains(&format!("bad{i}.ndjson:3: ")), "{bad}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    // the primary's future position null: named by its track row's line
    let file = dir.join("nullfuture.ndjson");
    let mut text = String::from(good);
    for f in 0..=20 {
        let pos = if f == 15 {
            "\"x\": null, \"y\": null".into()
        } else {
            format!("\"x\": {f}, \"y\": 0")
        };
        text.push_str(&format!("{{\"track\": {{\"f\": {f}, \"p\": 1, {pos}}}}}\n"));
    }
    std::fs::write(&file, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_transmotion"))
        .args(["eval", "--baseline", "cv", "--data"])
        .arg(&file)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err:?}");
    assert!(err.contains("nullfuture.ndjson:18: "), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
