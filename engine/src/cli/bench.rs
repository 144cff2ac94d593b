//! `transmotion bench`: times `predict` on a synthetic scene; the last line is
//! exactly `median_us=<float> p99_us=<float>`.

use super::{usage_error, Failure, Options};
use std::time::Instant;
use transmotion::{Cue, Scene};

pub(crate) fn run(o: &Options) -> Result<(), Failure> {
    let n = o
        .agents
        .ok_or_else(|| usage_error("bench needs --agents N"))?;
    let model = o.model()?;
    let c = model.config();
    let cues: Vec<Cue> = match &o.cues {
        None => c.cues.clone(),
        Some(list) => {
            let mut cues = Vec::new();
            for name in list.split(',').map(str::trim) {
                let cue = Cue::from_name(name)
                    .ok_or_else(|| usage_error(format!("unknown cue `{name}`")))?;
                if !c.has_cue(cue) {
                    return Err(format!(
                        "the model ({} preset) has no {} cue",
                        c.preset,
                        cue.name()
                    )
                    .into());
                }
                cues.push(cue);
            }
            cues
        }
    };
    let scene = synthetic_scene(c, n, &cues)?;
    let mut session = model.session_with_threads(n, o.threads)?;
    let mut future = vec![[0f32; 2]; c.t_pred];
    let warmup = (o.iters / 10).clamp(3, 50);
    for _ in 0..warmup {
        session.predict(&scene, &mut future)?;
    }
    let mut times = Vec::with_capacity(o.iters);
    for _ in 0..o.iters {
        let start = Instant::now();
        session.predict(&scene, &mut future)?;
        times.push(start.elapsed().as_secs_f64() * 1e6);
    }
    times.sort_by(f64::total_cmp);
    let pick = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
    let cue_names: Vec<&str> = cues.iter().map(|c| c.name()).collect();
    println!(
        "{} agents · cues {} · {} threads · {} iterations after {} warm-up",
        n,
        cue_names.join(","),
        session.threads(),
        o.iters,
        warmup
    );
    println!(
        "min_us={:.1} mean_us={:.1} max_us={:.1}",
        times[0],
        times.iter().sum::<f64>() / times.len() as f64,
        times[times.len() - 1]
    );
    println!("median_us={:.1} p99_us={:.1}", pick(0.5), pick(0.99));
    Ok(())
}

/// N agents walking in parallel lines with every requested cue present.
fn synthetic_scene(c: &transmotion::Config, n: usize, cues: &[Cue]) -> transmotion::Result<Scene> {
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
