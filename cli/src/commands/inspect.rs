//! `transmotion inspect`: the model config and the tensor table.

use super::{write_output, Failure, Options};
use std::fmt::Write;

/// `println!` into the report string (written at the end, so a closed pipe is
/// an error line, not a panic).
macro_rules! outln {
    ($out:expr, $($arg:tt)*) => {{
        let _ = writeln!($out, $($arg)*);
    }};
}

pub(crate) fn run(o: &Options) -> Result<(), Failure> {
    let model = o.model()?;
    let c = model.config();
    let mut out = String::new();
    outln!(out, "preset            {}", c.preset);
    outln!(
        out,
        "cues              {}",
        c.cues
            .iter()
            .map(|c| c.name())
            .collect::<Vec<_>>()
            .join(",")
    );
    outln!(
        out,
        "frames            {} observed + {} predicted",
        c.t_obs,
        c.t_pred
    );
    outln!(
        out,
        "width             d_model {} · heads {} · feed-forward {}",
        c.d_model,
        c.num_heads,
        c.dim_feedforward
    );
    outln!(
        out,
        "layers            CMT {} · ST {}",
        c.num_layers_local,
        c.num_layers_global
    );
    outln!(out, "cmt tokens/agent  {}", c.seq_len());
    outln!(out, "max agents        {}", c.person_rows);
    outln!(out, "cue scale         {}", c.cue_scale);
    if c.canonical_heading {
        outln!(out, "heading           canonical: each scene turned so that its primary's last step points along +x");
    }
    outln!(out, "parameters        {}", model.parameters());
    outln!(out,
        "storage           {} ({} tensors copied for alignment; {:.1} MB of linear weights transposed at load)",
        if model.is_mapped() {
            "memory-mapped"
        } else {
            "in memory"
        },
        model.copied_tensors(),
        model.transposed_bytes() as f64 / 1e6
    );
    // The plan sessions of this model run on here, measured for 16 agents
    // on 2 threads (so that the split of short layers is timed too) unless
    // TRANSMOTION_PLAN says otherwise.
    let (plan, origin) = super::planning::decide(&mut model.session_with_threads(16, 2)?)?;
    out.push_str(&super::planning::describe(&plan, &origin));
    outln!(out, "metadata:");
    for (k, v) in &c.raw {
        outln!(out, "  {k} = {v}");
    }
    outln!(out, "tensors:");
    for t in model.tensors() {
        outln!(out, "  {:<55} {:<5} {:?}", t.name, t.dtype, t.shape);
    }
    write_output(None, &out)
}
