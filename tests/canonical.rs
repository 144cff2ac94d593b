//! A canonical-heading model (`canonical_heading = true` in its metadata) is
//! rotation-equivariant: turning a whole scene about any point turns its
//! prediction the same way, up to float32 rounding. A plain model is not, so
//! the check can fail. (That the engine computes the reference's numbers for
//! such a model is the golden test's `traj-canonical` fixture.)

mod common;

use common::*;
use transmotion::{Cue, Model, Scene};

/// Every case's scene of `fixture` turned by `angle` about `centre`.
fn turned(scene: &Scene, angle: f64, centre: [f64; 2]) -> Scene {
    let (c, s) = (angle.cos(), angle.sin());
    let mut out = scene.clone();
    for agent in 0..scene.agents() {
        for frame in 0..scene.t_obs() {
            if let Some(p) = scene.get(Cue::Trajectory, agent, frame, 0) {
                let (x, y) = (p[0] - centre[0], p[1] - centre[1]);
                out.set_position(
                    agent,
                    frame,
                    [centre[0] + c * x - s * y, centre[1] + s * x + c * y],
                )
                .unwrap();
            }
        }
    }
    out
}

/// Largest distance, in metres, between the turned prediction of each case
/// and the prediction of its turned scene.
fn worst_equivariance_error(fixture: &str) -> f64 {
    let f = CaseFile::read(&fixtures_dir().join(format!("{fixture}.cases.safetensors")));
    let model = Model::load(fixtures_dir().join(f.weights_name())).unwrap();
    let config = model.config().clone();
    let mut session = model.session(64).unwrap();
    let (angle, centre) = (2.1f64, [3.0, -7.5]);
    let (c, s) = (angle.cos(), angle.sin());
    let mut worst = 0f64;
    for case in f.cases() {
        let scene = f.scene(&case, &config);
        // Without the primary's step into its last frame there is no heading
        // to turn by (the `heading_missing` case).
        if scene
            .get(Cue::Trajectory, case.primary, config.t_obs - 2, 0)
            .is_none()
        {
            continue;
        }
        let mut a = vec![[0f64; 2]; config.t_pred];
        let mut b = a.clone();
        session.predict_agent(&scene, case.primary, &mut a).unwrap();
        session
            .predict_agent(&turned(&scene, angle, centre), case.primary, &mut b)
            .unwrap();
        for (p, q) in a.iter().zip(&b) {
            let (x, y) = (p[0] - centre[0], p[1] - centre[1]);
            let want = [centre[0] + c * x - s * y, centre[1] + s * x + c * y];
            worst = worst.max(((q[0] - want[0]).powi(2) + (q[1] - want[1]).powi(2)).sqrt());
        }
    }
    worst
}

#[test]
fn a_canonical_heading_model_is_rotation_equivariant_and_a_plain_one_is_not() {
    let canonical = worst_equivariance_error("traj-canonical");
    let plain = worst_equivariance_error("traj-tiny");
    println!("worst equivariance error: canonical {canonical:.2e} m, plain {plain:.2e} m");
    assert!(canonical < 1e-4, "canonical-heading model: {canonical} m");
    assert!(
        plain > 1e-3,
        "the plain model came out equivariant ({plain} m): the check cannot fail"
    );
}
