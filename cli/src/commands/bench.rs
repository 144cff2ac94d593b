//! `transmotion bench`: times `predict` on a synthetic scene; the last line is
//! exactly `median_us=<float> p99_us=<float>`.

use super::{usage_error, Failure, Options};
use std::time::Instant;
use transmotion::Cue;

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
    let scene = transmotion_cli::synthetic::scene(c, n, &cues)?;
    let mut session = model.session_with_threads(n, o.threads)?;
    let (plan, origin) = super::planning::decide(&mut session)?;
    let mut future = vec![[0f64; 2]; c.t_pred];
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
        "{} agents · cues {} · {} threads · {} kernels · {} iterations after {} warm-up",
        n,
        cue_names.join(","),
        session.threads(),
        transmotion_kernels::kernel_path(),
        o.iters,
        warmup
    );
    print!("{}", super::planning::describe(&plan, &origin));
    println!(
        "min_us={:.1} mean_us={:.1} max_us={:.1}",
        times[0],
        times.iter().sum::<f64>() / times.len() as f64,
        times[times.len() - 1]
    );
    println!("median_us={:.1} p99_us={:.1}", pick(0.5), pick(0.99));
    Ok(())
}
