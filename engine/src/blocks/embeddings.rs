//! Token embeddings (docs/model.md §5): per cue a linear layer to D, plus learned
//! tables. Trajectory tokens get the temporal table on even channels and the
//! person table (row = the agent's index in model order) on odd channels,
//! interleaved; box and pose tokens get their table row on all channels. The
//! tables were max-norm renormalised by the converter, so they are used as is.

use super::{Linear, Scope};
use crate::config::{Config, Cue};
use crate::error::Result;
use crate::normalise::NormInputs;
use crate::weights::{Loader, TensorRef, Weights};
use transmotion_kernels as k;

#[derive(Debug, Clone, Copy)]
struct CueEmbedding {
    cue: Cue,
    linear: Linear,   // [D × channels]
    table: TensorRef, // [tokens × D]
    tokens: usize,
}

#[derive(Debug, Clone)]
pub(crate) struct Embeddings {
    traj: Linear,            // fc_in_traj [D × 2]
    temporal: TensorRef,     // double_id_encoder.learned_encoding [T × D/2]
    person: TensorRef,       // double_id_encoder.person_encoding [person_rows × D/2]
    cues: Vec<CueEmbedding>, // visual cues in CMT order
    t: usize,
    d: usize,
}

fn names(cue: Cue) -> (&'static str, &'static str) {
    match cue {
        Cue::Box3d => ("fc_in_3dbb", "bb3d_encoder"),
        Cue::Box2d => ("fc_in_2dbb", "bb2d_encoder"),
        Cue::Pose3d => ("fc_in_3dpose", "pose3d_encoder"),
        Cue::Pose2d => ("fc_in_2dpose", "pose2d_encoder"),
        Cue::Trajectory => ("fc_in_traj", "double_id_encoder"),
    }
}

impl Embeddings {
    pub(crate) fn load(l: &mut Loader, c: &Config) -> Result<Self> {
        let (t, d) = (c.t_total(), c.d_model);
        let mut l = Scope::new(l, "");
        let traj = l.linear("fc_in_traj", d, 2)?;
        let temporal = l.tensor("double_id_encoder.learned_encoding.weight", &[t, d / 2])?;
        let person = l.tensor(
            "double_id_encoder.person_encoding.weight",
            &[c.person_rows, d / 2],
        )?;
        let mut cues = Vec::new();
        for &cue in c.cues.iter().filter(|&&cue| cue != Cue::Trajectory) {
            let (fc, table) = names(cue);
            let tokens = c.tokens_of(cue);
            cues.push(CueEmbedding {
                cue,
                linear: l.linear(fc, d, cue.channels())?,
                table: l.tensor(&format!("{table}.learned_encoding.weight"), &[tokens, d])?,
                tokens,
            });
        }
        Ok(Embeddings {
            traj,
            temporal,
            person,
            cues,
            t,
            d,
        })
    }

    /// `out[S × D]`: the CMT input sequence of the agent whose normalised
    /// inputs are `inputs`' agent `agent` and whose index in its scene's
    /// model order (its row of the person table) is `person_row`.
    pub(crate) fn forward(
        &self,
        w: &Weights,
        out: &mut [f32],
        inputs: &NormInputs,
        agent: usize,
        person_row: usize,
    ) {
        let (t, d, half) = (self.t, self.d, self.d / 2);
        let traj_out = &mut out[..t * d];
        k::linear(
            traj_out,
            inputs.trajectory(agent),
            w.get(self.traj.weight),
            w.get(self.traj.bias),
            t,
            2,
            d,
        );
        let temporal = w.get(self.temporal);
        let person = &w.get(self.person)[person_row * half..(person_row + 1) * half];
        for (frame, token) in traj_out.chunks_exact_mut(d).enumerate() {
            let time = &temporal[frame * half..(frame + 1) * half];
            for (i, pair) in token.chunks_exact_mut(2).enumerate() {
                pair[0] += time[i];
                pair[1] += person[i];
            }
        }
        let mut start = t * d;
        for e in &self.cues {
            let tokens_out = &mut out[start..start + e.tokens * d];
            k::linear(
                tokens_out,
                inputs.cue(e.cue, agent),
                w.get(e.linear.weight),
                w.get(e.linear.bias),
                e.tokens,
                e.cue.channels(),
                d,
            );
            for (o, &v) in tokens_out.iter_mut().zip(w.get(e.table)) {
                *o += v;
            }
            start += e.tokens * d;
        }
    }
}
