//! Compiles `examples/c/predict.c` and `examples/c/track.c` with the system
//! C compiler against the built library (shared and static), runs them on
//! fixture models, and checks that every number they print is bit for bit
//! what the Rust API gives for the same scene (predict.c) or the same feed
//! through the Rust `Tracker` (track.c). Also checks that the header
//! compiles as C++.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use transmotion::{AttentionMaps, Config, Cue, Model, Scene};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `target/<profile>/deps`: this crate's cdylib and staticlib from this very
/// build (the copies in `target/<profile>` are refreshed by `cargo build`, not
/// by `cargo test`, so they can be stale).
fn library_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().to_path_buf()
}

fn out_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("transmotion-capi-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn cc() -> String {
    std::env::var("CC").unwrap_or_else(|_| "cc".into())
}

fn run(cmd: &mut Command) -> String {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Builds the predict example; `static_link` picks libtransmotion_capi.a over the .so.
fn build_example(static_link: bool) -> PathBuf {
    build("predict", static_link)
}

/// Builds `examples/c/NAME.c`.
fn build(name: &str, static_link: bool) -> PathBuf {
    let lib = library_dir();
    let exe = out_dir(if static_link { "static" } else { "shared" }).join(name);
    let mut cmd = Command::new(cc());
    cmd.args([
        "-std=c99",
        "-O2",
        "-Wall",
        "-Wextra",
        "-Werror",
        "-pedantic",
    ])
    .arg("-I")
    .arg(root().join("include"))
    .arg(root().join(format!("examples/c/{name}.c")))
    .arg("-o")
    .arg(&exe);
    if static_link {
        cmd.arg(lib.join("libtransmotion_capi.a"))
            .args(["-lpthread", "-ldl", "-lm"]);
    } else {
        cmd.arg("-L")
            .arg(&lib)
            .arg("-ltransmotion_capi")
            .arg(format!("-Wl,-rpath,{}", lib.display()));
    }
    run(&mut cmd);
    exe
}

/// The scene `predict.c` builds (same formulas; every value is exact in f32 and f64).
fn example_scene(c: &Config) -> Scene {
    let mut scene = Scene::for_config(c);
    for a in 0..3usize {
        let (af, id) = (a as f64, format!("ped-{a}"));
        scene.add_agent(&id);
        let pos = |t: usize| {
            let t = t as f64;
            [
                1.0 + 0.5 * af + 0.375 * t,
                2.0 - 0.75 * af + 0.125 * t * (af + 1.0),
            ]
        };
        for t in 0..c.t_obs {
            if !(a == 1 && t == 0) {
                scene.set_position(a, t, pos(t)).unwrap();
            }
        }
        if c.has_cue(Cue::Box3d) {
            scene.declare_cue(Cue::Box3d);
            for t in 0..c.t_obs {
                scene
                    .set_box_3d(a, t, [1.75, 0.625, 0.5, 0.125 * t as f64])
                    .unwrap();
            }
        }
        if c.has_cue(Cue::Box2d) {
            scene.declare_cue(Cue::Box2d);
            for t in 0..c.t_obs {
                if a == 2 && t == 3 {
                    continue;
                }
                let tf = t as f64;
                let b = [
                    300.0 + 4.0 * tf + 50.0 * af,
                    200.0 + af,
                    60.0 + 0.5 * tf,
                    160.0 - 0.25 * tf,
                ];
                scene.set_box_2d(a, t, b).unwrap();
            }
        }
        if a == 2 {
            continue;
        }
        for cue in [Cue::Pose3d, Cue::Pose2d] {
            if !c.has_cue(cue) {
                continue;
            }
            scene.declare_cue(cue);
            for t in 0..c.t_obs {
                let p = pos(t);
                for j in 0..c.joints {
                    if a == 0 && t == 2 && j == 5 {
                        continue;
                    }
                    let jf = j as f64;
                    let v = [p[0] + 0.03125 * jf, p[1] - 0.0625 * jf, 0.078125 * jf];
                    scene.set(cue, a, t, j, &v[..cue.channels()]).unwrap();
                }
            }
        }
    }
    scene
}

/// `label: v v v ...` lines of the example's output, values parsed as f32
/// (the example prints %.9g, which round-trips a float exactly).
fn parse_output(text: &str) -> HashMap<String, Vec<f32>> {
    text.lines()
        .filter_map(|l| l.split_once(": "))
        .filter(|(label, _)| {
            label.starts_with("primary")
                || label.starts_with("all")
                || label.starts_with("attention")
        })
        .map(|(label, values)| {
            let v = values
                .split_whitespace()
                .map(|x| {
                    x.parse::<f32>()
                        .unwrap_or_else(|_| panic!("`{x}` in `{label}`"))
                })
                .collect();
            (label.to_string(), v)
        })
        .collect()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// The positions rounded to float32, as the C API's float entry points give them.
fn flatten(p: &[[f64; 2]]) -> Vec<f32> {
    p.iter().flat_map(|p| [p[0] as f32, p[1] as f32]).collect()
}

fn check_against_rust(exe: &Path, weights: &Path) {
    let text = run(Command::new(exe).arg(weights));
    let got = parse_output(&text);
    let model = Model::load(weights).unwrap();
    let c = model.config();
    let scene = example_scene(c);
    let mut session = model.session(3).unwrap();
    let t_pred = c.t_pred;

    let mut future = vec![[0f64; 2]; t_pred];
    session.predict(&scene, &mut future).unwrap();
    let want = flatten(&future);
    assert_eq!(
        bits(&got["primary 0"]),
        bits(&want),
        "{}: primary\n{text}",
        weights.display()
    );

    let mut all = vec![[0f64; 2]; 3 * t_pred];
    session.predict_all(&scene, &mut all).unwrap();
    for a in 0..3 {
        let want = flatten(&all[a * t_pred..(a + 1) * t_pred]);
        assert_eq!(
            bits(&got[&format!("all {a}")]),
            bits(&want),
            "all {a}\n{text}"
        );
    }

    let mut maps = AttentionMaps::new(&model, 3).unwrap();
    session
        .predict_with_attention(&scene, 1, &mut future, &mut maps)
        .unwrap();
    assert_eq!(
        bits(&got["attention 1"]),
        bits(&flatten(&all[t_pred..2 * t_pred])),
        "attention 1"
    );
    // The double prediction: the Rust API's float64 positions, bit for bit.
    let double: Vec<u64> = text
        .lines()
        .find_map(|l| l.strip_prefix("double primary 0: "))
        .unwrap_or_else(|| panic!("no double line\n{text}"))
        .split_whitespace()
        .map(|x| x.parse::<f64>().unwrap().to_bits())
        .collect();
    session.predict(&scene, &mut future).unwrap();
    let want: Vec<u64> = future.iter().flatten().map(|v| v.to_bits()).collect();
    assert_eq!(
        double,
        want,
        "{}: double primary\n{text}",
        weights.display()
    );
    assert!(text.contains("empty trajectory: TM_ERR_SCENE"), "{text}");
}

fn fixture(name: &str) -> PathBuf {
    root().join("tests/fixtures").join(name)
}

#[test]
fn c_example_matches_rust_api_shared_library() {
    let exe = build_example(false);
    for w in ["jrdb-tiny", "jta-tiny", "traj-tiny", "jta-full"] {
        check_against_rust(&exe, &fixture(&format!("{w}.weights.safetensors")));
    }
}

#[test]
fn c_example_matches_rust_api_static_library() {
    let exe = build_example(true);
    check_against_rust(&exe, &fixture("jta-tiny.weights.safetensors"));
}

#[test]
fn c_example_reports_a_bad_weights_file() {
    let exe = build_example(false);
    let out = Command::new(&exe)
        .arg(fixture("bad/truncated.weights.safetensors"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("tm_model_load") && err.contains("TM_ERR_WEIGHTS"),
        "{err}"
    );
}

#[test]
fn header_compiles_as_cpp() {
    let dir = out_dir("cpp");
    let src = dir.join("use.cpp");
    std::fs::write(
        &src,
        "#include \"transmotion.h\"\nint main() { tm_model* m = nullptr; return tm_model_load(nullptr, &m) == TM_ERR_NULL ? 0 : 1; }\n",
    )
    .unwrap();
    let cxx = std::env::var("CXX").unwrap_or_else(|_| "c++".into());
    let lib = library_dir();
    let exe = dir.join("use");
    run(Command::new(cxx)
        .args(["-std=c++11", "-Wall", "-Wextra", "-Werror", "-pedantic"])
        .arg("-I")
        .arg(root().join("include"))
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .arg("-L")
        .arg(&lib)
        .arg("-ltransmotion_capi")
        .arg(format!("-Wl,-rpath,{}", lib.display())));
    run(&mut Command::new(&exe));
}

/// track.c's feed (same formulas, every value exact): frame `k`'s
/// pedestrians, (id, xy).
fn track_feed(k: usize) -> Vec<(u64, [f64; 2])> {
    let seen = |p: usize| match p {
        3 => !(5..10).contains(&k),
        4 => k >= 6,
        _ => true,
    };
    (0..5)
        .filter(|&p| seen(p))
        .map(|p| {
            let (pf, kf) = (p as f64, k as f64);
            (
                100 + 10 * p as u64,
                [
                    0.5 * pf + 0.375 * kf,
                    1.0 - 0.75 * pf + 0.125 * kf * (p % 2) as f64,
                ],
            )
        })
        .collect()
}

/// Runs track.c on `weights` and checks every printed prediction against
/// the Rust tracker fed the same frames, each track predicted alone.
fn check_track_against_rust(exe: &Path, weights: &Path) {
    use transmotion::{Neighbours, Observation, Tracker, TrackerCapacity};
    let text = run(Command::new(exe).arg(weights));
    let model = Model::load(weights).unwrap();
    let c = model.config();
    let (tracks, max_agents) = (8, 8);
    let mut tracker = Tracker::new(c, TrackerCapacity::at_rate(c, tracks, 1)).unwrap();
    let mut session = model.session(max_agents).unwrap();
    let mut scene = tracker.scene();
    let caps = Neighbours {
        nearest: Some(max_agents - 1),
        radius: None,
    };
    let mut want = Vec::new();
    let mut future = vec![[0f64; 2]; c.t_pred];
    for k in 0..16 {
        let obs: Vec<Observation> = track_feed(k)
            .iter()
            .map(|&(id, xy)| Observation::new(id, xy))
            .collect();
        tracker.observe(k as f64 * c.dt, &obs).unwrap();
        for &id in tracker.frame_tracks() {
            tracker.fill_scene_with(id, caps, &mut scene).unwrap();
            session.predict(&scene, &mut future).unwrap();
            let values: Vec<String> = future
                .iter()
                .flatten()
                .map(|v| format!("{:016x}", v.to_bits()))
                .collect();
            want.push(format!("frame {k} id {id}: {}", values.join(" ")));
        }
    }
    let got: Vec<String> = text
        .lines()
        .filter(|l| l.starts_with("frame "))
        .map(|l| {
            let (label, values) = l.split_once(": ").unwrap();
            let values: Vec<String> = values
                .split_whitespace()
                .map(|x| format!("{:016x}", x.parse::<f64>().unwrap().to_bits()))
                .collect();
            format!("{label}: {}", values.join(" "))
        })
        .collect();
    assert!(want.len() >= 60, "{} predictions", want.len());
    assert_eq!(got, want, "{}\n{text}", weights.display());
    assert!(
        text.contains("repeated time: TM_ERR_INVALID_ARGUMENT (tracker: frame time"),
        "{text}"
    );
}

#[test]
fn c_tracker_example_matches_the_rust_tracker_shared_library() {
    let exe = build("track", false);
    for w in ["traj-tiny", "jrdb-tiny"] {
        check_track_against_rust(&exe, &fixture(&format!("{w}.weights.safetensors")));
    }
    check_track_against_rust(&exe, &root().join("weights/eth-ucy-eth.safetensors"));
}

#[test]
fn c_tracker_example_matches_the_rust_tracker_static_library() {
    let exe = build("track", true);
    check_track_against_rust(&exe, &fixture("traj-tiny.weights.safetensors"));
}
