//! The scene JSON of interfaces.md. (The predictions and attention JSON that
//! `transmotion predict` writes are the CLI's: `transmotion_cli::json`.)
//!
//! Parsing is strict: every per-frame list has exactly `t_obs` entries, every
//! point the cue's number of values, every pose the model's joint count; a
//! `null` frame, box or joint is missing; unknown keys, non-numbers, values
//! that overflow float32, duplicate ids and cues the model lacks are errors
//! naming the place in the scene (`agents[2].pose_3d[4][7]`).

use crate::config::{Config, Cue};
use crate::error::{Error, Result};
use crate::scene::Scene;
use serde_json::Value;
use std::collections::HashSet;

/// Parses scene JSON text into `scene` (cleared first) for a model of `config`.
pub fn parse_scene(text: &str, config: &Config, scene: &mut Scene) -> Result<()> {
    let value: Value =
        serde_json::from_str(text).map_err(|e| Error::scene("", format!("not valid JSON: {e}")))?;
    scene_from_value(&value, config, scene)
}

/// Fills `scene` (cleared first) from a parsed scene JSON value.
pub fn scene_from_value(value: &Value, config: &Config, scene: &mut Scene) -> Result<()> {
    *scene = if scene.t_obs() == config.t_obs && scene.joints() == config.joints {
        scene.clear();
        std::mem::replace(scene, Scene::new(0, 0))
    } else {
        Scene::for_config(config)
    };
    let top = value
        .as_object()
        .ok_or_else(|| Error::scene("", "a scene must be a JSON object"))?;
    if let Some(key) = top.keys().find(|k| *k != "agents" && *k != "primary") {
        return Err(Error::scene(
            key.as_str(),
            "unknown key (expected `agents` and optionally `primary`)",
        ));
    }
    let agents = top
        .get("agents")
        .ok_or_else(|| Error::scene("agents", "missing"))?
        .as_array()
        .ok_or_else(|| Error::scene("agents", "must be a list"))?;
    if agents.is_empty() {
        return Err(Error::scene("agents", "the list is empty"));
    }
    config.check_person_rows(agents.len())?;
    let mut seen = HashSet::new();
    for (i, agent) in agents.iter().enumerate() {
        let here = format!("agents[{i}]");
        let obj = agent
            .as_object()
            .ok_or_else(|| Error::scene(&here, "an agent must be a JSON object"))?;
        let id = match obj.get("id") {
            None | Some(Value::Null) => i.to_string(),
            Some(Value::String(s)) => s.clone(),
            Some(Value::Number(n)) if n.is_u64() || n.is_i64() => n.to_string(),
            Some(_) => return Err(Error::scene(format!("{here}.id"), "must be a string")),
        };
        if !seen.insert(id.clone()) {
            return Err(Error::scene(
                format!("{here}.id"),
                format!("duplicate id `{id}`"),
            ));
        }
        let a = scene.add_agent(&id);
        for (key, v) in obj {
            if key == "id" {
                continue;
            }
            let cue = Cue::from_name(key)
                .filter(|c| c.json_key() == key)
                .ok_or_else(|| Error::scene(format!("{here}.{key}"), "unknown key"))?;
            if !config.has_cue(cue) {
                return Err(Error::scene(
                    format!("{here}.{key}"),
                    format!(
                        "the model ({} preset) has no {} cue",
                        config.preset,
                        cue.name()
                    ),
                ));
            }
            scene.declare_cue(cue);
            read_cue(scene, config, cue, a, v, &format!("{here}.{key}"))?;
        }
        if !obj.contains_key("trajectory") {
            return Err(Error::scene(
                format!("{here}.trajectory"),
                "missing (the trajectory is required)",
            ));
        }
    }
    match top.get("primary") {
        None | Some(Value::Null) => {}
        Some(p) => {
            let p = p
                .as_u64()
                .ok_or_else(|| Error::scene("primary", "must be a non-negative integer"))?;
            let p = usize::try_from(p).unwrap_or(usize::MAX);
            scene.set_primary(p)?;
        }
    }
    if !scene.has_last_position(scene.primary()) {
        return Err(Error::scene(
            format!(
                "agents[{}].trajectory[{}]",
                scene.primary(),
                config.t_obs - 1
            ),
            "the primary agent's last observed position is missing",
        ));
    }
    Ok(())
}

fn read_cue(
    scene: &mut Scene,
    config: &Config,
    cue: Cue,
    agent: usize,
    v: &Value,
    here: &str,
) -> Result<()> {
    let frames = v
        .as_array()
        .ok_or_else(|| Error::scene(here, "must be a list of frames"))?;
    if frames.len() != config.t_obs {
        return Err(Error::scene(
            here,
            format!(
                "expected {} frames (the model's observed frames), found {}",
                config.t_obs,
                frames.len()
            ),
        ));
    }
    let mut values = [0f64; 4];
    for (t, frame) in frames.iter().enumerate() {
        if frame.is_null() {
            continue;
        }
        let here = format!("{here}[{t}]");
        if cue.is_pose() {
            let joints = frame
                .as_array()
                .ok_or_else(|| Error::scene(&here, "must be a list of joints or null"))?;
            if joints.len() != config.joints {
                return Err(Error::scene(
                    &here,
                    format!("expected {} joints, found {}", config.joints, joints.len()),
                ));
            }
            for (j, joint) in joints.iter().enumerate() {
                if joint.is_null() {
                    continue;
                }
                let here = format!("{here}[{j}]");
                let vals = read_point(joint, cue.channels(), &here, &mut values)?;
                scene
                    .set(cue, agent, t, j, vals)
                    .map_err(|e| relocate(e, &here))?;
            }
        } else {
            let vals = read_point(frame, cue.channels(), &here, &mut values)?;
            scene
                .set(cue, agent, t, 0, vals)
                .map_err(|e| relocate(e, &here))?;
        }
    }
    Ok(())
}

fn read_point<'a>(
    v: &Value,
    channels: usize,
    here: &str,
    buf: &'a mut [f64; 4],
) -> Result<&'a [f64]> {
    let list = v.as_array().ok_or_else(|| {
        Error::scene(
            here,
            format!("expected a list of {channels} numbers or null"),
        )
    })?;
    if list.len() != channels {
        return Err(Error::scene(
            here,
            format!("expected {channels} values, found {}", list.len()),
        ));
    }
    for (slot, x) in buf.iter_mut().zip(list) {
        *slot = x
            .as_f64()
            .ok_or_else(|| Error::scene(here, format!("expected a number, found {x}")))?;
    }
    Ok(&buf[..channels])
}

/// Re-labels a scene error from the setter with the JSON path.
fn relocate(e: Error, here: &str) -> Error {
    match e {
        Error::Scene { problem, .. } => Error::scene(here, problem),
        other => other,
    }
}
