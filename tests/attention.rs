//! Attention maps (`Session::predict_with_attention`) against the reference:
//! `tests/fixtures/attention.maps.safetensors` holds, per case, PyTorch's
//! per-head attention probabilities of the primary's queries in every CMT and
//! ST layer (`converter/fixtures.py::write_attention_fixture`). Also: rows sum
//! to 1, the prediction is bit for bit the plain one, nothing allocates.

mod common;

use common::counting::{self, allocations};
use common::*;
use transmotion::{AttentionMaps, Cue, Model};

/// Attention probabilities: the forward pass's own float32 softmax (its
/// polynomial exponential, each row scaled by 1/sum), from activations that
/// agree with the reference within ACTIVATIONS. Probabilities are at most 1,
/// so the absolute part is what counts: worst measured 2.6e-7 (jrdb-full,
/// real widths), 1.8e-7 (jrdb-tiny).
const ATTENTION: Tolerance = Tolerance {
    name: "ATTENTION",
    abs: 2e-6,
    rel: 1e-5,
};
/// A softmax row's sum: each value `e_j · (1/Σe)` rounded to f32.
const ROW_SUM: f32 = 1e-5;

#[global_allocator]
static GLOBAL: counting::Counting = counting::Counting;

/// Scene index of the agent at model index `m` when `primary` goes first.
fn scene_agent(m: usize, primary: usize) -> usize {
    match m {
        0 => primary,
        m if m <= primary => m - 1,
        m => m,
    }
}

fn attention_file() -> CaseFile {
    CaseFile::read(&fixtures_dir().join("attention.maps.safetensors"))
}

fn weights_of(file: &CaseFile, case: &str) -> String {
    let list: serde_json::Value = serde_json::from_str(&file.metadata["cases"]).unwrap();
    list.as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == case)
        .and_then(|c| c["weights"].as_str())
        .unwrap()
        .to_string()
}

#[test]
fn attention_matches_the_reference() {
    let file = attention_file();
    let cases = file.cases();
    assert!(
        cases.len() >= 3,
        "attention fixture has {} cases",
        cases.len()
    );
    let mut failures = Vec::new();
    for case in &cases {
        let c = &case.name;
        let model = Model::load(fixtures_dir().join(weights_of(&file, c))).unwrap();
        let cfg = model.config();
        let scene = file.scene(case, cfg);
        let mut session = model.session(case.agents).unwrap();
        let mut maps = AttentionMaps::new(&model, case.agents).unwrap();
        let mut out = vec![[0f64; 2]; cfg.t_pred];
        session
            .predict_with_attention(&scene, case.primary, &mut out, &mut maps)
            .unwrap();
        let mut plain = vec![[0f64; 2]; cfg.t_pred];
        session
            .predict_agent(&scene, case.primary, &mut plain)
            .unwrap();
        assert_eq!(
            out, plain,
            "{c}: the traced prediction differs from the plain one"
        );
        if let Err(e) = compare(
            &format!("{c}.prediction"),
            &flatten(&out),
            &file.expect(&format!("{c}.prediction")).1,
            PREDICTION_M,
        ) {
            failures.push(e);
        }

        let (t, s, n, h) = (cfg.t_total(), cfg.seq_len(), case.agents, cfg.num_heads);
        assert_eq!((maps.agents(), maps.primary()), (n, case.primary));
        let (shape, want) = file.expect(&format!("{c}.cmt_attention"));
        assert_eq!(shape, &[cfg.num_layers_local, h, t, s]);
        let mut worst = 0f32;
        for layer in 0..cfg.num_layers_local {
            for head in 0..h {
                let got = maps.cmt(layer, head).unwrap();
                let at = (layer * h + head) * t * s;
                match compare(
                    &format!("{c}.cmt_attention[{layer}][{head}]"),
                    got,
                    &want[at..at + t * s],
                    ATTENTION,
                ) {
                    Ok(w) => worst = worst.max(w),
                    Err(e) => failures.push(e),
                }
            }
        }
        let (shape, want) = file.expect(&format!("{c}.st_attention"));
        assert_eq!(shape, &[cfg.num_layers_global, h, t, n * t]);
        for layer in 0..cfg.num_layers_global {
            for head in 0..h {
                let got = maps.st(layer, head).unwrap();
                let agents = maps.st_agents(layer, head).unwrap();
                let at = (layer * h + head) * t * n * t;
                // The reference is in model order (primary first); the maps in scene order.
                let mut reordered = vec![0f32; t * n * t];
                let mut sums = vec![0f32; t * n];
                for row in 0..t {
                    for m in 0..n {
                        let a = scene_agent(m, case.primary);
                        let src = &want[at + row * n * t + m * t..][..t];
                        reordered[row * n * t + a * t..][..t].copy_from_slice(src);
                        sums[row * n + a] = src.iter().map(|&p| p as f64).sum::<f64>() as f32;
                    }
                }
                let what = format!("{c}.st_attention[{layer}][{head}]");
                match compare(&what, got, &reordered, ATTENTION) {
                    Ok(w) => worst = worst.max(w),
                    Err(e) => failures.push(e),
                }
                if let Err(e) = compare(&format!("{what} per agent"), agents, &sums, ATTENTION) {
                    failures.push(e);
                }
            }
        }
        eprintln!("{c}: worst |attention - reference| {worst:e}");
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn rows_sum_to_one_and_summaries_add_up() {
    let file = attention_file();
    for case in file.cases() {
        let model = Model::load(fixtures_dir().join(weights_of(&file, &case.name))).unwrap();
        let cfg = model.config();
        let scene = file.scene(&case, cfg);
        let mut session = model.session(case.agents + 2).unwrap();
        let mut maps = AttentionMaps::new(&model, case.agents + 2).unwrap();
        let mut out = vec![[0f64; 2]; cfg.t_pred];
        for agent in 0..case.agents {
            if !scene.has_last_position(agent) {
                continue;
            }
            session
                .predict_with_attention(&scene, agent, &mut out, &mut maps)
                .unwrap();
            let (t, n) = (cfg.t_total(), case.agents);
            for head in 0..cfg.num_heads {
                for layer in 0..cfg.num_layers_local {
                    let map = maps.cmt(layer, head).unwrap();
                    assert_eq!(map.len(), t * cfg.seq_len());
                    for row in map.chunks_exact(cfg.seq_len()) {
                        let sum: f32 = row.iter().sum();
                        assert!(
                            (sum - 1.0).abs() < ROW_SUM,
                            "{}: CMT row sums to {sum}",
                            case.name
                        );
                        assert!(row.iter().all(|&p| (0.0..=1.0).contains(&p)));
                    }
                }
                for layer in 0..cfg.num_layers_global {
                    let map = maps.st(layer, head).unwrap();
                    let per_agent = maps.st_agents(layer, head).unwrap();
                    assert_eq!((map.len(), per_agent.len()), (t * n * t, t * n));
                    for (row, agents) in map.chunks_exact(n * t).zip(per_agent.chunks_exact(n)) {
                        let sum: f32 = row.iter().sum();
                        assert!(
                            (sum - 1.0).abs() < ROW_SUM,
                            "{}: ST row sums to {sum}",
                            case.name
                        );
                        let sum: f32 = agents.iter().sum();
                        assert!(
                            (sum - 1.0).abs() < ROW_SUM,
                            "{}: per-agent row sums to {sum}",
                            case.name
                        );
                        for (a, &p) in agents.iter().enumerate() {
                            let direct: f32 = row[a * t..(a + 1) * t].iter().sum();
                            assert!((p - direct).abs() < 1e-6);
                        }
                    }
                }
            }
            // temporal(): the latent-query rows' mean over heads on trajectory tokens 0..t_obs
            let last = cfg.num_layers_local - 1;
            let mut temporal = vec![0f32; cfg.t_obs];
            maps.temporal(last, &mut temporal).unwrap();
            for (frame, &v) in temporal.iter().enumerate() {
                let mut want = 0f64;
                for head in 0..cfg.num_heads {
                    let map = maps.cmt(last, head).unwrap();
                    for q in cfg.t_obs..t {
                        want += map[q * cfg.seq_len() + frame] as f64;
                    }
                }
                want /= (cfg.num_heads * cfg.t_pred) as f64;
                assert!(
                    (v as f64 - want).abs() < 1e-6,
                    "temporal[{frame}] {v} vs {want}"
                );
            }
            if cfg.has_cue(Cue::Pose3d) {
                let mut joints = vec![0f32; cfg.joints];
                maps.keypoints(last, Cue::Pose3d, &mut joints).unwrap();
                assert!(joints.iter().all(|&v| v > 0.0));
                let range = maps.cue_tokens(Cue::Pose3d).unwrap();
                assert_eq!(range.len(), cfg.t_obs * cfg.joints);
            } else {
                assert!(maps.keypoints(last, Cue::Pose3d, &mut [0.0; 22]).is_err());
            }
            assert!(maps.temporal(last, &mut [0.0; 3]).is_err());
            assert!(maps.cmt(cfg.num_layers_local, 0).is_none());
            assert!(maps.st(0, cfg.num_heads).is_none());
        }
    }
}

#[test]
fn attention_maps_check_their_inputs_and_do_not_allocate() {
    let file = attention_file();
    let case = file.cases().into_iter().next().unwrap();
    let model = Model::load(fixtures_dir().join(weights_of(&file, &case.name))).unwrap();
    let cfg = model.config();
    let scene = file.scene(&case, cfg);
    let mut session = model.session(case.agents).unwrap();
    let mut out = vec![[0f64; 2]; cfg.t_pred];

    assert!(AttentionMaps::new(&model, 0).is_err());
    let mut small = AttentionMaps::new(&model, case.agents - 1).unwrap();
    assert!(small.cmt(0, 0).is_none(), "no maps before a prediction");
    let err = session
        .predict_with_attention(&scene, case.primary, &mut out, &mut small)
        .unwrap_err();
    assert!(err.to_string().contains("attention maps"), "{err}");
    let other = Model::load(fixtures_dir().join("jrdb-full.weights.safetensors")).unwrap();
    let mut foreign = AttentionMaps::new(&other, case.agents).unwrap();
    assert!(session
        .predict_with_attention(&scene, case.primary, &mut out, &mut foreign)
        .is_err());

    let mut maps = AttentionMaps::new(&model, case.agents).unwrap();
    session
        .predict_with_attention(&scene, case.primary, &mut out, &mut maps)
        .unwrap(); // warm-up: the GEMM's per-thread buffer
    let count = allocations(|| {
        session
            .predict_with_attention(&scene, case.primary, &mut out, &mut maps)
            .unwrap();
    });
    assert_eq!(count, 0, "predict_with_attention allocated {count} times");
    // A failed prediction leaves no stale maps behind.
    assert!(session
        .predict_with_attention(&scene, case.agents, &mut out, &mut maps)
        .is_err());
    assert!(maps.cmt(0, 0).is_none());
    assert_eq!(maps.agents(), 0);
}

#[test]
fn attention_json_has_every_map() {
    let file = attention_file();
    let case = &file.cases()[1];
    let model = Model::load(fixtures_dir().join(weights_of(&file, &case.name))).unwrap();
    let cfg = model.config();
    let scene = file.scene(case, cfg);
    let mut session = model.session(case.agents).unwrap();
    let mut maps = AttentionMaps::new(&model, case.agents).unwrap();
    let mut out = vec![[0f64; 2]; cfg.t_pred];
    session
        .predict_with_attention(&scene, case.primary, &mut out, &mut maps)
        .unwrap();
    let mut text = String::new();
    transmotion_cli::json::write_attention(&mut text, &maps, &scene);
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let (t, n) = (cfg.t_total(), case.agents);
    assert_eq!(v["agent"], case.primary);
    assert_eq!(v["id"], scene.id(case.primary));
    assert_eq!(v["cmt"].as_array().unwrap().len(), cfg.num_layers_local);
    assert_eq!(v["cmt"][0].as_array().unwrap().len(), cfg.num_heads);
    assert_eq!(v["cmt"][0][0].as_array().unwrap().len(), t);
    assert_eq!(v["cmt"][0][0][0].as_array().unwrap().len(), cfg.seq_len());
    assert_eq!(v["st"][1][0][t - 1].as_array().unwrap().len(), n * t);
    assert_eq!(v["st_agents"][0][1][0].as_array().unwrap().len(), n);
    assert_eq!(v["temporal"].as_array().unwrap().len(), cfg.t_obs);
    assert_eq!(v["cmt_tokens"][1]["cue"], "box_2d");
    let x = v["st"][1][1][3][5].as_f64().unwrap() as f32;
    assert_eq!(x, maps.st(1, 1).unwrap()[3 * n * t + 5]);
}
