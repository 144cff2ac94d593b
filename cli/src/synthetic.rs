//! A synthetic scene with every requested cue present: what `transmotion
//! bench`, the criterion benches and `benches/compare.py` time.

use transmotion::{Config, Cue, Result, Scene};

/// `n` agents walking in parallel lines (0.4 m a frame), with each cue of
/// `cues` the model has filled in for every frame and joint.
pub fn scene(c: &Config, n: usize, cues: &[Cue]) -> Result<Scene> {
    let mut scene = Scene::for_config(c);
    for a in 0..n {
        let agent = scene.add_agent(&format!("agent-{a}"));
        let (x0, y0) = (a as f64 * 0.7, (a % 5) as f64 * 1.1);
        for t in 0..c.t_obs {
            let (x, y) = (x0 + 0.4 * t as f64, y0 + 0.05 * t as f64);
            scene.set_position(agent, t, [x, y])?;
            for &cue in cues {
                match cue {
                    Cue::Trajectory => {}
                    Cue::Box3d => scene.set_box_3d(agent, t, [1.7, 0.6, 0.5, 0.1 * t as f64])?,
                    Cue::Box2d => {
                        scene.set_box_2d(agent, t, [300.0 + 10.0 * t as f64, 200.0, 60.0, 160.0])?
                    }
                    Cue::Pose3d | Cue::Pose2d => {
                        for j in 0..c.joints {
                            let v = [x + 0.01 * j as f64, y - 0.02 * j as f64, 0.08 * j as f64];
                            scene.set(cue, agent, t, j, &v[..cue.channels()])?;
                        }
                    }
                }
            }
        }
    }
    Ok(scene)
}
