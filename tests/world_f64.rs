//! World coordinates in float64 at every boundary (docs/model.md §4, §9): a
//! real scene moved to map scale (UTM: easting ~5e5 m, northing ~5e6 m)
//! predicts its unmoved prediction plus the shift, to within 1e-5 m, for
//! every agent as the primary. The model runs on coordinates relative to the
//! primary's last position, so only float64 in and out can keep that; a
//! float32 world position near 5e6 m is a multiple of 0.5 m. The C API
//! (`capi/tests/world_f64.rs`) and the CLI (`cli/tests/world_f64.rs`) are
//! checked the same way.

mod common;

use transmotion::{json, Cue, Model, Scene};

/// The map-scale shift, metres.
const SHIFT: [f64; 2] = [5e5, 5e6];
/// The largest error allowed, metres.
const TOLERANCE: f64 = 1e-5;

/// The shipped models' real scenes: (weights, scene JSON).
const CASES: [(&str, &str); 2] = [
    (
        "weights/eth-ucy-eth.safetensors",
        "examples/eth-354-ped-126.json",
    ),
    (
        "weights/eth-ucy-zara1.safetensors",
        "examples/zara1-36-ped-8.json",
    ),
];

/// `scene` with every present position moved by `shift`.
fn shifted(scene: &Scene, shift: [f64; 2]) -> Scene {
    let mut out = Scene::new(scene.t_obs(), scene.joints());
    for a in 0..scene.agents() {
        out.add_agent(scene.id(a));
        for t in 0..scene.t_obs() {
            if let Some(v) = scene.get(Cue::Trajectory, a, t, 0) {
                out.set_position(a, t, [v[0] + shift[0], v[1] + shift[1]])
                    .unwrap();
            }
        }
    }
    out.set_primary(scene.primary()).unwrap();
    out
}

/// The largest |got - (base + shift)| over every coordinate.
fn worst(got: &[[f64; 2]], base: &[[f64; 2]], shift: [f64; 2]) -> f64 {
    got.iter()
        .zip(base)
        .flat_map(|(g, b)| {
            [
                (g[0] - (b[0] + shift[0])).abs(),
                (g[1] - (b[1] + shift[1])).abs(),
            ]
        })
        .fold(0.0, f64::max)
}

#[test]
fn a_scene_at_map_scale_predicts_the_shifted_prediction() {
    let root = common::root();
    for (weights, scene_file) in CASES {
        let model = Model::load(root.join(weights)).unwrap();
        let c = model.config();
        let text = std::fs::read_to_string(root.join(scene_file)).unwrap();
        let mut scene = Scene::for_config(c);
        json::parse_scene(&text, c, &mut scene).unwrap();
        let n = scene.agents();
        let mut session = model.session(n).unwrap();
        // Every agent with a last position, as the primary.
        let primaries: Vec<usize> = (0..n).filter(|&a| scene.has_last_position(a)).collect();
        assert!(primaries.len() >= 2, "{scene_file}: {primaries:?}");

        let far = shifted(&scene, SHIFT);
        let (mut base, mut got) = (vec![[0f64; 2]; c.t_pred], vec![[0f64; 2]; c.t_pred]);
        let (mut worst_f64, mut worst_f32) = (0f64, 0f64);
        for &a in &primaries {
            session.predict_agent(&scene, a, &mut base).unwrap();
            session.predict_agent(&far, a, &mut got).unwrap();
            worst_f64 = worst_f64.max(worst(&got, &base, SHIFT));
            // The same positions through float32, as a float32 boundary
            // would give them: the check below must see the difference.
            let rounded: Vec<[f64; 2]> = got
                .iter()
                .map(|p| [p[0] as f32 as f64, p[1] as f32 as f64])
                .collect();
            worst_f32 = worst_f32.max(worst(&rounded, &base, SHIFT));
        }
        println!(
            "{scene_file}: {} primaries shifted by {SHIFT:?} m: largest error {worst_f64:.3e} m \
             (float64 output), {worst_f32:.3e} m (the same rounded to float32)",
            primaries.len()
        );
        assert!(
            worst_f64 <= TOLERANCE,
            "{scene_file}: shifted prediction off by {worst_f64:e} m"
        );
        assert!(
            worst_f32 > TOLERANCE,
            "{scene_file}: float32 rounding ({worst_f32:e} m) should fail this check"
        );

        // predict_all and predict_batch keep float64 too.
        let mut all = vec![[0f64; 2]; n * c.t_pred];
        let mut all_far = vec![[0f64; 2]; n * c.t_pred];
        let ok: Vec<bool> = (0..n).map(|a| scene.has_last_position(a)).collect();
        if ok.iter().all(|&b| b) {
            session.predict_all(&scene, &mut all).unwrap();
            session.predict_all(&far, &mut all_far).unwrap();
            assert!(worst(&all_far, &all, SHIFT) <= TOLERANCE);
        }
        let batch: Vec<Scene> = primaries
            .iter()
            .map(|&a| {
                let mut s = far.clone();
                s.set_primary(a).unwrap();
                s
            })
            .collect();
        let mut out = vec![[0f64; 2]; batch.len() * c.t_pred];
        session.predict_batch(&batch, &mut out).unwrap();
        for (k, &a) in primaries.iter().enumerate() {
            session.predict_agent(&scene, a, &mut base).unwrap();
            let w = worst(&out[k * c.t_pred..(k + 1) * c.t_pred], &base, SHIFT);
            assert!(w <= TOLERANCE, "{scene_file}: batch {k}: {w:e} m");
        }
    }
}

/// Near the origin nothing changes: the float64 prediction rounded to
/// float32 is the float32 one (what the golden fixtures hold).
#[test]
fn the_unshifted_prediction_is_the_float32_one_widened() {
    let root = common::root();
    let (weights, scene_file) = CASES[0];
    let model = Model::load(root.join(weights)).unwrap();
    let c = model.config();
    let text = std::fs::read_to_string(root.join(scene_file)).unwrap();
    let mut scene = Scene::for_config(c);
    json::parse_scene(&text, c, &mut scene).unwrap();
    let mut session = model.session(scene.agents()).unwrap();
    let mut out = vec![[0f64; 2]; c.t_pred];
    session.predict(&scene, &mut out).unwrap();
    // Every position is f64(pred) + origin with |origin| ~ 10 m: finite and
    // within a float32 ulp of its float32 rounding.
    for p in out.iter().flatten() {
        assert!(p.is_finite());
        assert!((*p as f32 as f64 - p).abs() <= 1e-6, "{p}");
    }
}
