//! `transmotion plot` and `transmotion_cli::plot`: the SVG parses as XML and holds
//! exactly the elements the scene calls for (one observed polyline per agent,
//! one prediction path per predicted agent, one truth polyline, one pose group
//! per agent with a 3D pose, one heat-strip cell per observed frame); and
//! `predict --attention FILE` writes the attention JSON.

use std::path::{Path, PathBuf};
use std::process::Output;
use transmotion::{Model, Scene};
use transmotion_cli::plot::Plot;

mod common;
use common::{run as transmotion, tmp};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn fixture(name: &str) -> PathBuf {
    root()
        .join("tests/fixtures")
        .join(format!("{name}.weights.safetensors"))
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "exit {}: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Counts of the elements that carry data, by `tag.class`.
#[derive(Debug, Default, PartialEq)]
struct Counts {
    observed: usize,
    prediction: usize,
    truth: usize,
    pose: usize,
    attention: usize,
    paths: usize,
    polylines: usize,
}

fn count(svg: &str) -> Counts {
    let doc = roxmltree::Document::parse(svg).unwrap_or_else(|e| panic!("not XML: {e}\n{svg}"));
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg");
    assert_eq!(
        root.tag_name().namespace(),
        Some("http://www.w3.org/2000/svg")
    );
    let mut c = Counts::default();
    for n in doc.descendants().filter(|n| n.is_element()) {
        let class = n.attribute("class").unwrap_or("");
        match (n.tag_name().name(), class) {
            ("polyline", "observed") => c.observed += 1,
            ("polyline", "truth") => c.truth += 1,
            ("path", "prediction") => c.prediction += 1,
            ("g", "pose") => c.pose += 1,
            ("rect", "attention") => c.attention += 1,
            _ => {}
        }
        match n.tag_name().name() {
            "path" => c.paths += 1,
            "polyline" => c.polylines += 1,
            _ => {}
        }
        // every coordinate is a finite number
        for attr in [
            "x", "y", "cx", "cy", "x1", "y1", "x2", "y2", "width", "height",
        ] {
            if let Some(v) = n.attribute(attr) {
                let v: f64 = v.parse().unwrap_or_else(|_| panic!("{attr}=\"{v}\""));
                assert!(v.is_finite(), "{attr}={v}");
            }
        }
    }
    c
}

/// A jta-tiny scene of 3 agents with 3D poses on agents 0 and 1 only, agent 2
/// missing its last position (it cannot be predicted), agent 1 missing frame 0.
fn scene_json(model: &Model) -> String {
    let c = model.config();
    let mut agents = Vec::new();
    for a in 0..3 {
        let traj: Vec<serde_json::Value> = (0..c.t_obs)
            .map(|t| {
                if (a == 1 && t == 0) || (a == 2 && t == c.t_obs - 1) {
                    serde_json::Value::Null
                } else {
                    serde_json::json!([a as f64 + 0.4 * t as f64, 1.5 * a as f64 - 0.1 * t as f64])
                }
            })
            .collect();
        let mut agent = serde_json::json!({"id": format!("ped-{a}"), "trajectory": traj});
        if a < 2 {
            let pose: Vec<Vec<[f64; 3]>> = (0..c.t_obs)
                .map(|t| {
                    (0..c.joints)
                        .map(|j| {
                            let x = a as f64 + 0.4 * t as f64 + 0.02 * j as f64;
                            [x, 1.5 * a as f64 - 0.1 * t as f64, 0.08 * j as f64]
                        })
                        .collect()
                })
                .collect();
            agent["pose_3d"] = serde_json::json!(pose);
        }
        agents.push(agent);
    }
    serde_json::json!({"agents": agents, "primary": 1}).to_string()
}

fn write_inputs(model: &Model) -> (PathBuf, PathBuf) {
    let scene = tmp("scene.json");
    std::fs::write(&scene, scene_json(model)).unwrap();
    let truth = tmp("truth.json");
    let future: Vec<[f64; 2]> = (0..model.config().t_pred)
        .map(|k| [1.0 + 0.4 * (9 + k) as f64, 1.5 - 0.1 * (9 + k) as f64])
        .collect();
    std::fs::write(
        &truth,
        serde_json::json!({"id": "ped-1", "trajectory": future}).to_string(),
    )
    .unwrap();
    (scene, truth)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn plot_draws_every_element_once() {
    let w = fixture("jta-tiny");
    let model = Model::load(&w).unwrap();
    let (scene, truth) = write_inputs(&model);
    let svg_path = tmp("primary.svg");
    ok(&transmotion(&[
        "plot",
        "--weights",
        s(&w),
        "--input",
        s(&scene),
        "--output",
        s(&svg_path),
    ]));
    let svg = std::fs::read_to_string(&svg_path).unwrap();
    let c = count(&svg);
    assert_eq!(
        c,
        Counts {
            observed: 3,
            prediction: 1,
            truth: 0,
            pose: 2,
            attention: 0,
            paths: 1,
            polylines: 3
        }
    );
    assert!(
        svg.contains(" m</text>") || svg.contains(" cm</text>"),
        "scale bar label"
    );
    assert!(svg.contains("Legend"));

    let svg_path = tmp("all.svg");
    ok(&transmotion(&[
        "plot",
        "--weights",
        s(&w),
        "--input",
        s(&scene),
        "--truth",
        s(&truth),
        "--output",
        s(&svg_path),
        "--all",
        "--attention",
    ]));
    let c = count(&std::fs::read_to_string(&svg_path).unwrap());
    // agent 2 has no last position: drawn, not predicted
    assert_eq!(
        c,
        Counts {
            observed: 3,
            prediction: 2,
            truth: 1,
            pose: 2,
            attention: model.config().t_obs,
            paths: 2,
            polylines: 4
        }
    );
}

#[test]
fn plot_without_poses_and_to_stdout() {
    let w = fixture("jrdb-tiny");
    let scene = tmp("jrdb.json");
    let traj: Vec<[f64; 2]> = (0..9).map(|t| [0.3 * t as f64, 2.0]).collect();
    let other: Vec<[f64; 2]> = (0..9).map(|t| [5.0 - 0.3 * t as f64, 0.0]).collect();
    std::fs::write(
        &scene,
        serde_json::json!({"agents": [{"trajectory": traj}, {"trajectory": other}]}).to_string(),
    )
    .unwrap();
    let out = transmotion(&["plot", "--weights", s(&w), "--input", s(&scene), "--all"]);
    ok(&out);
    let c = count(&String::from_utf8(out.stdout).unwrap());
    assert_eq!((c.observed, c.prediction, c.pose, c.truth), (2, 2, 0, 0));
}

#[test]
fn plot_errors_are_one_line() {
    let w = fixture("jta-tiny");
    let model = Model::load(&w).unwrap();
    let (scene, _) = write_inputs(&model);
    let bad_truth = tmp("bad-truth.json");
    for (text, want) in [
        (r#"{"trajectory": [[1, "x"]]}"#, "trajectory[0]"),
        (r#"{"id": "ped-9", "trajectory": [[1, 2]]}"#, "ped-9"),
        (r#"{"positions": []}"#, "trajectory"),
        ("not json", "not valid JSON"),
    ] {
        std::fs::write(&bad_truth, text).unwrap();
        let out = transmotion(&[
            "plot",
            "--weights",
            s(&w),
            "--input",
            s(&scene),
            "--truth",
            s(&bad_truth),
        ]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(want) && err.lines().count() == 1,
            "{text}: {err}"
        );
    }
    let out = transmotion(&["plot", "--weights", s(&w)]);
    assert_eq!(out.status.code(), Some(2));
    let jsonl = tmp("scenes.jsonl");
    std::fs::write(&jsonl, "{}\n").unwrap();
    let out = transmotion(&["plot", "--weights", s(&w), "--input", s(&jsonl)]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn library_plot_counts_and_escapes() {
    let model = Model::load(fixture("traj-tiny")).unwrap();
    let c = model.config();
    let mut scene = Scene::for_config(c);
    for a in 0..4 {
        let i = scene.add_agent(&format!("<a&{a}>"));
        for t in 0..c.t_obs {
            scene
                .set_position(i, t, [a as f64 * 2.0 + 0.5 * t as f64, -(a as f64)])
                .unwrap();
        }
    }
    let mut plot = Plot::from_scene(&scene);
    plot.title = "a \"quoted\" <title>".into();
    let mut session = model.session(4).unwrap();
    let mut future = vec![[0f64; 2]; c.t_pred];
    for a in [0, 3] {
        session.predict_agent(&scene, a, &mut future).unwrap();
        plot.agents[a].prediction = Some(future.clone());
    }
    plot.temporal = Some(vec![0.1; c.t_obs]);
    plot.temporal_label = "uniform".into();
    let svg = plot.to_svg();
    let counts = count(&svg);
    assert_eq!(
        (
            counts.observed,
            counts.prediction,
            counts.attention,
            counts.truth
        ),
        (4, 2, c.t_obs, 0)
    );
    assert!(svg.contains("&lt;a&amp;3&gt;"));
    // A single agent at one point still gives a valid picture.
    let mut one = Scene::for_config(c);
    one.add_agent("x");
    one.set_position(0, c.t_obs - 1, [3.0, 4.0]).unwrap();
    assert_eq!(count(&Plot::from_scene(&one).to_svg()).observed, 1);
}

#[test]
fn predict_writes_attention_json() {
    let w = fixture("jta-tiny");
    let model = Model::load(&w).unwrap();
    let c = model.config();
    let (scene, _) = write_inputs(&model);
    let att = tmp("attention.json");
    let out = transmotion(&[
        "predict",
        "--weights",
        s(&w),
        "--input",
        s(&scene),
        "--attention",
        s(&att),
    ]);
    ok(&out);
    let predictions: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&att).unwrap()).unwrap();
    let list = v["attention"].as_array().unwrap();
    assert_eq!(list.len(), 1);
    assert_eq!(list[0]["id"], "ped-1");
    assert_eq!(predictions["predictions"][0]["id"], "ped-1");
    let t = c.t_total();
    assert_eq!(list[0]["cmt"].as_array().unwrap().len(), c.num_layers_local);
    assert_eq!(list[0]["cmt"][0][0].as_array().unwrap().len(), t);
    assert_eq!(
        list[0]["cmt"][0][0][0].as_array().unwrap().len(),
        c.seq_len()
    );
    assert_eq!(list[0]["st"][0][0][0].as_array().unwrap().len(), 3 * t);
    for row in list[0]["st_agents"][1][1].as_array().unwrap() {
        let sum: f64 = row
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .sum();
        assert!((sum - 1.0).abs() < 1e-5);
    }

    // --all: agents 0 and 1 (agent 2 lacks its last position, so --all fails as predict does)
    let out = transmotion(&[
        "predict",
        "--weights",
        s(&w),
        "--input",
        s(&scene),
        "--attention",
        s(&att),
        "--all",
    ]);
    assert!(!out.status.success());
    let jsonl = tmp("scenes.jsonl");
    std::fs::write(&jsonl, std::fs::read_to_string(&scene).unwrap() + "\n").unwrap();
    let out = transmotion(&[
        "predict",
        "--weights",
        s(&w),
        "--input",
        s(&jsonl),
        "--attention",
        s(&att),
    ]);
    assert_eq!(out.status.code(), Some(2));
}
