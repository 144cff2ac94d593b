//! A scene drawn as plain SVG (written by hand, no dependency): observed
//! tracks, predictions, the ground truth, the last observed pose, and a heat
//! strip of the primary's temporal attention. `transmotion plot` uses it.
//!
//! World coordinates are drawn top-down with equal axes (x to the right, y
//! up) and a metre scale bar. Poses: the 3D pose's joints at the last
//! observed frame, projected on the ground plane (x, y) where they are; a 2D
//! pose is in image pixels, which share no axes with the world, so it is not
//! drawn.
//!
//! Element kinds are fixed so that a reader (or a test) can count them: one
//! `<polyline class="observed">` per agent, one `<path class="prediction">`
//! per predicted agent, one `<polyline class="truth">` for a ground truth,
//! one `<g class="pose">` of `<circle>`s per drawn pose, one `<rect
//! class="attention">` per observed frame of the heat strip. Grid, scale bar
//! and legend use `<line>`, `<rect>` and `<text>` only.

use std::fmt::Write;
use transmotion::{Cue, Scene};

/// One agent of a plot.
#[derive(Debug, Clone, Default)]
pub struct PlotAgent {
    pub id: String,
    /// Observed positions, oldest first; `None` where missing.
    pub observed: Vec<Option<[f64; 2]>>,
    /// Predicted world positions, if this agent was predicted.
    pub prediction: Option<Vec<[f64; 2]>>,
    /// Ground-plane (x, y) of the 3D pose's joints at the last observed frame (present joints only).
    pub pose: Vec<[f64; 2]>,
}

/// Everything a scene plot shows.
#[derive(Debug, Clone, Default)]
pub struct Plot {
    pub title: String,
    pub agents: Vec<PlotAgent>,
    pub primary: usize,
    /// The primary's true future, if known.
    pub truth: Option<Vec<[f64; 2]>>,
    /// The primary's temporal attention per observed frame (drawn as a heat strip).
    pub temporal: Option<Vec<f32>>,
    /// Caption of the heat strip.
    pub temporal_label: String,
}

impl Plot {
    /// The scene's agents with their observed tracks and last 3D poses; no predictions yet.
    pub fn from_scene(scene: &Scene) -> Plot {
        let t_obs = scene.t_obs();
        let joints = scene.joints();
        let has_pose = scene.given_cues().any(|c| c == Cue::Pose3d);
        let agents = (0..scene.agents())
            .map(|a| {
                let observed = (0..t_obs)
                    .map(|t| scene.get(Cue::Trajectory, a, t, 0).map(|v| [v[0], v[1]]))
                    .collect();
                let pose = if has_pose {
                    (0..joints)
                        .filter_map(|j| {
                            scene
                                .get(Cue::Pose3d, a, t_obs - 1, j)
                                .map(|v| [v[0], v[1]])
                        })
                        .collect()
                } else {
                    Vec::new()
                };
                PlotAgent {
                    id: scene.id(a).to_string(),
                    observed,
                    prediction: None,
                    pose,
                }
            })
            .collect();
        Plot {
            agents,
            primary: scene.primary(),
            ..Default::default()
        }
    }

    /// The SVG document.
    pub fn to_svg(&self) -> String {
        Svg::new(self).render()
    }
}

const WIDTH: f64 = 960.0;
// The map's left, top and width; its height follows the scene's aspect within these bounds.
const MAP: (f64, f64, f64) = (20.0, 40.0, 660.0);
const MAP_HEIGHT: (f64, f64) = (320.0, 620.0);
const LEGEND_X: f64 = 700.0;
const PRIMARY: &str = "#d62728";
const TRUTH: &str = "#2ca02c";
const OTHERS: [&str; 6] = [
    "#1f77b4", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#7f7f7f",
];

struct Svg<'a> {
    plot: &'a Plot,
    out: String,
    min: [f64; 2],
    scale: f64, // pixels per metre
    offset: [f64; 2],
    area: (f64, f64, f64, f64), // x, y, width, height of the map
    height: f64,
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

impl<'a> Svg<'a> {
    fn new(plot: &'a Plot) -> Self {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        let mut add = |p: [f64; 2]| {
            if p[0].is_finite() && p[1].is_finite() {
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
        };
        for a in &plot.agents {
            a.observed.iter().flatten().for_each(|&p| add(p));
            a.pose.iter().for_each(|&p| add(p));
            a.prediction.iter().flatten().for_each(|&p| add(p));
        }
        plot.truth.iter().flatten().for_each(|&p| add(p));
        if !lo[0].is_finite() {
            lo = [0.0, 0.0];
            hi = [1.0, 1.0];
        }
        // At least 2 m across, and a margin of 8% on every side.
        let mut span = [hi[0] - lo[0], hi[1] - lo[1]];
        for k in 0..2 {
            if span[k] < 2.0 {
                let c = (lo[k] + hi[k]) / 2.0;
                lo[k] = c - 1.0;
                span[k] = 2.0;
            }
            lo[k] -= 0.08 * span[k];
            span[k] *= 1.16;
        }
        let (px, py, pw) = MAP;
        let ph = (span[1] * pw / span[0]).clamp(MAP_HEIGHT.0, MAP_HEIGHT.1);
        let scale = (pw / span[0]).min(ph / span[1]);
        // Centre the (equal-aspect) map in the plot area.
        let offset = [
            px + (pw - span[0] * scale) / 2.0,
            py + (ph - span[1] * scale) / 2.0,
        ];
        let strip = if plot.temporal.is_some() { 66.0 } else { 0.0 };
        Svg {
            plot,
            out: String::new(),
            min: [lo[0], lo[1] + span[1]], // top-left corner in world coordinates
            scale,
            offset,
            area: (px, py, pw, ph),
            height: py + ph + 40.0 + strip,
        }
    }

    /// World -> SVG pixel coordinates (y flipped: world y up).
    fn px(&self, p: [f64; 2]) -> (f64, f64) {
        (
            self.offset[0] + (p[0] - self.min[0]) * self.scale,
            self.offset[1] + (self.min[1] - p[1]) * self.scale,
        )
    }

    fn colour(&self, agent: usize) -> &'static str {
        if agent == self.plot.primary {
            PRIMARY
        } else {
            OTHERS[agent % OTHERS.len()]
        }
    }

    fn render(mut self) -> String {
        let h = self.height;
        let _ = writeln!(
            self.out,
            r#"<?xml version="1.0" encoding="UTF-8"?>
<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{h}" viewBox="0 0 {WIDTH} {h}" font-family="Helvetica, Arial, sans-serif" font-size="13">
<rect x="0" y="0" width="{WIDTH}" height="{h}" fill="white"/>
<text x="20" y="24" font-size="16" font-weight="bold">{}</text>"#,
            esc(&self.plot.title)
        );
        self.grid();
        for a in 0..self.plot.agents.len() {
            self.agent(a);
        }
        self.truth();
        self.scale_bar();
        self.legend();
        self.attention();
        self.out.push_str("</svg>\n");
        self.out
    }

    fn grid(&mut self) {
        let (px, py, pw, ph) = self.area;
        let _ = writeln!(
            self.out,
            r##"<rect x="{px}" y="{py}" width="{pw}" height="{ph}" fill="#fafafa" stroke="#cccccc"/>"##
        );
        let step = nice_step(pw / self.scale / 8.0);
        let x_lo = self.min[0] + (px - self.offset[0]) / self.scale;
        let x_hi = x_lo + pw / self.scale;
        let y_hi = self.min[1] - (py - self.offset[1]) / self.scale;
        let y_lo = y_hi - ph / self.scale;
        let mut g = String::from("<g class=\"grid\" stroke=\"#e6e6e6\" stroke-width=\"1\">\n");
        let mut x = (x_lo / step).ceil() * step;
        while x <= x_hi {
            let (sx, _) = self.px([x, 0.0]);
            let _ = writeln!(
                g,
                r#"<line x1="{sx:.1}" y1="{py}" x2="{sx:.1}" y2="{}"/>"#,
                py + ph
            );
            x += step;
        }
        let mut y = (y_lo / step).ceil() * step;
        while y <= y_hi {
            let (_, sy) = self.px([0.0, y]);
            let _ = writeln!(
                g,
                r#"<line x1="{px}" y1="{sy:.1}" x2="{}" y2="{sy:.1}"/>"#,
                px + pw
            );
            y += step;
        }
        g.push_str("</g>\n");
        self.out.push_str(&g);
    }

    fn points(&self, pts: impl Iterator<Item = [f64; 2]>) -> String {
        pts.map(|p| {
            let (x, y) = self.px(p);
            format!("{x:.2},{y:.2}")
        })
        .collect::<Vec<_>>()
        .join(" ")
    }

    fn agent(&mut self, a: usize) {
        let agent = &self.plot.agents[a];
        let colour = self.colour(a);
        let primary = a == self.plot.primary;
        let width = if primary { 2.5 } else { 1.5 };
        let pts = self.points(agent.observed.iter().flatten().copied());
        let mut s = String::new();
        let _ = writeln!(
            s,
            r#"<polyline class="observed" data-agent="{}" points="{pts}" fill="none" stroke="{colour}" stroke-width="{width}" stroke-linejoin="round"/>"#,
            esc(&agent.id)
        );
        for p in agent.observed.iter().flatten() {
            let (x, y) = self.px(*p);
            let _ = writeln!(
                s,
                r#"<circle cx="{x:.2}" cy="{y:.2}" r="{}" fill="{colour}"/>"#,
                if primary { 3.0 } else { 2.2 }
            );
        }
        let last = agent.observed.iter().rev().flatten().next().copied();
        if let Some(pred) = &agent.prediction {
            let mut d = String::new();
            let start = last.into_iter();
            let pts = start.chain(pred.iter().copied());
            for (i, p) in pts.enumerate() {
                let (x, y) = self.px(p);
                let _ = write!(d, "{}{x:.2} {y:.2} ", if i == 0 { "M" } else { "L" });
            }
            let _ = writeln!(
                s,
                r#"<path class="prediction" data-agent="{}" d="{}" fill="none" stroke="{colour}" stroke-width="{width}" stroke-dasharray="6 4" stroke-linejoin="round"/>"#,
                esc(&agent.id),
                d.trim_end()
            );
            for p in pred {
                let (x, y) = self.px(*p);
                let _ = writeln!(
                    s,
                    r#"<circle cx="{x:.2}" cy="{y:.2}" r="2.2" fill="white" stroke="{colour}" stroke-width="1.2"/>"#
                );
            }
        }
        if !agent.pose.is_empty() {
            let _ = writeln!(
                s,
                r#"<g class="pose" data-agent="{}" fill="{colour}" fill-opacity="0.55">"#,
                esc(&agent.id)
            );
            for p in &agent.pose {
                let (x, y) = self.px(*p);
                let _ = writeln!(s, r#"<circle cx="{x:.2}" cy="{y:.2}" r="1.6"/>"#);
            }
            s.push_str("</g>\n");
        }
        if let Some(p) = last {
            let (x, y) = self.px(p);
            let _ = writeln!(
                s,
                r##"<text x="{:.1}" y="{:.1}" fill="{colour}" font-size="{}" font-weight="{}" stroke="white" stroke-width="3" paint-order="stroke">{}</text>"##,
                x + 6.0,
                y - 6.0,
                if primary { 13 } else { 11 },
                if primary { "bold" } else { "normal" },
                esc(&agent.id)
            );
        }
        self.out.push_str(&s);
    }

    fn truth(&mut self) {
        let Some(truth) = &self.plot.truth else {
            return;
        };
        let last = self
            .plot
            .agents
            .get(self.plot.primary)
            .and_then(|a| a.observed.iter().rev().flatten().next().copied());
        let pts = self.points(last.into_iter().chain(truth.iter().copied()));
        let mut s = String::new();
        let _ = writeln!(
            s,
            r#"<polyline class="truth" points="{pts}" fill="none" stroke="{TRUTH}" stroke-width="2.5" stroke-linejoin="round"/>"#
        );
        for p in truth {
            let (x, y) = self.px(*p);
            let _ = writeln!(
                s,
                r#"<circle cx="{x:.2}" cy="{y:.2}" r="2.5" fill="{TRUTH}"/>"#
            );
        }
        self.out.push_str(&s);
    }

    fn scale_bar(&mut self) {
        let (px, py, _, ph) = self.area;
        let metres = nice_step(160.0 / self.scale);
        let len = metres * self.scale;
        let (x0, y0) = (px + 16.0, py + ph - 18.0);
        let label = if metres >= 1.0 {
            format!("{metres} m")
        } else {
            format!("{} cm", (metres * 100.0).round())
        };
        let _ = writeln!(
            self.out,
            r##"<g class="scale-bar" stroke="#222222" stroke-width="2">
<line x1="{x0}" y1="{y0}" x2="{:.1}" y2="{y0}"/>
<line x1="{x0}" y1="{:.1}" x2="{x0}" y2="{:.1}"/>
<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}"/>
</g>
<text x="{:.1}" y="{:.1}" text-anchor="middle">{label}</text>"##,
            x0 + len,
            y0 - 5.0,
            y0 + 5.0,
            x0 + len,
            y0 - 5.0,
            x0 + len,
            y0 + 5.0,
            x0 + len / 2.0,
            y0 - 8.0
        );
    }

    fn legend(&mut self) {
        let mut rows: Vec<(String, &str, &str, f64)> =
            vec![("primary: observed".into(), PRIMARY, "", 2.5)];
        if self.plot.agents.iter().any(|a| a.prediction.is_some()) {
            rows.push(("prediction".into(), PRIMARY, "6 4", 2.5));
        }
        if self.plot.truth.is_some() {
            rows.push(("ground truth".into(), TRUTH, "", 2.5));
        }
        if self.plot.agents.len() > 1 {
            rows.push(("other agents (one colour each)".into(), OTHERS[1], "", 1.5));
            if self
                .plot
                .agents
                .iter()
                .enumerate()
                .any(|(i, a)| i != self.plot.primary && a.prediction.is_some())
            {
                rows.push(("other agents: prediction".into(), OTHERS[1], "6 4", 1.5));
            }
        }
        let mut s = String::from("<g class=\"legend\">\n");
        let y0 = self.area.1 + 10.0;
        let _ = writeln!(
            s,
            r#"<text x="{LEGEND_X}" y="{y0}" font-weight="bold">Legend</text>"#
        );
        let mut y = y0 + 22.0;
        for (label, colour, dash, width) in &rows {
            let dash = if dash.is_empty() {
                String::new()
            } else {
                format!(r#" stroke-dasharray="{dash}""#)
            };
            let _ = writeln!(
                s,
                r#"<line x1="{LEGEND_X}" y1="{y}" x2="{}" y2="{y}" stroke="{colour}" stroke-width="{width}"{dash}/>
<text x="{}" y="{}">{}</text>"#,
                LEGEND_X + 36.0,
                LEGEND_X + 46.0,
                y + 4.0,
                esc(label)
            );
            y += 22.0;
        }
        if self.plot.agents.iter().any(|a| !a.pose.is_empty()) {
            let _ = writeln!(
                s,
                r#"<circle cx="{}" cy="{y}" r="3" fill="{PRIMARY}" fill-opacity="0.55"/>
<text x="{}" y="{}">last 3D pose (ground projection)</text>"#,
                LEGEND_X + 18.0,
                LEGEND_X + 46.0,
                y + 4.0
            );
            y += 22.0;
        }
        let _ = writeln!(
            s,
            r##"<text x="{LEGEND_X}" y="{}" fill="#555555" font-size="11">dots: observed frames; open dots: predicted</text>
<text x="{LEGEND_X}" y="{}" fill="#555555" font-size="11">axes: world x (right), y (up); equal scale</text>"##,
            y + 6.0,
            y + 22.0
        );
        s.push_str("</g>\n");
        self.out.push_str(&s);
    }

    fn attention(&mut self) {
        let Some(values) = &self.plot.temporal else {
            return;
        };
        let n = values.len().max(1);
        let max = values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let min = values.iter().copied().fold(f32::INFINITY, f32::min);
        let (px, py, pw, ph) = self.area;
        let y = py + ph + 46.0;
        let cell = (pw / n as f64).min(60.0);
        let mut s = String::from("<g class=\"attention-strip\">\n");
        let _ = writeln!(
            s,
            r#"<text x="{px}" y="{:.1}" font-weight="bold">{}</text>"#,
            y - 10.0,
            esc(&self.plot.temporal_label)
        );
        for (t, &v) in values.iter().enumerate() {
            let level = if max > min {
                (v - min) / (max - min)
            } else {
                1.0
            };
            let x = px + t as f64 * cell;
            let ink = if level > 0.55 { "white" } else { "black" };
            let _ = writeln!(
                s,
                r##"<rect class="attention" x="{x:.1}" y="{y:.1}" width="{:.1}" height="28" fill="{}" stroke="white"><title>frame {t}: {v:.5}</title></rect>
<text x="{:.1}" y="{:.1}" text-anchor="middle" font-size="10" fill="{ink}">{}</text>
<text x="{:.1}" y="{:.1}" text-anchor="middle" font-size="11">{}</text>"##,
                cell,
                heat(level),
                x + cell / 2.0,
                y + 18.0,
                percent(v),
                x + cell / 2.0,
                y + 44.0,
                frame_label(t, values.len())
            );
        }
        let _ = writeln!(
            s,
            r##"<text x="{:.1}" y="{:.1}" font-size="11" fill="#555555">colour: light = the strip's least ({}), dark = most ({})</text>"##,
            px + n as f64 * cell + 12.0,
            y + 18.0,
            percent(min),
            percent(max)
        );
        s.push_str("</g>\n");
        self.out.push_str(&s);
    }
}

/// `t-8 … t0` labels of the observed frames (t0 = the last observed).
fn frame_label(t: usize, n: usize) -> String {
    if t + 1 == n {
        "t0".into()
    } else {
        format!("t-{}", n - 1 - t)
    }
}

/// An attention probability as a percentage with 3 significant digits.
fn percent(p: f32) -> String {
    let v = p as f64 * 100.0;
    let decimals = if v >= 10.0 {
        1
    } else if v >= 1.0 {
        2
    } else {
        3
    };
    format!("{v:.decimals$}%")
}

/// White to dark red.
fn heat(level: f32) -> String {
    let l = level.clamp(0.0, 1.0) as f64;
    let (r, g, b) = (
        255.0 - l * (255.0 - 165.0),
        255.0 - l * 255.0,
        255.0 - l * (255.0 - 38.0),
    );
    format!("#{:02x}{:02x}{:02x}", r as u8, g as u8, b as u8)
}

/// The nearest of 1, 2, 5 × 10^k at or below `x` (at least 0.1).
fn nice_step(x: f64) -> f64 {
    let x = x.max(0.1);
    let p = 10f64.powf(x.log10().floor());
    for m in [5.0, 2.0, 1.0] {
        if m * p <= x {
            return m * p;
        }
    }
    p
}
