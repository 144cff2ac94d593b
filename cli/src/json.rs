//! The JSON that `transmotion predict` writes: the predictions
//! (`{"predictions": [{"id", "trajectory"}]}`, interfaces.md) and, with
//! `--attention FILE`, the attention maps. Scene JSON is read by the engine
//! (`transmotion::json::parse_scene`).

use std::fmt::Write;
use transmotion::{AttentionMaps, Scene};

/// Appends `{"id": ..., "trajectory": [[x, y], ...]}` to a predictions list being written.
pub fn write_prediction(out: &mut String, id: &str, trajectory: &[[f64; 2]]) {
    out.push_str("{\"id\":");
    out.push_str(&json_string(id));
    out.push_str(",\"trajectory\":[");
    for (i, p) in trajectory.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        out.push('[');
        push_f64(out, p[0]);
        out.push(',');
        push_f64(out, p[1]);
        out.push(']');
    }
    out.push_str("]}");
}

/// Appends the maps of the last prediction as one JSON object: the primary's
/// id, the CMT token ranges, `cmt[layer][head][row][token]`,
/// `st[layer][head][row][token]` (scene order), `st_agents[layer][head][row][agent]`,
/// and the last CMT layer's `temporal` summary. `scene` is the scene predicted.
pub fn write_attention(out: &mut String, maps: &AttentionMaps, scene: &Scene) {
    let (rows, t_obs, heads, agents) = (maps.rows(), maps.t_obs(), maps.heads(), maps.agents());
    let ids: Vec<String> = (0..agents).map(|a| json_string(scene.id(a))).collect();
    let _ = write!(
        out,
        "{{\"id\":{},\"agent\":{},\"t_obs\":{},\"t_pred\":{},\"heads\":{},\"agents\":[{}],\"cmt_tokens\":[",
        json_string(scene.id(maps.primary())),
        maps.primary(),
        t_obs,
        rows - t_obs,
        heads,
        ids.join(",")
    );
    for (i, (cue, r)) in maps.cue_ranges().enumerate() {
        let sep = if i > 0 { "," } else { "" };
        let _ = write!(
            out,
            "{sep}{{\"cue\":\"{}\",\"start\":{},\"count\":{}}}",
            cue.json_key(),
            r.start,
            r.len()
        );
    }
    out.push_str("],\"cmt\":");
    write_stack(out, maps.layers_cmt(), heads, maps.seq_len(), |l, h| {
        maps.cmt(l, h)
    });
    out.push_str(",\"st\":");
    write_stack(out, maps.layers_st(), heads, agents * rows, |l, h| {
        maps.st(l, h)
    });
    out.push_str(",\"st_agents\":");
    write_stack(out, maps.layers_st(), heads, agents, |l, h| {
        maps.st_agents(l, h)
    });
    let mut temporal = vec![0f32; t_obs];
    if maps.temporal(maps.layers_cmt() - 1, &mut temporal).is_ok() {
        out.push_str(",\"temporal\":");
        write_row(out, &temporal);
    }
    out.push('}');
}

/// `[layers][heads][rows][width]` nested lists of the maps `get(layer, head)`
/// gives (`[rows × width]` each; an empty list where it gives none).
fn write_stack<'a>(
    out: &mut String,
    layers: usize,
    heads: usize,
    width: usize,
    get: impl Fn(usize, usize) -> Option<&'a [f32]>,
) {
    out.push('[');
    for l in 0..layers {
        out.push_str(if l > 0 { ",[" } else { "[" });
        for h in 0..heads {
            out.push_str(if h > 0 { ",[" } else { "[" });
            let map = get(l, h).unwrap_or(&[]);
            for (i, row) in map.chunks_exact(width.max(1)).enumerate() {
                if i > 0 {
                    out.push(',');
                }
                write_row(out, row);
            }
            out.push(']');
        }
        out.push(']');
    }
    out.push(']');
}

fn write_row(out: &mut String, row: &[f32]) {
    out.push('[');
    for (i, v) in row.iter().enumerate() {
        let sep = if i > 0 { "," } else { "" };
        let _ = write!(out, "{sep}{v}");
    }
    out.push(']');
}

/// Shortest representation that reads back as the same float64 (a JSON
/// number: digits, `.`, and an exponent such as `1e-7` or `1e17` only at
/// extreme magnitudes; predictions are finite).
fn push_f64(out: &mut String, v: f64) {
    let _ = write!(out, "{v:?}");
}

/// `s` as a JSON string literal, quoted and escaped.
fn json_string(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}
