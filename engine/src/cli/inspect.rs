//! `transmotion inspect`: the model config and the tensor table.

use super::{Failure, Options};

pub(crate) fn run(o: &Options) -> Result<(), Failure> {
    let model = o.model()?;
    let c = model.config();
    println!("preset            {}", c.preset);
    println!(
        "cues              {}",
        c.cues
            .iter()
            .map(|c| c.name())
            .collect::<Vec<_>>()
            .join(",")
    );
    println!(
        "frames            {} observed + {} predicted",
        c.t_obs, c.t_pred
    );
    println!(
        "width             d_model {} · heads {} · feed-forward {}",
        c.d_model, c.num_heads, c.dim_feedforward
    );
    println!(
        "layers            CMT {} · ST {}",
        c.num_layers_local, c.num_layers_global
    );
    println!("cmt tokens/agent  {}", c.seq_len());
    println!("max agents        {}", c.person_rows);
    println!("cue scale         {}", c.cue_scale);
    println!("parameters        {}", model.parameters());
    println!(
        "storage           {} ({} tensors copied for alignment; {:.1} MB of linear weights transposed at load)",
        if model.is_mapped() {
            "memory-mapped"
        } else {
            "in memory"
        },
        model.copied_tensors(),
        model.transposed_bytes() as f64 / 1e6
    );
    println!("metadata:");
    for (k, v) in &c.raw {
        println!("  {k} = {v}");
    }
    println!("tensors:");
    for t in model.tensors() {
        println!("  {:<55} {:<5} {:?}", t.name, t.dtype, t.shape);
    }
    Ok(())
}
