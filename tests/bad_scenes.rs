//! Scenes that must be refused with a typed error naming the place and the
//! problem, through the JSON parser (`transmotion::json::parse_scene`) and
//! through the `Scene` / `Session` API; and inputs of absurd magnitude, which
//! must give a finite prediction or `Error::NonFiniteOutput`, never NaN.
//!
//! Models: `jrdb-tiny` (traj + box_2d, 9 observed frames, 64 person rows),
//! `jta-tiny` (every cue, 22 joints), `traj-tiny` (trajectory only, 8 frames).

mod common;

use common::*;
use serde_json::{json, Value};
use transmotion::{json as scene_json, Cue, Error, Model, Scene};

fn model(name: &str) -> Model {
    let path = fixtures_dir().join(format!("{name}.weights.safetensors"));
    Model::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A valid scene for `model`: `n` walking agents with every cue the model has.
fn scene_json(model: &Model, n: usize) -> Value {
    let c = model.config();
    let agents: Vec<Value> = (0..n)
        .map(|a| {
            let x = |t: usize| 1.0 + 0.4 * t as f64 + a as f64;
            let mut agent = json!({
                "id": format!("ped-{a}"),
                "trajectory": (0..c.t_obs).map(|t| json!([x(t), 0.5 * a as f64])).collect::<Vec<_>>(),
            });
            for &cue in &c.cues {
                let frames: Vec<Value> = (0..c.t_obs)
                    .map(|t| match cue {
                        Cue::Trajectory => Value::Null,
                        Cue::Box3d => json!([1.7, 0.5, 0.4, 0.1 * t as f64]),
                        Cue::Box2d => json!([300.0 + t as f64, 200.0, 50.0, 150.0]),
                        Cue::Pose3d => json!((0..c.joints)
                            .map(|j| json!([x(t), 0.1 * j as f64, 1.0]))
                            .collect::<Vec<_>>()),
                        Cue::Pose2d => json!((0..c.joints)
                            .map(|j| json!([320.0 + j as f64, 240.0]))
                            .collect::<Vec<_>>()),
                    })
                    .collect();
                if cue != Cue::Trajectory {
                    agent[cue.json_key()] = Value::Array(frames);
                }
            }
            agent
        })
        .collect();
    json!({ "agents": agents })
}

fn parse(model: &Model, text: &str) -> transmotion::Result<Scene> {
    let mut scene = Scene::for_config(model.config());
    scene_json::parse_scene(text, model.config(), &mut scene).map(|()| scene)
}

/// Parsing must fail with `Error::Scene` at `path` with a problem containing `needle`.
#[track_caller]
fn refused_at(model: &Model, text: &str, path: &str, needle: &str) {
    match parse(model, text) {
        Ok(_) => panic!("accepted: {text:.200}"),
        Err(Error::Scene { path: p, problem }) => {
            assert_eq!(p, path, "{problem} ({text:.200})");
            assert!(
                problem.contains(needle),
                "`{needle}` not in `{problem}` ({text:.200})"
            );
            let line = Error::Scene { path: p, problem }.to_string();
            assert!(!line.contains('\n'), "{line:?}");
        }
        Err(other) => panic!("expected Error::Scene, got {other:?} ({text:.200})"),
    }
}

/// `scene_json(model, n)` with `edit` applied, as text.
fn edited(model: &Model, n: usize, edit: impl FnOnce(&mut Value)) -> String {
    let mut v = scene_json(model, n);
    edit(&mut v);
    v.to_string()
}

#[test]
fn the_valid_scenes_parse_and_predict() {
    for name in ["jrdb-tiny", "jta-tiny", "traj-tiny"] {
        let m = model(name);
        let scene = parse(&m, &scene_json(&m, 3).to_string()).unwrap();
        let mut out = vec![[0f64; 2]; m.config().t_pred];
        m.session(3).unwrap().predict(&scene, &mut out).unwrap();
        assert!(out.iter().flatten().all(|v| v.is_finite()));
    }
}

#[test]
fn text_that_is_not_a_json_object_is_refused() {
    let m = model("jrdb-tiny");
    for text in [
        "",
        "not json",
        "{",
        "{\"agents\": [",
        "\u{feff}{\"agents\": []}",
        "{\"agents\": []} trailing",
        "{'agents': []}",
    ] {
        refused_at(&m, text, "", "not valid JSON");
    }
    for text in ["[1, 2]", "null", "42", "\"scene\""] {
        refused_at(&m, text, "", "must be a JSON object");
    }
    // Nesting far past serde_json's recursion limit: an error, not a stack overflow.
    let deep = format!("{}{}", "[".repeat(100_000), "]".repeat(100_000));
    refused_at(&m, &deep, "", "recursion limit");
    let deep = format!("{{\"agents\": {}", "[".repeat(100_000));
    refused_at(&m, &deep, "", "not valid JSON");
}

#[test]
fn bad_top_level_keys_and_agent_lists_are_refused() {
    let m = model("jrdb-tiny");
    refused_at(&m, r#"{"agent": []}"#, "agent", "unknown key");
    refused_at(&m, r#"{"primary": 0}"#, "agents", "missing");
    refused_at(&m, r#"{"agents": {}}"#, "agents", "must be a list");
    refused_at(&m, r#"{"agents": null}"#, "agents", "must be a list");
    refused_at(&m, r#"{"agents": []}"#, "agents", "the list is empty");
    refused_at(
        &m,
        r#"{"agents": [1]}"#,
        "agents[0]",
        "must be a JSON object",
    );
    refused_at(&m, r#"{"agents": [{}]}"#, "agents[0].trajectory", "missing");
    let text = edited(&m, 2, |v| v["agents"][1]["speed"] = json!(1.0));
    refused_at(&m, &text, "agents[1].speed", "unknown key");
    // The metadata's cue name is not the JSON key.
    let text = edited(&m, 2, |v| {
        let t = v["agents"][0]["trajectory"].take();
        v["agents"][0]["traj"] = t;
    });
    refused_at(&m, &text, "agents[0].traj", "unknown key");
    let text = edited(&m, 2, |v| v["agents"][0]["trajectory"] = Value::Null);
    refused_at(
        &m,
        &text,
        "agents[0].trajectory",
        "must be a list of frames",
    );
}

#[test]
fn wrong_number_of_frames_is_refused() {
    let m = model("jrdb-tiny");
    for frames in [0, 1, 8, 10, 1000] {
        let text = edited(&m, 2, |v| {
            v["agents"][1]["trajectory"] = json!(vec![[1.0, 2.0]; frames]);
        });
        refused_at(
            &m,
            &text,
            "agents[1].trajectory",
            &format!("expected 9 frames (the model's observed frames), found {frames}"),
        );
        let text = edited(&m, 2, |v| {
            v["agents"][0]["box_2d"] = json!(vec![[1.0, 2.0, 3.0, 4.0]; frames]);
        });
        refused_at(&m, &text, "agents[0].box_2d", &format!("found {frames}"));
    }
    // An 8-frame model refuses the 9-frame scene.
    let traj = model("traj-tiny");
    refused_at(
        &traj,
        &scene_json(&m, 1).to_string().replace("\"box_2d\"", "\"x\""),
        "agents[0].trajectory",
        "expected 8 frames",
    );
}

#[test]
fn wrong_number_of_values_per_point_box_or_joint_is_refused() {
    let m = model("jrdb-tiny");
    for values in [json!([]), json!([1.0]), json!([1.0, 2.0, 3.0])] {
        let n = values.as_array().unwrap().len();
        let text = edited(&m, 2, |v| v["agents"][1]["trajectory"][3] = values.clone());
        refused_at(
            &m,
            &text,
            "agents[1].trajectory[3]",
            &format!("expected 2 values, found {n}"),
        );
    }
    let text = edited(&m, 1, |v| {
        v["agents"][0]["box_2d"][2] = json!([1.0, 2.0, 3.0])
    });
    refused_at(
        &m,
        &text,
        "agents[0].box_2d[2]",
        "expected 4 values, found 3",
    );
    let text = edited(&m, 1, |v| v["agents"][0]["trajectory"][2] = json!(1.0));
    refused_at(
        &m,
        &text,
        "agents[0].trajectory[2]",
        "expected a list of 2 numbers or null",
    );

    let jta = model("jta-tiny");
    let text = edited(&jta, 1, |v| {
        v["agents"][0]["pose_3d"][4][7] = json!([1.0, 2.0])
    });
    refused_at(
        &jta,
        &text,
        "agents[0].pose_3d[4][7]",
        "expected 3 values, found 2",
    );
    let text = edited(&jta, 1, |v| {
        v["agents"][0]["pose_2d"][0][21] = json!([1.0, 2.0, 3.0])
    });
    refused_at(
        &jta,
        &text,
        "agents[0].pose_2d[0][21]",
        "expected 2 values, found 3",
    );
    let text = edited(&jta, 1, |v| v["agents"][0]["box_3d"][8] = json!([1.0, 2.0]));
    refused_at(
        &jta,
        &text,
        "agents[0].box_3d[8]",
        "expected 4 values, found 2",
    );
    let text = edited(&jta, 1, |v| {
        v["agents"][0]["pose_3d"][1] = json!([1.0, 2.0, 3.0])
    });
    refused_at(
        &jta,
        &text,
        "agents[0].pose_3d[1]",
        "expected 22 joints, found 3",
    );
    let text = edited(&jta, 1, |v| v["agents"][0]["pose_3d"][1][0] = json!(1.0));
    refused_at(
        &jta,
        &text,
        "agents[0].pose_3d[1][0]",
        "expected a list of 3 numbers or null",
    );
}

#[test]
fn wrong_joint_count_is_refused() {
    let jta = model("jta-tiny");
    for joints in [0usize, 21, 23] {
        let text = edited(&jta, 2, |v| {
            v["agents"][1]["pose_3d"][4] = json!(vec![[0.0, 0.0, 0.0]; joints]);
        });
        refused_at(
            &jta,
            &text,
            "agents[1].pose_3d[4]",
            &format!("expected 22 joints, found {joints}"),
        );
    }
    let text = edited(&jta, 1, |v| {
        v["agents"][0]["pose_2d"][2] = json!([1.0, 2.0])
    });
    refused_at(
        &jta,
        &text,
        "agents[0].pose_2d[2]",
        "expected 22 joints, found 2",
    );
    let text = edited(&jta, 1, |v| v["agents"][0]["pose_2d"][2] = json!({"u": 1}));
    refused_at(
        &jta,
        &text,
        "agents[0].pose_2d[2]",
        "must be a list of joints or null",
    );
}

#[test]
fn nan_inf_and_overflowing_numbers_are_refused() {
    let m = model("jrdb-tiny");
    let base = scene_json(&m, 2).to_string();
    // JSON has no NaN/Infinity tokens; numbers beyond float64 are out of range.
    for token in [
        "NaN",
        "-NaN",
        "Infinity",
        "-Infinity",
        "inf",
        "1e400",
        "-1e400",
    ] {
        let text = base.replacen("[1.4,0.0]", &format!("[{token},0.0]"), 1);
        assert_ne!(text, base);
        refused_at(&m, &text, "", "not valid JSON");
    }
    // Finite in float64, infinite in float32.
    for token in ["1e39", "-1e39", "3.5e38"] {
        let text = base.replacen("[1.4,0.0]", &format!("[{token},0.0]"), 1);
        refused_at(&m, &text, "agents[0].trajectory[1]", "overflows float32");
        let text = edited(&m, 2, |v| {
            v["agents"][1]["box_2d"][8][3] = serde_json::from_str(token).unwrap()
        });
        refused_at(&m, &text, "agents[1].box_2d[8]", "overflows float32");
    }
    // Large but representable numbers are accepted (integers beyond u64 too).
    for token in ["3.4e38", "1e30", "100000000000000000000000", "-1e-320"] {
        let text = base.replacen("[1.4,0.0]", &format!("[{token},0.0]"), 1);
        parse(&m, &text).unwrap_or_else(|e| panic!("{token}: {e}"));
    }
}

#[test]
fn non_numeric_values_are_refused() {
    let m = model("jrdb-tiny");
    for (value, shown) in [
        (json!("1.0"), "\"1.0\""),
        (json!(true), "true"),
        (Value::Null, "null"),
        (json!([1.0]), "[1.0]"),
        (json!({"x": 1}), "{\"x\":1}"),
    ] {
        let text = edited(&m, 1, |v| {
            v["agents"][0]["trajectory"][5][1] = value.clone()
        });
        refused_at(
            &m,
            &text,
            "agents[0].trajectory[5]",
            &format!("expected a number, found {shown}"),
        );
    }
}

#[test]
fn a_missing_primary_last_position_is_refused() {
    let m = model("jrdb-tiny");
    let text = edited(&m, 3, |v| v["agents"][0]["trajectory"][8] = Value::Null);
    refused_at(
        &m,
        &text,
        "agents[0].trajectory[8]",
        "the primary agent's last observed position is missing",
    );
    let text = edited(&m, 3, |v| {
        v["agents"][2]["trajectory"][8] = Value::Null;
        v["primary"] = json!(2);
    });
    refused_at(
        &m,
        &text,
        "agents[2].trajectory[8]",
        "last observed position",
    );
    // Another agent's missing last position is fine (it is masked, docs/model.md §4) ...
    let text = edited(&m, 3, |v| v["agents"][2]["trajectory"][8] = Value::Null);
    let scene = parse(&m, &text).unwrap();
    let mut session = m.session(3).unwrap();
    let mut out = vec![[0f64; 2]; 12];
    session.predict(&scene, &mut out).unwrap();
    // ... until it is asked to be the primary.
    match session.predict_agent(&scene, 2, &mut out).unwrap_err() {
        Error::Scene { path, problem } => {
            assert_eq!(path, "agents[2].trajectory[8]");
            assert!(problem.contains("last observed position"), "{problem}");
        }
        other => panic!("expected Scene, got {other}"),
    }
    let mut all = vec![[0f64; 2]; 3 * 12];
    assert!(matches!(
        session.predict_all(&scene, &mut all).unwrap_err(),
        Error::Scene { path, .. } if path == "agents[2].trajectory[8]"
    ));
}

#[test]
fn primary_out_of_range_or_not_an_index_is_refused() {
    let m = model("jrdb-tiny");
    for p in [json!(3), json!(64), json!(18446744073709551615u64)] {
        let text = edited(&m, 3, |v| v["primary"] = p.clone());
        refused_at(
            &m,
            &text,
            "primary",
            &format!("{p} is out of range for a scene of 3 agents"),
        );
    }
    for p in [json!(-1), json!(1.5), json!("0"), json!(1e30), json!([0])] {
        let text = edited(&m, 3, |v| v["primary"] = p.clone());
        refused_at(&m, &text, "primary", "must be a non-negative integer");
    }
    // `null` means the default, 0.
    let text = edited(&m, 3, |v| v["primary"] = Value::Null);
    assert_eq!(parse(&m, &text).unwrap().primary(), 0);
}

#[test]
fn a_cue_the_model_lacks_is_refused() {
    let jrdb = model("jrdb-tiny");
    let jta = model("jta-tiny");
    let traj = model("traj-tiny");
    let full = scene_json(&jta, 2).to_string();
    // jta's scene has every cue; jrdb has no box_3d (the first one met).
    refused_at(
        &jrdb,
        &full,
        "agents[0].box_3d",
        "the model (jrdb preset) has no box_3d cue",
    );
    let text = edited(&jrdb, 1, |v| v["agents"][0]["pose_3d"] = json!([]));
    refused_at(&jrdb, &text, "agents[0].pose_3d", "has no pose_3d cue");
    let text = edited(&traj, 1, |v| v["agents"][0]["box_2d"] = Value::Null);
    refused_at(
        &traj,
        &text,
        "agents[0].box_2d",
        "the model (traj preset) has no box_2d cue",
    );
}

#[test]
fn more_agents_than_the_person_table_or_the_session_is_refused() {
    let m = model("jrdb-tiny");
    assert_eq!(m.config().person_rows, 64);
    let text = scene_json(&m, 65).to_string();
    match parse(&m, &text).unwrap_err() {
        Error::TooManyAgents { agents, max, limit } => {
            assert_eq!((agents, max), (65, 64));
            assert_eq!(limit, "rows of the model's person table");
        }
        other => panic!("expected TooManyAgents, got {other}"),
    }
    // 64 is allowed.
    let scene = parse(&m, &scene_json(&m, 64).to_string()).unwrap();
    let mut out = vec![[0f64; 2]; 12];
    m.session(64).unwrap().predict(&scene, &mut out).unwrap();
    // A session sized for 4 refuses 5; a session larger than the table cannot be made.
    let scene = parse(&m, &scene_json(&m, 5).to_string()).unwrap();
    match m.session(4).unwrap().predict(&scene, &mut out).unwrap_err() {
        Error::TooManyAgents { agents, max, limit } => {
            assert_eq!((agents, max, limit), (5, 4, "session"));
        }
        other => panic!("expected TooManyAgents, got {other}"),
    }
    assert!(matches!(
        m.session(65).err().unwrap(),
        Error::TooManyAgents {
            agents: 65,
            max: 64,
            ..
        }
    ));
    assert!(matches!(
        m.session(0).err().unwrap(),
        Error::InvalidArgument(_)
    ));
    // Built through the API past the table: refused at prediction.
    let mut big = Scene::for_config(m.config());
    for a in 0..65 {
        big.add_agent(&a.to_string());
        big.set_position(a, 8, [a as f64, 0.0]).unwrap();
    }
    assert!(matches!(
        m.session(64).unwrap().predict(&big, &mut out).unwrap_err(),
        Error::TooManyAgents {
            agents: 65,
            max: 64,
            limit: "rows of the model's person table"
        }
    ));
}

#[test]
fn duplicate_and_malformed_ids_are_refused() {
    let m = model("jrdb-tiny");
    let text = edited(&m, 3, |v| v["agents"][2]["id"] = json!("ped-0"));
    refused_at(&m, &text, "agents[2].id", "duplicate id `ped-0`");
    // A number and the same digits as a string are the same id.
    let text = edited(&m, 2, |v| {
        v["agents"][0]["id"] = json!(7);
        v["agents"][1]["id"] = json!("7");
    });
    refused_at(&m, &text, "agents[1].id", "duplicate id `7`");
    // A default id (the index) colliding with a given one.
    let text = edited(&m, 2, |v| {
        v["agents"][0]["id"] = json!("1");
        v["agents"][1].as_object_mut().unwrap().remove("id");
    });
    refused_at(&m, &text, "agents[1].id", "duplicate id `1`");
    for id in [json!(1.5), json!(true), json!({}), json!(["a"])] {
        let text = edited(&m, 2, |v| v["agents"][1]["id"] = id.clone());
        refused_at(&m, &text, "agents[1].id", "must be a string");
    }
}

/// Found by fuzzing (fuzz/regressions/scene_bytes/newline-in-key.json): a
/// key with a newline made a two-line error message. Messages are one line
/// whatever the scene holds; the typed fields keep the text as found.
#[test]
fn control_characters_in_keys_and_ids_stay_on_one_line() {
    let m = model("jrdb-tiny");
    let e = parse(&m, "{\"ag\\nt)\": []}").unwrap_err();
    assert!(
        matches!(&e, Error::Scene { path, .. } if path == "ag\nt)"),
        "{e:?}"
    );
    assert_eq!(
        e.to_string(),
        "invalid scene: ag\\nt): unknown key (expected `agents` and optionally `primary`)"
    );
    let text = edited(&m, 2, |v| {
        v["agents"][0]["id"] = json!("a\r\nb\u{1b}");
        v["agents"][1]["id"] = json!("a\r\nb\u{1b}");
    });
    let e = parse(&m, &text).unwrap_err();
    assert_eq!(
        e.to_string(),
        "invalid scene: agents[1].id: duplicate id `a\\r\\nb\\u{1b}`"
    );
    let text = edited(&m, 1, |v| v["agents"][0]["\nbox"] = json!([]));
    assert!(!parse(&m, &text).unwrap_err().to_string().contains('\n'));
}

#[test]
fn a_reused_scene_is_cleared_by_a_failed_parse() {
    // A parse that fails part-way must not leave a half-filled scene that predicts.
    let m = model("jrdb-tiny");
    let mut scene = Scene::for_config(m.config());
    scene_json::parse_scene(&scene_json(&m, 3).to_string(), m.config(), &mut scene).unwrap();
    let bad = edited(&m, 3, |v| v["agents"][2]["trajectory"][0] = json!("x"));
    assert!(scene_json::parse_scene(&bad, m.config(), &mut scene).is_err());
    let good = scene_json(&m, 1).to_string();
    scene_json::parse_scene(&good, m.config(), &mut scene).unwrap();
    assert_eq!(scene.agents(), 1);
}

// ---------------------------------------------------------------------------
// The Scene / Session API.

#[test]
fn api_values_must_be_finite_and_fit_float32() {
    let m = model("jta-tiny");
    let mut scene = Scene::for_config(m.config());
    let a = scene.add_agent("a");
    for (v, needle) in [
        (f64::NAN, "value NaN is not finite"),
        (f64::INFINITY, "value inf is not finite"),
        (f64::NEG_INFINITY, "value -inf is not finite"),
        (1e39, "value 1e39 overflows float32"),
        (-f64::MAX, "overflows float32"),
    ] {
        let problems = [
            scene.set_position(a, 3, [0.0, v]),
            scene.set_box_3d(a, 3, [v, 0.0, 0.0, 0.0]),
            scene.set_box_2d(a, 3, [0.0, 0.0, 0.0, v]),
            scene.set_joint_3d(a, 3, 21, [0.0, v, 0.0]),
            scene.set_joint_2d(a, 3, 0, [v, 0.0]),
        ];
        for (cue, r) in ["trajectory", "box_3d", "box_2d", "pose_3d", "pose_2d"]
            .iter()
            .zip(problems)
        {
            match r.unwrap_err() {
                Error::Scene { path, problem } => {
                    assert_eq!(path, format!("agent 0 {cue} frame 3"));
                    assert!(problem.contains(needle), "{cue} {v}: {problem}");
                }
                other => panic!("expected Scene, got {other}"),
            }
        }
    }
    // Nothing was stored by the refused calls.
    assert!(!scene.has_last_position(a));
    assert_eq!(scene.given_cues().count(), 0);
}

#[test]
fn api_indices_and_lengths_out_of_range_are_refused() {
    let m = model("jta-tiny");
    let mut scene = Scene::for_config(m.config());
    let scene_err = |r: transmotion::Result<()>| match r.unwrap_err() {
        Error::Scene { problem, .. } => problem,
        other => panic!("expected Scene, got {other}"),
    };
    assert!(
        scene_err(scene.set_position(0, 0, [0.0, 0.0])).contains("agent out of range (0 agents)")
    );
    let a = scene.add_agent("a");
    assert!(scene_err(scene.set_position(a, 9, [0.0, 0.0]))
        .contains("frame out of range (9 observed frames)"));
    assert!(scene_err(scene.set_joint_3d(a, 0, 22, [0.0; 3]))
        .contains("joint 22 out of range (22 joints)"));
    assert!(scene_err(scene.set(Cue::Trajectory, a, 0, 1, &[0.0, 0.0]))
        .contains("joint 1 out of range (1 joints)"));
    assert!(
        scene_err(scene.set(Cue::Box2d, a, 0, 0, &[0.0; 3])).contains("expected 4 values, found 3")
    );
    assert!(scene_err(scene.set(Cue::Pose3d, a, 0, 0, &[])).contains("expected 3 values, found 0"));
    match scene.set_primary(1).unwrap_err() {
        Error::Scene { path, problem } => {
            assert_eq!(path, "primary");
            assert!(problem.contains("1 is out of range for a scene of 1 agents"));
        }
        other => panic!("{other}"),
    }
    // Ids and last positions of agents that do not exist: no panic.
    assert_eq!(scene.id(5), "");
    assert!(!scene.has_last_position(5));
    let mut degenerate = Scene::new(0, 0);
    degenerate.add_agent("x");
    assert!(!degenerate.has_last_position(0));
}

#[test]
fn api_scenes_that_do_not_fit_the_model_or_session_are_refused() {
    let jrdb = model("jrdb-tiny");
    let traj = model("traj-tiny");
    let mut session = jrdb.session(4).unwrap();
    let mut out = vec![[0f64; 2]; 12];
    let scene_err = |e: Error| match e {
        Error::Scene { path, problem } => (path, problem),
        other => panic!("expected Scene, got {other}"),
    };

    let empty = Scene::for_config(jrdb.config());
    let (path, problem) = scene_err(session.predict(&empty, &mut out).unwrap_err());
    assert_eq!(path, "agents");
    assert!(problem.contains("no agents"));

    // Shaped for another model (8 frames).
    let mut other = Scene::for_config(traj.config());
    other.add_agent("a");
    other.set_position(0, 7, [0.0, 0.0]).unwrap();
    let (_, problem) = scene_err(session.predict(&other, &mut out).unwrap_err());
    assert!(
        problem.contains("shaped for 8 observed frames and 22 joints, the model has 9 and 22"),
        "{problem}"
    );

    // A cue the model lacks, set through the API.
    let mut scene = Scene::for_config(jrdb.config());
    scene.add_agent("a");
    scene.set_position(0, 8, [1.0, 2.0]).unwrap();
    scene.set_joint_3d(0, 8, 0, [0.0, 0.0, 0.0]).unwrap();
    let (path, problem) = scene_err(session.predict(&scene, &mut out).unwrap_err());
    assert_eq!(path, "pose_3d");
    assert!(problem.contains("has no pose_3d cue"), "{problem}");
    // Declared only (every value missing) is the same.
    let mut scene = Scene::for_config(jrdb.config());
    scene.add_agent("a");
    scene.set_position(0, 8, [1.0, 2.0]).unwrap();
    scene.declare_cue(Cue::Box3d);
    assert_eq!(
        scene_err(session.predict(&scene, &mut out).unwrap_err()).0,
        "box_3d"
    );

    // The primary's last position missing; an agent index out of range.
    let mut scene = Scene::for_config(jrdb.config());
    scene.add_agent("a");
    scene.set_position(0, 7, [1.0, 2.0]).unwrap();
    assert_eq!(
        scene_err(session.predict(&scene, &mut out).unwrap_err()).0,
        "agents[0].trajectory[8]"
    );
    scene.set_position(0, 8, [1.0, 2.0]).unwrap();
    let (path, problem) = scene_err(session.predict_agent(&scene, 1, &mut out).unwrap_err());
    assert_eq!(path, "primary");
    assert!(problem.contains("1 is out of range for a scene of 1 agents"));

    // Output slices too short.
    let mut short = vec![[0f64; 2]; 11];
    for e in [
        session.predict(&scene, &mut short).unwrap_err(),
        session.predict_all(&scene, &mut short).unwrap_err(),
        session
            .predict_batch(&[scene.clone(), scene.clone()], &mut out)
            .unwrap_err(),
    ] {
        match e {
            Error::InvalidArgument(msg) => assert!(msg.contains("output holds"), "{msg}"),
            other => panic!("expected InvalidArgument, got {other}"),
        }
    }
    // A batch with one bad scene fails naming that scene's problem.
    let mut two = vec![[0f64; 2]; 24];
    assert!(matches!(
        session.predict_batch(&[scene.clone(), empty], &mut two).unwrap_err(),
        Error::Scene { path, .. } if path == "agents"
    ));
}

// ---------------------------------------------------------------------------
// No NaN or Inf ever comes out.

/// Every agent of `scene` predicted: a finite result or `NonFiniteOutput` for that agent.
#[track_caller]
fn finite_or_typed(model: &Model, scene: &Scene) -> (usize, usize) {
    let c = model.config();
    let mut session = model.session(scene.agents()).unwrap();
    let mut out = vec![[0f64; 2]; c.t_pred];
    let (mut finite, mut refused) = (0, 0);
    for agent in 0..scene.agents() {
        match session.predict_agent(scene, agent, &mut out) {
            Ok(()) => {
                assert!(
                    out.iter().flatten().all(|v| v.is_finite()),
                    "agent {agent}: {out:?}"
                );
                finite += 1;
            }
            Err(Error::NonFiniteOutput { agent: a }) => {
                assert_eq!(a, agent);
                refused += 1;
            }
            Err(other) => panic!("agent {agent}: unexpected error {other}"),
        }
    }
    (finite, refused)
}

fn set_everything(scene: &mut Scene, model: &Model, a: usize, value: impl Fn(usize, usize) -> f64) {
    let c = model.config();
    for t in 0..c.t_obs {
        scene
            .set_position(a, t, [value(t, 0), value(t, 1)])
            .unwrap();
        for &cue in &c.cues {
            if cue == Cue::Trajectory {
                continue;
            }
            let joints = if cue.is_pose() { c.joints } else { 1 };
            for j in 0..joints {
                let v: Vec<f64> = (0..cue.channels()).map(|ch| value(t, ch + j)).collect();
                scene.set(cue, a, t, j, &v).unwrap();
            }
        }
    }
}

#[test]
fn huge_finite_inputs_never_give_nan() {
    let mut totals = (0, 0);
    for name in ["jrdb-tiny", "jta-tiny", "traj-tiny"] {
        let m = model(name);
        let c = m.config().clone();
        for magnitude in [1e6, 1e15, 1e30, 1e38, 3.4e38] {
            // Agents far apart and far from each other's origin: the normalised
            // differences reach 2 × magnitude, past float32 for the largest.
            let mut scene = Scene::for_config(&c);
            for a in 0..4 {
                scene.add_agent(&a.to_string());
                let sign = if a % 2 == 0 { 1.0 } else { -1.0 };
                set_everything(&mut scene, &m, a, |t, ch| {
                    sign * magnitude * if (t + ch + a) % 3 == 0 { 1.0 } else { 0.5 }
                });
            }
            let r = finite_or_typed(&m, &scene);
            totals = (totals.0 + r.0, totals.1 + r.1);
            // One huge agent among ordinary ones.
            let mut scene = Scene::for_config(&c);
            for a in 0..3 {
                scene.add_agent(&a.to_string());
                set_everything(&mut scene, &m, a, |t, ch| {
                    if a == 2 {
                        magnitude * ((t % 3) as f64 - 1.0)
                    } else {
                        0.4 * t as f64 + ch as f64
                    }
                });
            }
            let r = finite_or_typed(&m, &scene);
            totals = (totals.0 + r.0, totals.1 + r.1);
        }
    }
    // Both outcomes occur: the check is exercised, and finite results are not refused.
    assert!(totals.0 > 0 && totals.1 > 0, "{totals:?}");
}

#[test]
fn huge_inputs_through_json_never_give_nan() {
    let m = model("jrdb-tiny");
    let mut session = m.session(2).unwrap();
    let mut out = vec![[0f64; 2]; 12];
    for token in ["1e30", "-3.4e38", "3.4e38"] {
        let text = edited(&m, 2, |v| {
            v["agents"][1]["trajectory"][0] =
                serde_json::from_str(&format!("[{token}, {token}]")).unwrap();
            v["agents"][0]["box_2d"][3] =
                serde_json::from_str(&format!("[{token}, 0, 0, {token}]")).unwrap();
        });
        let scene = parse(&m, &text).unwrap();
        match session.predict(&scene, &mut out) {
            Ok(()) => assert!(out.iter().flatten().all(|v| v.is_finite())),
            Err(e) => assert!(matches!(e, Error::NonFiniteOutput { agent: 0 }), "{e}"),
        }
    }
}

/// `Scene::get` reads back what `Scene::set` stored, and is None (never a
/// panic) for a missing point or any index out of range.
#[test]
fn scene_get_reads_back_points_and_none_out_of_range() {
    let mut scene = Scene::new(3, 2);
    let a = scene.add_agent("a");
    scene.set_position(a, 1, [1.5, -2.0]).unwrap();
    scene.set_joint_3d(a, 2, 1, [0.1, 0.2, 0.3]).unwrap();
    assert_eq!(scene.get(Cue::Trajectory, a, 1, 0), Some(&[1.5, -2.0][..]));
    assert_eq!(scene.get(Cue::Pose3d, a, 2, 1), Some(&[0.1, 0.2, 0.3][..]));
    assert_eq!(scene.get(Cue::Trajectory, a, 0, 0), None, "never set");
    assert_eq!(scene.get(Cue::Box2d, a, 0, 0), None, "a cue not given");
    assert_eq!(
        scene.get(Cue::Trajectory, 1, 1, 0),
        None,
        "agent out of range"
    );
    assert_eq!(
        scene.get(Cue::Trajectory, a, 3, 0),
        None,
        "frame out of range"
    );
    assert_eq!(
        scene.get(Cue::Trajectory, a, 1, 1),
        None,
        "a trajectory has no joint 1"
    );
    assert_eq!(scene.get(Cue::Pose3d, a, 2, 2), None, "joint out of range");
}
