//! The tracker (`engine/src/tracker.rs`): a feed at exactly the model rate
//! gives exactly the offline ETH-UCY windows (`transmotion_cli::eth_ucy`),
//! interpolation at other rates, appearing / expiring / returning tracks,
//! neighbour caps, and every bad frame refused with its error and nothing
//! changed. The no-allocation test is `tests/no_alloc_tracker.rs`.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use transmotion::tracker::TIME_TOLERANCE;
use transmotion::{
    Config, Cue, Error, Model, Neighbours, Observation, Scene, Tracker, TrackerCapacity,
    TrackerError,
};
use transmotion_cli::eth_ucy::{self, NeighbourCaps};

fn fixture_model(name: &str) -> Model {
    let path = fixtures_dir().join(format!("{name}.weights.safetensors"));
    Model::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn config(name: &str) -> Config {
    fixture_model(name).config().clone()
}

/// `[x, y]` from a scene point.
fn xy(v: &[f64]) -> [f64; 2] {
    [v[0], v[1]]
}

fn bits(v: Option<&[f64]>) -> Option<Vec<u64>> {
    v.map(|v| v.iter().map(|x| x.to_bits()).collect())
}

/// The two scenes hold the same agents in the same order with the same
/// values (bit for bit) and masks in every cue; ids are not compared.
fn assert_same(a: &Scene, b: &Scene, what: &str) {
    assert_eq!(
        (a.t_obs(), a.joints(), a.agents(), a.primary()),
        (b.t_obs(), b.joints(), b.agents(), b.primary()),
        "{what}: shape, agents, primary"
    );
    assert_eq!(
        a.given_cues().collect::<Vec<_>>(),
        b.given_cues().collect::<Vec<_>>(),
        "{what}: cues given"
    );
    let cues: Vec<Cue> = std::iter::once(Cue::Trajectory)
        .chain(a.given_cues())
        .collect();
    for agent in 0..a.agents() {
        for &cue in &cues {
            let joints = if cue.is_pose() { a.joints() } else { 1 };
            for t in 0..a.t_obs() {
                for j in 0..joints {
                    let (x, y) = (a.get(cue, agent, t, j), b.get(cue, agent, t, j));
                    let same = match (x, y) {
                        (None, None) => true,
                        (Some(x), Some(y)) => {
                            x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits())
                        }
                        _ => false,
                    };
                    assert!(
                        same,
                        "{what}: agent {agent} {} frame {t} joint {j}: {x:?} vs {y:?}",
                        cue.json_key()
                    );
                }
            }
        }
    }
}

fn ids(scene: &Scene) -> Vec<String> {
    (0..scene.agents())
        .map(|i| scene.id(i).to_string())
        .collect()
}

// ---------------------------------------------------------------- ETH-UCY

fn eth_ucy_root() -> PathBuf {
    std::env::var_os("TRANSMOTION_ETH_UCY")
        .map_or_else(|| root().join("../shared/data/eth-ucy"), PathBuf::from)
}

/// Every fold's test files, or none where the data is not there.
fn eth_ucy_test_files() -> Vec<PathBuf> {
    let mut files = Vec::new();
    for fold in ["eth", "hotel", "univ", "zara1", "zara2"] {
        let dir = eth_ucy_root().join(fold).join("test");
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        files.extend(
            entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|e| e == "txt")),
        );
    }
    files.sort();
    files
}

/// One file as a table: frames (consecutive annotated frames are
/// consecutive model steps), pedestrian ids, and per (frame, ped) the
/// position if annotated.
struct Table {
    peds: Vec<u64>,
    /// `[frames × peds]`
    at: Vec<Option<[f64; 2]>>,
    frames: usize,
}

impl Table {
    fn read(path: &Path) -> Table {
        let text = std::fs::read_to_string(path).unwrap();
        let rows: Vec<[f64; 4]> = text
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(|l| {
                let v: Vec<f64> = l
                    .split_whitespace()
                    .take(4)
                    .map(|x| x.parse().unwrap())
                    .collect();
                [v[0], v[1], v[2], v[3]]
            })
            .collect();
        let unique = |i: usize| {
            let mut v: Vec<f64> = rows.iter().map(|r| r[i]).collect();
            v.sort_by(f64::total_cmp);
            v.dedup();
            v
        };
        let (frames, peds) = (unique(0), unique(1));
        assert!(peds.iter().all(|&p| p >= 0.0 && p.fract() == 0.0));
        let mut at = vec![None; frames.len() * peds.len()];
        for r in &rows {
            let f = frames.partition_point(|&x| x < r[0]);
            let p = peds.partition_point(|&x| x < r[1]);
            assert!(
                at[f * peds.len() + p].is_none(),
                "a repeated (frame, ped) row"
            );
            at[f * peds.len() + p] = Some([r[2], r[3]]);
        }
        Table {
            peds: peds.iter().map(|&p| p as u64).collect(),
            at,
            frames: frames.len(),
        }
    }

    fn get(&self, frame: usize, ped: usize) -> Option<[f64; 2]> {
        self.at[frame * self.peds.len() + ped]
    }

    fn observations(&self, frame: usize) -> Vec<Observation<'static>> {
        (0..self.peds.len())
            .filter_map(|p| Some(Observation::new(self.peds[p], self.get(frame, p)?)))
            .collect()
    }

    /// The window ending at `end` for primary `ped` by the rule of
    /// `eth_ucy`'s docs, for any frame (frames before the file's first are
    /// missing): the primary, then every other pedestrian seen in an
    /// observed frame, in id order.
    fn window(&self, end: usize, ped: usize, t_obs: usize, scene: &mut Scene) {
        let frames = |p: usize| {
            (0..t_obs).map(move |k| {
                (end + k + 1)
                    .checked_sub(t_obs)
                    .and_then(|f| self.get(f, p))
            })
        };
        scene.clear();
        let order = std::iter::once(ped)
            .chain((0..self.peds.len()).filter(|&p| p != ped && frames(p).any(|x| x.is_some())));
        for p in order {
            let a = scene.add_agent("");
            for (k, x) in frames(p).enumerate() {
                if let Some(x) = x {
                    scene.set_position(a, k, x).unwrap();
                }
            }
        }
    }
}

/// Feeds `file` frame by frame at the model rate (`t = t0 + i·dt`) and
/// checks, at every frame, each track's scene against the window rule and,
/// where `eth_ucy` cuts a sample, against that sample (and its prediction,
/// with `session`, every 8th). `caps` and the person table (`max_agents`)
/// cap the neighbours of both, as `eth_ucy::load_with` does. Returns the
/// samples compared.
fn replay(
    file: &Path,
    config: &Config,
    t0: f64,
    max_agents: usize,
    caps: NeighbourCaps,
    mut session: Option<&mut transmotion::Session<'_>>,
) -> usize {
    let (t_obs, t_pred) = (config.t_obs, config.t_pred);
    let table = Table::read(file);
    let samples = eth_ucy::load_with(file, t_obs, t_pred, max_agents, caps).unwrap();
    let mut tracker = Tracker::new(config, TrackerCapacity::at_rate(config, 512, 1)).unwrap();
    let mut scene = tracker.scene();
    let mut offline = Scene::for_config(config);
    let mut next = 0;
    let uncapped = caps == NeighbourCaps::default() && max_agents > table.peds.len();
    let neighbours = if uncapped {
        Neighbours::ALL
    } else {
        // eval's caps, the person table's included
        let caps = caps.within_table(max_agents);
        Neighbours {
            nearest: caps.nearest,
            radius: caps.radius,
        }
    };
    let (mut mine, mut theirs) = (vec![[0f64; 2]; t_pred], vec![[0f64; 2]; t_pred]);
    for f in 0..table.frames {
        let t = t0 + f as f64 * config.dt;
        tracker.observe(t, &table.observations(f)).unwrap();
        let where_ = |id: u64| format!("{} frame {f} ped {id}", file.display());
        // every track of the frame, against the rule
        for &id in tracker.frame_tracks() {
            tracker.fill_scene_with(id, neighbours, &mut scene).unwrap();
            assert_eq!(scene.id(0), id.to_string());
            if uncapped {
                let p = table.peds.binary_search(&id).unwrap();
                table.window(f, p, t_obs, &mut offline);
                assert_same(&scene, &offline, &where_(id));
            }
        }
        // the samples eth_ucy cuts from the window ending here
        let Some(w) = (f + 1).checked_sub(t_obs) else {
            continue;
        };
        if w + t_obs + t_pred > table.frames {
            continue;
        }
        let primaries: Vec<usize> = (0..table.peds.len())
            .filter(|&p| (w..w + t_obs + t_pred).all(|g| table.get(g, p).is_some()))
            .collect();
        if primaries.len() < 2 {
            continue;
        }
        for p in primaries {
            let id = table.peds[p];
            assert!(tracker.frame_tracks().contains(&id));
            tracker.fill_scene_with(id, neighbours, &mut scene).unwrap();
            let sample = &samples[next];
            next += 1;
            sample.fill_scene(&mut offline).unwrap();
            let what = format!("{} (sample {})", where_(id), next - 1);
            assert_same(&scene, &offline, &what);
            // the same numbers out (every 8th sample: the scenes are already equal)
            if let Some(session) = session.as_deref_mut().filter(|_| next % 8 == 1) {
                session.predict(&scene, &mut mine).unwrap();
                session.predict(&offline, &mut theirs).unwrap();
                assert_eq!(mine, theirs, "{what}: predictions");
            }
        }
    }
    assert_eq!(next, samples.len(), "{}: every sample met", file.display());
    next
}

#[test]
fn model_rate_input_gives_exactly_the_offline_windows() {
    let files = eth_ucy_test_files();
    if files.is_empty() {
        eprintln!(
            "skipped: no ETH-UCY test files under {}",
            eth_ucy_root().display()
        );
        return;
    }
    let model = Model::load(root().join("weights/eth-ucy-hotel.safetensors")).unwrap();
    let config = model.config();
    assert_eq!(config.dt, 0.4, "the shipped files have no dt: the default");
    let mut session = model.session(config.person_rows).unwrap();
    let mut samples = 0;
    for file in &files {
        let hotel = file.ends_with("biwi_hotel.txt");
        // uncapped (the person table is far away), with the predictions on Hotel
        let all = NeighbourCaps::default();
        samples += replay(
            file,
            config,
            0.0,
            config.person_rows,
            all,
            hotel.then_some(&mut session),
        );
        // eval's caps: the person table (4 agents), --neighbours, --radius
        let table = config.person_rows;
        for (max_agents, nearest, radius) in [
            (4, None, None),
            (table, Some(2), None),
            (table, None, Some(1.5)),
            (table, Some(3), Some(2.5)),
        ] {
            let caps = NeighbourCaps { nearest, radius };
            replay(
                file,
                config,
                0.0,
                max_agents,
                caps,
                hotel.then_some(&mut session),
            );
        }
    }
    assert!(samples > 10_000, "{samples} samples compared");
}

#[test]
fn model_rate_windows_hold_for_other_steps_and_epoch_time_stamps() {
    let files = eth_ucy_test_files();
    let Some(hotel) = files.iter().find(|f| f.ends_with("biwi_hotel.txt")) else {
        eprintln!(
            "skipped: no Hotel test file under {}",
            eth_ucy_root().display()
        );
        return;
    };
    let mut config = Model::load(root().join("weights/eth-ucy-hotel.safetensors"))
        .unwrap()
        .config()
        .clone();
    // seconds since 1970: a float64 ulp there is 2.4e-7 s
    let (table, all) = (config.person_rows, NeighbourCaps::default());
    assert_eq!(replay(hotel, &config, 1.7e9, table, all, None), 1053);
    config.dt = 1.0 / 15.0; // not a binary fraction
    assert_eq!(replay(hotel, &config, -3.3, table, all, None), 1053);
}

// ------------------------------------------------------------ interpolation

/// Something to observe that no straight line matches.
fn curve(t: f64) -> [f64; 2] {
    [t * t - 0.3 * t, (3.0 * t).sin()]
}

fn lerp(a: f64, b: f64, w: f64) -> f64 {
    a + (b - a) * w
}

/// The state at `tau` of a track observed at `obs` (all of them, oldest
/// first), by the documented rule, from scratch.
fn expected_state(obs: &[(f64, [f64; 2])], tau: f64, dt: f64) -> Option<[f64; 2]> {
    let eps = TIME_TOLERANCE * dt;
    let exact = obs
        .iter()
        .filter(|o| (o.0 - tau).abs() <= eps)
        .min_by(|a, b| {
            (a.0 - tau)
                .abs()
                .total_cmp(&(b.0 - tau).abs())
                .then(b.0.total_cmp(&a.0))
        });
    if let Some(o) = exact {
        return Some(o.1);
    }
    let before = obs.iter().rev().find(|o| o.0 < tau)?;
    let after = obs.iter().find(|o| o.0 > tau)?;
    if after.0 - before.0 > dt + eps {
        return None;
    }
    let w = (tau - before.0) / (after.0 - before.0);
    Some([
        lerp(before.1[0], after.1[0], w),
        lerp(before.1[1], after.1[1], w),
    ])
}

fn tau(t: f64, k: usize, c: &Config) -> f64 {
    t - (c.t_obs - 1 - k) as f64 * c.dt
}

#[test]
fn twice_the_model_rate_gives_the_observations_at_the_model_steps() {
    let c = config("traj-tiny");
    let (dt, t_obs) = (c.dt, c.t_obs);
    let mut tracker = Tracker::new(&c, TrackerCapacity::at_rate(&c, 2, 2)).unwrap();
    assert_eq!(tracker.capacity().history, 2 * t_obs + 1);
    let mut scene = tracker.scene();
    for j in 0..60 {
        let t = j as f64 * dt / 2.0;
        tracker
            .observe(t, &[Observation::new(1, curve(t))])
            .unwrap();
        tracker.fill_scene(1, &mut scene).unwrap();
        assert_eq!(scene.agents(), 1);
        for k in 0..t_obs {
            // frame k is observation j - 2(T_obs - 1 - k), itself
            let want = (j as usize)
                .checked_sub(2 * (t_obs - 1 - k))
                .map(|i| curve(i as f64 * dt / 2.0));
            let got = scene.get(Cue::Trajectory, 0, k, 0).map(xy);
            assert_eq!(
                bits(got.as_ref().map(|v| &v[..])),
                bits(want.as_ref().map(|v| &v[..])),
                "observation {j}, frame {k}"
            );
        }
    }

    // A history sized for the model rate cannot hold twice as many.
    let mut small = Tracker::new(&c, TrackerCapacity::at_rate(&c, 2, 1)).unwrap();
    let history = t_obs + 1;
    for j in 0..history {
        let t = j as f64 * dt / 2.0;
        small.observe(t, &[Observation::new(1, curve(t))]).unwrap();
    }
    let t = history as f64 * dt / 2.0;
    assert_eq!(
        small.observe(t, &[Observation::new(1, curve(t))]),
        Err(TrackerError::HistoryFull {
            id: 1,
            history,
            window_s: t_obs as f64 * dt
        })
    );
    assert_eq!(
        small.observe(t, &[]).map(|_| small.time()),
        Ok(Some(t)),
        "the refused frame changed nothing: the same time is still new"
    );

    // The bound is exact at the model rate: T_obs + 1 never fills, T_obs
    // fills at frame T_obs, when the observation T_obs steps old would go.
    for history in [t_obs, t_obs + 1] {
        let mut tracker = Tracker::new(&c, TrackerCapacity { tracks: 1, history }).unwrap();
        for f in 0..3 * t_obs {
            let result = tracker.observe(f as f64 * dt, &[Observation::new(1, [0.0, 0.0])]);
            if history == t_obs && f == t_obs {
                assert_eq!(
                    result,
                    Err(TrackerError::HistoryFull {
                        id: 1,
                        history,
                        window_s: t_obs as f64 * dt
                    })
                );
                break;
            }
            result.unwrap();
        }
    }
}

#[test]
fn irregular_times_interpolate_between_observations_at_most_a_step_apart() {
    let c = config("traj-tiny");
    let dt = c.dt;
    let mut tracker = Tracker::new(&c, TrackerCapacity::at_rate(&c, 2, 12)).unwrap();
    let mut scene = tracker.scene();
    let mut observed: Vec<(f64, [f64; 2])> = Vec::new();
    let mut seed = 12345u64;
    let mut t = 0.137;
    let (mut exact, mut interpolated, mut missing_inside) = (0, 0, 0);
    for step in 0..400 {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
        // gaps of 0.1 .. 0.9 steps, and now and then 1.6 steps (a hole)
        t += dt * if step % 13 == 12 { 1.6 } else { 0.1 + 0.8 * u };
        tracker
            .observe(t, &[Observation::new(7, curve(t))])
            .unwrap();
        observed.push((t, curve(t)));
        tracker.fill_scene(7, &mut scene).unwrap();
        for k in 0..c.t_obs {
            let tau = tau(t, k, &c);
            let want = expected_state(&observed, tau, dt);
            let got = scene.get(Cue::Trajectory, 0, k, 0).map(xy);
            assert_eq!(
                bits(got.as_ref().map(|v| &v[..])),
                bits(want.as_ref().map(|v| &v[..])),
                "step {step}, frame {k}"
            );
            let on_time = observed
                .iter()
                .any(|o| (o.0 - tau).abs() <= TIME_TOLERANCE * dt);
            match (want.is_some(), on_time) {
                (true, true) => exact += 1,
                (true, false) => interpolated += 1,
                (false, _) if tau > observed[0].0 => missing_inside += 1,
                _ => {}
            }
        }
    }
    // every window's last frame is the observation just made
    assert!(exact >= 400 && interpolated > 1000 && missing_inside > 100);
}

#[test]
fn a_gap_longer_than_a_step_is_missing_a_gap_of_one_step_is_interpolated() {
    let c = config("traj-tiny");
    let dt = c.dt;
    assert_eq!(c.t_obs, 8);
    let mut tracker = Tracker::new(&c, TrackerCapacity::at_rate(&c, 8, 2)).unwrap();
    // in steps: A at 0, 1, 2, 3.5, 4.25, 5; B every step from 0.5 to 4.5; C at 2.5 only
    let a = [0.0, 1.0, 2.0, 3.5, 4.25, 5.0];
    let b = [0.5, 1.5, 2.5, 3.5, 4.5];
    let mut times: Vec<f64> = a.iter().chain(&b).copied().collect();
    times.sort_by(f64::total_cmp);
    times.dedup();
    let pos = |id: u64, s: f64| [id as f64 * 10.0 + s * s, -s];
    for &s in &times {
        let mut frame = Vec::new();
        for (id, list) in [(1u64, &a[..]), (2, &b[..])] {
            if list.contains(&s) {
                frame.push(Observation::new(id, pos(id, s)));
            }
        }
        if s == 2.5 {
            frame.push(Observation::new(3, pos(3, s)));
        }
        tracker.observe(s * dt, &frame).unwrap();
    }
    assert_eq!(tracker.frame_tracks(), [1]);
    assert_eq!(tracker.tracks().collect::<Vec<_>>(), [1, 2, 3]);
    let mut scene = tracker.scene();
    tracker.fill_scene(1, &mut scene).unwrap();
    // C never lies on a frame nor between two observations: not a neighbour
    assert_eq!(ids(&scene), ["1", "2"]);
    let t = 5.0 * dt;
    let state = |agent: usize, k: usize| scene.get(Cue::Trajectory, agent, k, 0).map(xy);
    let between = |id: u64, k: usize, sa: f64, sb: f64| {
        let (ta, tb) = (sa * dt, sb * dt);
        let w = (tau(t, k, &c) - ta) / (tb - ta);
        let (pa, pb) = (pos(id, sa), pos(id, sb));
        Some([lerp(pa[0], pb[0], w), lerp(pa[1], pb[1], w)])
    };
    // frames are at steps -2 .. 5
    let want_a = [
        None,
        None,
        Some(pos(1, 0.0)),
        Some(pos(1, 1.0)),
        Some(pos(1, 2.0)),
        None, // step 3: between 2 and 3.5, 1.5 steps apart
        between(1, 6, 3.5, 4.25),
        Some(pos(1, 5.0)),
    ];
    let want_b = [
        None,
        None,
        None, // step 0: before its first observation
        between(2, 3, 0.5, 1.5),
        between(2, 4, 1.5, 2.5),
        between(2, 5, 2.5, 3.5),
        between(2, 6, 3.5, 4.5),
        None, // step 5: after its last
    ];
    for k in 0..8 {
        assert_eq!(state(0, k), want_a[k], "A frame {k}");
        assert_eq!(state(1, k), want_b[k], "B frame {k}");
    }
    let w = (tau(t, 6, &c) - 3.5 * dt) / (0.75 * dt);
    assert!((w - 2.0 / 3.0).abs() < 1e-12, "{w}");
    // B as the primary: A behind it
    tracker.fill_scene(2, &mut scene).unwrap();
    assert_eq!(ids(&scene), ["2", "1"]);
    // C as the primary: a scene with no present frame for it
    tracker.fill_scene(3, &mut scene).unwrap();
    assert_eq!(ids(&scene), ["3", "1", "2"]);
    assert!(!scene.has_last_position(0));
}

#[test]
fn of_two_observations_within_the_tolerance_of_a_frame_the_nearer_is_the_frame() {
    let c = config("traj-tiny");
    let (dt, eps) = (c.dt, TIME_TOLERANCE * c.dt);
    let mut tracker = Tracker::new(&c, TrackerCapacity::at_rate(&c, 1, 2)).unwrap();
    let mut scene = tracker.scene();
    for (i, s) in [0.0, 1.0, 2.0 - 0.5e-4, 2.0 + 0.3e-4, 3.0]
        .into_iter()
        .enumerate()
    {
        tracker
            .observe(s * dt, &[Observation::new(1, [i as f64, 0.0])])
            .unwrap();
    }
    tracker.fill_scene(1, &mut scene).unwrap();
    // frames at steps -4 .. 3; step 2 has observations 0.5 ε before and 0.3 ε after
    let got: Vec<_> = (0..c.t_obs)
        .map(|k| scene.get(Cue::Trajectory, 0, k, 0).map(xy))
        .collect();
    let want: Vec<_> = [
        None,
        None,
        None,
        None,
        Some(0.0),
        Some(1.0),
        Some(3.0),
        Some(4.0),
    ]
    .iter()
    .map(|x| x.map(|v| [v, 0.0]))
    .collect();
    assert_eq!(got, want);
    assert!(0.5e-4 * dt < eps && 0.3e-4 * dt < eps);
}

#[test]
fn cues_are_kept_at_the_frames_and_interpolated_between() {
    let model = fixture_model("jta-tiny");
    let c = model.config();
    let (dt, joints) = (c.dt, c.joints);
    let mut tracker = Tracker::new(c, TrackerCapacity::at_rate(c, 4, 1)).unwrap();
    let mut scene = tracker.scene();
    // Track 2 on the model's steps, track 1 half a step later; frames every half step.
    let box3 = |id: u64, s: f64| [1.7 + s, 0.5 * id as f64, 0.3, 0.1 * s];
    let box2 = |id: u64, s: f64| [100.0 + 3.0 * s * s, 50.0 + id as f64, 40.0, 90.0 - s];
    let j3 = |s: f64, j: usize| [s + j as f64, 0.1 * j as f64, s * s];
    let j2 = |s: f64, j: usize| [10.0 * s + j as f64, 5.0 * j as f64 - s];
    // Track 1's observation i (at i + 0.5 steps): joint 3 missing at odd i, no
    // 2D pose at every third, no 2D box at i = 4, 11, 18, 25. Its ring holds
    // 10, so most of these land where an observation with the cue was.
    let has_j3 = |id: u64, s: f64, j: usize| !(id == 1 && j == 3 && (s - 0.5) as i64 % 2 == 1);
    let has_pose_2d = |id: u64, s: f64| !(id == 1 && (s - 0.5) as i64 % 3 == 0);
    let has_box_2d = |id: u64, s: f64| !(id == 1 && (s - 0.5) as i64 % 7 == 4);
    let mut p3 = vec![None; joints];
    let mut p2 = vec![None; joints];
    let end = 30.0;
    for half in 0..=(2.0 * end) as usize {
        let s = half as f64 / 2.0;
        let id = if half % 2 == 0 { 2 } else { 1 };
        for j in 0..joints {
            p3[j] = has_j3(id, s, j).then(|| j3(s, j));
            p2[j] = Some(j2(s, j));
        }
        let mut o = Observation::new(id, curve(s))
            .with_box_3d(box3(id, s))
            .with_pose_3d(&p3);
        if has_box_2d(id, s) {
            o = o.with_box_2d(box2(id, s));
        }
        if has_pose_2d(id, s) {
            o = o.with_pose_2d(&p2);
        }
        tracker.observe(s * dt, &[o]).unwrap();
    }
    tracker.fill_scene(2, &mut scene).unwrap();
    assert_eq!(ids(&scene), ["2", "1"]);
    let t = end * dt;
    for k in 0..c.t_obs {
        let s = end - (c.t_obs - 1 - k) as f64; // the frame's step
                                                // track 2: every cue as observed
        assert_eq!(scene.get(Cue::Trajectory, 0, k, 0), Some(&curve(s)[..]));
        assert_eq!(scene.get(Cue::Box3d, 0, k, 0), Some(&box3(2, s)[..]));
        assert_eq!(scene.get(Cue::Box2d, 0, k, 0), Some(&box2(2, s)[..]));
        for j in 0..joints {
            assert_eq!(scene.get(Cue::Pose3d, 0, k, j), Some(&j3(s, j)[..]));
            assert_eq!(scene.get(Cue::Pose2d, 0, k, j), Some(&j2(s, j)[..]));
        }
        // track 1: halfway between its observations at s - 0.5 and s + 0.5
        let (sa, sb) = (s - 0.5, s + 0.5);
        if sb > end {
            for cue in Cue::ALL {
                assert_eq!(scene.get(cue, 1, k, 0), None, "after the last observation");
            }
            continue;
        }
        let w = (tau(t, k, c) - sa * dt) / (sb * dt - sa * dt);
        let mix = |a: &[f64], b: &[f64]| -> Vec<f64> {
            a.iter().zip(b).map(|(&x, &y)| lerp(x, y, w)).collect()
        };
        let want_xy = mix(&curve(sa), &curve(sb));
        assert_eq!(scene.get(Cue::Trajectory, 1, k, 0), Some(&want_xy[..]));
        assert_eq!(
            scene.get(Cue::Box3d, 1, k, 0),
            Some(&mix(&box3(1, sa), &box3(1, sb))[..])
        );
        let want_box2 =
            (has_box_2d(1, sa) && has_box_2d(1, sb)).then(|| mix(&box2(1, sa), &box2(1, sb)));
        assert_eq!(
            scene.get(Cue::Box2d, 1, k, 0),
            want_box2.as_deref(),
            "frame {k}"
        );
        for j in 0..joints {
            let want = (has_j3(1, sa, j) && has_j3(1, sb, j)).then(|| mix(&j3(sa, j), &j3(sb, j)));
            assert_eq!(
                scene.get(Cue::Pose3d, 1, k, j),
                want.as_deref(),
                "frame {k} joint {j}"
            );
            let want =
                (has_pose_2d(1, sa) && has_pose_2d(1, sb)).then(|| mix(&j2(sa, j), &j2(sb, j)));
            assert_eq!(
                scene.get(Cue::Pose2d, 1, k, j),
                want.as_deref(),
                "frame {k} joint {j}"
            );
        }
    }
    // the cases above all occur in this window
    let missing = |cue, j| {
        (0..c.t_obs - 1)
            .filter(|&k| scene.get(cue, 1, k, j).is_none())
            .count()
    };
    assert!(missing(Cue::Pose3d, 3) > 0 && missing(Cue::Pose3d, 2) == 0);
    assert!(missing(Cue::Pose2d, 0) > 0 && missing(Cue::Box2d, 0) > 0);
    let mut future = vec![[0f64; 2]; c.t_pred];
    model
        .session(4)
        .unwrap()
        .predict(&scene, &mut future)
        .unwrap();
}

// ------------------------------------------------------- tracks' lifetimes

#[test]
fn tracks_appear_disappear_and_come_back_under_the_same_id() {
    let c = config("traj-tiny");
    let (dt, t_obs) = (c.dt, c.t_obs);
    let mut tracker = Tracker::new(&c, TrackerCapacity::at_rate(&c, 2, 1)).unwrap();
    let mut scene = tracker.scene();
    let at = |f: usize| f as f64 * dt;
    let live = |tr: &Tracker| tr.tracks().collect::<Vec<_>>();
    assert_eq!(
        tracker.fill_scene(1, &mut scene),
        Err(TrackerError::UnknownTrack { id: 1 })
    );
    // A (1) in frames 0..=2, B (2) from frame 0 on.
    for f in 0..=2 {
        let frame = [
            Observation::new(1, [f as f64, 0.0]),
            Observation::new(2, [0.0, f as f64]),
        ];
        tracker.observe(at(f), &frame).unwrap();
    }
    // B appears with its earlier frames missing
    tracker.fill_scene(2, &mut scene).unwrap();
    let present = |scene: &Scene, agent| {
        (0..t_obs)
            .map(|k| scene.get(Cue::Trajectory, agent, k, 0).is_some())
            .collect::<Vec<_>>()
    };
    let mut want = vec![false; t_obs];
    want[t_obs - 3..].fill(true);
    assert_eq!(present(&scene, 0), want);
    let last_a = 2 + t_obs - 1; // the last frame whose window still has A's frame 2
    for f in 3..=last_a {
        tracker
            .observe(at(f), &[Observation::new(2, [0.0, f as f64])])
            .unwrap();
        assert_eq!(
            live(&tracker),
            [1, 2],
            "frame {f}: A unseen for fewer than T_obs steps"
        );
        tracker.fill_scene(2, &mut scene).unwrap();
        assert_eq!(ids(&scene), ["2", "1"], "frame {f}");
    }
    // Both slots taken half a step later: a third track does not fit yet.
    let between = at(last_a) + dt / 2.0;
    assert_eq!(
        tracker.observe(between, &[Observation::new(3, [5.0, 5.0])]),
        Err(TrackerError::TooManyTracks {
            t: between,
            live: 3,
            capacity: 2
        })
    );
    // Unseen for T_obs steps: A is gone, its slot free for C.
    tracker
        .observe(at(last_a + 1), &[Observation::new(2, [0.0, 1.0])])
        .unwrap();
    assert_eq!(live(&tracker), [2]);
    assert_eq!(
        tracker.fill_scene(1, &mut scene),
        Err(TrackerError::UnknownTrack { id: 1 })
    );
    tracker.fill_scene(2, &mut scene).unwrap();
    assert_eq!(ids(&scene), ["2"]);
    tracker
        .observe(
            at(last_a + 2),
            &[
                Observation::new(2, [0.0, 2.0]),
                Observation::new(3, [5.0, 5.0]),
            ],
        )
        .unwrap();
    assert_eq!(live(&tracker), [2, 3]);
    // An empty frame moves time on; everyone unseen for T_obs steps goes.
    tracker.observe(at(last_a + 2 + t_obs - 1), &[]).unwrap();
    assert_eq!(live(&tracker), [2, 3]);
    assert_eq!(tracker.frame_tracks(), [] as [u64; 0]);
    tracker.observe(at(last_a + 2 + t_obs), &[]).unwrap();
    assert_eq!(live(&tracker), [] as [u64; 0]);
    // A comes back: a new track, only its new frame present.
    let back = last_a + 2 + t_obs + 1;
    tracker
        .observe(at(back), &[Observation::new(1, [9.0, 9.0])])
        .unwrap();
    tracker.fill_scene(1, &mut scene).unwrap();
    let mut want = vec![false; t_obs];
    want[t_obs - 1] = true;
    assert_eq!(
        (ids(&scene), present(&scene, 0)),
        (vec!["1".to_string()], want)
    );

    // A track back within T_obs steps is the same track, the gap missing.
    let mut tracker = Tracker::new(&c, TrackerCapacity::at_rate(&c, 2, 1)).unwrap();
    for f in [0, 1, 5] {
        tracker
            .observe(at(f), &[Observation::new(4, [f as f64, 0.0])])
            .unwrap();
    }
    tracker.fill_scene(4, &mut scene).unwrap();
    let frames: Vec<_> = (0..t_obs)
        .map(|k| scene.get(Cue::Trajectory, 0, k, 0).map(xy))
        .collect();
    let mut want = vec![None; t_obs];
    want[t_obs - 6] = Some([0.0, 0.0]);
    want[t_obs - 5] = Some([1.0, 0.0]);
    want[t_obs - 1] = Some([5.0, 0.0]);
    assert_eq!(frames, want);
    tracker.clear();
    assert_eq!((tracker.time(), live(&tracker)), (None, vec![]));
    tracker
        .observe(at(0), &[Observation::new(4, [0.0, 0.0])])
        .unwrap();
}

#[test]
fn neighbours_can_be_the_nearest_or_those_within_a_radius() {
    let c = config("traj-tiny");
    let mut tracker = Tracker::new(&c, TrackerCapacity::at_rate(&c, 8, 1)).unwrap();
    let mut scene = tracker.scene();
    // Track 4 is last seen one step earlier, 0.1 m from where the primary is now.
    tracker
        .observe(
            0.0,
            &[
                Observation::new(1, [5.0, 5.0]),
                Observation::new(4, [0.1, 0.0]),
            ],
        )
        .unwrap();
    let frame = [
        Observation::new(1, [0.0, 0.0]),
        Observation::new(9, [1.0, 0.0]),
        Observation::new(3, [0.0, 2.0]),
        Observation::new(5, [-2.0, 0.0]),
        Observation::new(7, [3.0, 0.0]),
    ];
    tracker.observe(c.dt, &frame).unwrap();
    assert_eq!(tracker.frame_tracks(), [1, 3, 5, 7, 9]);
    let mut kept = |nearest, radius| {
        tracker
            .fill_scene_with(1, Neighbours { nearest, radius }, &mut scene)
            .unwrap();
        ids(&scene).join(" ")
    };
    assert_eq!(kept(None, None), "1 3 4 5 7 9");
    assert_eq!(kept(Some(0), None), "1");
    assert_eq!(
        kept(Some(1), None),
        "1 4",
        "from its last observed position"
    );
    assert_eq!(kept(Some(2), None), "1 4 9");
    assert_eq!(
        kept(Some(3), None),
        "1 3 4 9",
        "a tie (3 and 5 at 2 m) by id"
    );
    assert_eq!(kept(Some(10), None), "1 3 4 5 7 9");
    assert_eq!(kept(None, Some(2.0)), "1 3 4 5 9", "the boundary is inside");
    assert_eq!(kept(None, Some(1.99)), "1 4 9");
    assert_eq!(kept(None, Some(0.0)), "1");
    assert_eq!(
        kept(Some(2), Some(2.0)),
        "1 4 9",
        "the radius, then the nearest"
    );
    assert_eq!(kept(Some(1), Some(0.05)), "1");
    for radius in [-1.0, f64::NAN, f64::INFINITY] {
        let e = tracker
            .fill_scene_with(
                1,
                Neighbours {
                    nearest: None,
                    radius: Some(radius),
                },
                &mut scene,
            )
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("neighbour radius {radius} is not a finite, non-negative number of metres")
        );
    }
}

// --------------------------------------------------------------- bad input

/// Everything a tracker shows: its time, frame, tracks and the scene of each.
fn state(tracker: &mut Tracker) -> String {
    let mut scene = tracker.scene();
    let mut out = format!(
        "{:?} {:?} {:?}\n",
        tracker.time(),
        tracker.frame_tracks(),
        tracker.tracks().collect::<Vec<_>>()
    );
    for id in tracker.tracks().collect::<Vec<_>>() {
        tracker.fill_scene(id, &mut scene).unwrap();
        out += &format!("{scene:?}\n");
    }
    out
}

#[test]
fn every_bad_frame_is_refused_with_its_error_and_changes_nothing() {
    let c = config("jta-tiny");
    let (dt, joints) = (c.dt, c.joints);
    let capacity = TrackerCapacity {
        tracks: 3,
        history: c.t_obs + 1,
    };
    let mut tracker = Tracker::new(&c, capacity).unwrap();
    let mut twin = Tracker::new(&c, capacity).unwrap(); // never sees a bad frame
    let pose: Vec<Option<[f64; 3]>> = (0..joints).map(|j| Some([j as f64, 0.0, 1.0])).collect();
    let good = |f: usize| {
        [1u64, 2]
            .map(|id| Observation::new(id, [f as f64, id as f64]).with_box_2d([1.0, 2.0, 3.0, 4.0]))
    };
    for f in 0..3 {
        tracker.observe(f as f64 * dt, &good(f)).unwrap();
        twin.observe(f as f64 * dt, &good(f)).unwrap();
    }
    let before = state(&mut twin);
    assert_eq!(state(&mut tracker), before);
    let t = 3.0 * dt;
    let last = 2.0 * dt;

    let mut bad_pose = pose.clone();
    bad_pose[4] = Some([0.0, f64::NAN, 0.0]);
    let short_pose = &pose[..joints - 1];
    let huge_pose: Vec<Option<[f64; 2]>> = vec![Some([1e39, 0.0]); joints];
    let ok = |id| Observation::new(id, [0.0, 0.0]);
    let mut cases: Vec<(f64, Vec<Observation>, String, Option<TrackerError>)> = vec![
        (f64::NAN, vec![ok(1)], "frame time NaN is not finite".into(), None),
        (f64::NEG_INFINITY, vec![ok(1)], "frame time -inf is not finite".into(), None),
        (f64::INFINITY, vec![], "frame time inf is not finite".into(), None),
        (
            -1e12,
            vec![ok(1)],
            format!("frame time -1e12 s is beyond ±{:e} s, where float64 no longer resolves the model step", 1e11 * dt),
            Some(TrackerError::BadTime { t: -1e12, limit: 1e11 * dt }),
        ),
        (
            1e12,
            vec![ok(1)],
            format!("frame time 1e12 s is beyond ±{:e} s, where float64 no longer resolves the model step", 1e11 * dt),
            Some(TrackerError::BadTime { t: 1e12, limit: 1e11 * dt }),
        ),
        (
            last,
            vec![ok(1)],
            format!("frame time {last} s is not after the previous frame's {last} s (times must increase)"),
            Some(TrackerError::TimeNotIncreasing { t: last, last }),
        ),
        (
            dt,
            vec![],
            format!("frame time {dt} s is not after the previous frame's {last} s (times must increase)"),
            Some(TrackerError::TimeNotIncreasing { t: dt, last }),
        ),
        (t, vec![ok(1), Observation::new(2, [f64::INFINITY, 0.0])], "track 2 xy: value inf is not finite".into(), None),
        (
            t,
            vec![ok(5), ok(1).with_box_2d([0.0, 1.0, f64::NAN, 2.0])],
            "track 1 box_2d: value NaN is not finite".into(),
            None,
        ),
        (
            t,
            vec![ok(1).with_box_3d([1e39, 0.0, 0.0, 0.0])],
            "track 1 box_3d: value 1e39 overflows float32".into(),
            Some(TrackerError::BadValue { id: 1, cue: Cue::Box3d, joint: None, value: 1e39 }),
        ),
        (t, vec![ok(1).with_pose_3d(&bad_pose)], "track 1 pose_3d joint 4: value NaN is not finite".into(), None),
        (
            t,
            vec![Observation::new(3, [0.0, -f64::MAX])],
            "track 3 xy: value -1.7976931348623157e308 overflows float32".into(),
            Some(TrackerError::BadValue { id: 3, cue: Cue::Trajectory, joint: None, value: -f64::MAX }),
        ),
        (
            t,
            vec![ok(2).with_pose_2d(&huge_pose)],
            "track 2 pose_2d joint 0: value 1e39 overflows float32".into(),
            Some(TrackerError::BadValue { id: 2, cue: Cue::Pose2d, joint: Some(0), value: 1e39 }),
        ),
        (
            t,
            vec![ok(1).with_pose_3d(short_pose)],
            format!("track 1 pose_3d has {} joints, the model has {joints}", joints - 1),
            Some(TrackerError::PoseJoints { id: 1, cue: Cue::Pose3d, expected: joints, found: joints - 1 }),
        ),
        (
            t,
            vec![ok(1), ok(2), ok(1)],
            "track id 1 appears more than once in the frame (expected each id at most once)".into(),
            Some(TrackerError::DuplicateId { id: 1 }),
        ),
        (
            // longer than the capacity: still the duplicate that is reported
            t,
            vec![ok(8), ok(7), ok(9), ok(7), ok(8)],
            "track id 7 appears more than once in the frame (expected each id at most once)".into(),
            Some(TrackerError::DuplicateId { id: 7 }),
        ),
        (
            t,
            vec![ok(1), ok(3), ok(4)],
            format!("the frame at {t} s would make 4 live tracks, more than the tracker's capacity of 3"),
            Some(TrackerError::TooManyTracks { t, live: 4, capacity: 3 }),
        ),
        (
            t,
            vec![ok(5), ok(6), ok(7), ok(8)],
            format!("the frame at {t} s would make 6 live tracks, more than the tracker's capacity of 3"),
            Some(TrackerError::TooManyTracks { t, live: 6, capacity: 3 }),
        ),
    ];
    // a full history: track 1 seen at 7 more times within the frame's window
    let mut full = Tracker::new(&c, capacity).unwrap();
    for i in 0..capacity.history {
        full.observe(i as f64 * dt / 8.0, &[ok(1)]).unwrap();
    }
    let full_before = state(&mut full);
    let tf = capacity.history as f64 * dt / 8.0;
    assert_eq!(
        full.observe(tf, &[ok(2), ok(1)]),
        Err(TrackerError::HistoryFull {
            id: 1,
            history: capacity.history,
            window_s: c.t_obs as f64 * dt
        })
    );
    assert_eq!(
        full.observe(tf, &[ok(1)]).unwrap_err().to_string(),
        format!(
            "track 1 already has {} observations within the last {} s (T_obs steps), all its history holds; expected a tracker with a history of at least {}",
            capacity.history,
            c.t_obs as f64 * dt,
            capacity.history + 1
        )
    );
    assert_eq!(state(&mut full), full_before);

    for (t, frame, message, error) in cases.drain(..) {
        let e = tracker.observe(t, &frame).unwrap_err();
        assert_eq!(e.to_string(), message);
        if let Some(error) = error {
            assert_eq!(e, error);
        }
        assert_eq!(
            state(&mut tracker),
            before,
            "{message}: the tracker changed"
        );
        // it converts to the library's error, the message kept
        let lib: Error = e.into();
        assert_eq!(lib.to_string(), format!("tracker: {message}"));
    }

    // Cues the model does not have (a jrdb model: trajectory and 2D box).
    let jrdb = config("jrdb-tiny");
    let mut j = Tracker::new(&jrdb, capacity).unwrap();
    j.observe(0.0, &[ok(1).with_box_2d([1.0, 2.0, 3.0, 4.0])])
        .unwrap();
    let j_before = state(&mut j);
    let p2 = vec![None; jrdb.joints];
    for (o, cue) in [
        (ok(1).with_box_3d([1.0; 4]), "box_3d"),
        (ok(1).with_pose_2d(&p2), "pose_2d"),
    ] {
        let e = j.observe(1.0, &[ok(2), o]).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("track 1 gives `{cue}`, a cue the model does not have")
        );
    }
    assert_eq!(state(&mut j), j_before);

    // After all that, the same good frame gives both trackers the same state.
    let mut frame = good(3).to_vec();
    frame.push(Observation::new(3, [0.5, 0.5]).with_pose_3d(&pose));
    tracker.observe(t, &frame).unwrap();
    twin.observe(t, &frame).unwrap();
    assert_eq!(state(&mut tracker), state(&mut twin));

    // Requests the tracker cannot serve.
    let mut scene = tracker.scene();
    assert_eq!(
        tracker.fill_scene(99, &mut scene),
        Err(TrackerError::UnknownTrack { id: 99 })
    );
    let e = tracker
        .fill_scene(1, &mut Scene::new(c.t_obs + 1, joints))
        .unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "scene is shaped for {} observed frames and {joints} joints, the tracker's model has {} and {joints}",
            c.t_obs + 1,
            c.t_obs
        )
    );
    for capacity in [
        TrackerCapacity {
            tracks: 0,
            history: 9,
        },
        TrackerCapacity {
            tracks: 9,
            history: 0,
        },
        TrackerCapacity {
            tracks: usize::MAX,
            history: 2,
        },
    ] {
        let e = Tracker::new(&c, capacity).unwrap_err();
        assert!(matches!(e, Error::InvalidArgument(_)), "{e}");
    }
}

/// `fill_scene_with` refused: the wrong scene, a bad radius, an unknown
/// track (never seen, expired, cleared), each with its exact error, checked
/// in that order; the scene passed in and the tracker are left as they were.
/// `Tracker::new` refuses an empty or absurd capacity.
#[test]
fn every_bad_request_is_refused_with_its_error_and_changes_nothing() {
    let c = config("jta-tiny");
    let (dt, t_obs, joints) = (c.dt, c.t_obs, c.joints);
    let mut tracker = Tracker::new(&c, TrackerCapacity::at_rate(&c, 4, 1)).unwrap();
    // 1 and 2 seen now, 3 last seen T_obs steps ago (expired), 4 never.
    tracker
        .observe(0.0, &[Observation::new(3, [9.0, 9.0])])
        .unwrap();
    let frame = [
        Observation::new(1, [0.0, 0.0]).with_box_2d([1.0, 2.0, 3.0, 4.0]),
        Observation::new(2, [1.0, 1.0]),
    ];
    tracker.observe(t_obs as f64 * dt, &frame).unwrap();
    assert_eq!(tracker.tracks().collect::<Vec<_>>(), [1, 2]);
    let before = state(&mut tracker);

    let radius = |r| Neighbours {
        nearest: Some(1),
        radius: Some(r),
    };
    // the scenes: the right shape, a frame more, a joint more, none at all
    let (right, long, other_joints, empty) = (0, 1, 2, 3);
    let mut scenes = [
        tracker.scene(),
        Scene::new(t_obs + 1, joints),
        Scene::new(t_obs, joints + 1),
        Scene::new(0, 0),
    ];
    let shape = |t, j| {
        (
            format!("scene is shaped for {t} observed frames and {j} joints, the tracker's model has {t_obs} and {joints}"),
            TrackerError::SceneShape { t_obs: t, joints: j, expected_t_obs: t_obs, expected_joints: joints },
        )
    };
    let bad_radius = |r: f64| {
        (
            format!("neighbour radius {r} is not a finite, non-negative number of metres"),
            TrackerError::BadRadius { radius: r },
        )
    };
    let unknown = |id: u64| {
        (
            format!("no live track has id {id}"),
            TrackerError::UnknownTrack { id },
        )
    };
    let cases = [
        (1, Neighbours::ALL, long, shape(t_obs + 1, joints)),
        (1, Neighbours::ALL, other_joints, shape(t_obs, joints + 1)),
        // the shape before the radius before the id
        (4, radius(f64::NAN), empty, shape(0, 0)),
        (4, radius(-1.0), right, bad_radius(-1.0)),
        (
            1,
            radius(f64::NEG_INFINITY),
            right,
            bad_radius(f64::NEG_INFINITY),
        ),
        (1, radius(f64::INFINITY), right, bad_radius(f64::INFINITY)),
        (1, radius(-1e-300), right, bad_radius(-1e-300)),
        (4, Neighbours::ALL, right, unknown(4)),
        (3, radius(1.0), right, unknown(3)),
        (u64::MAX, Neighbours::ALL, right, unknown(u64::MAX)),
    ];
    // Each scene holds something first: an error must leave it as it was.
    for scene in &mut scenes {
        scene.add_agent("kept");
    }
    for (id, neighbours, which, (message, error)) in cases {
        let scene = &mut scenes[which];
        let scene_before = format!("{scene:?}");
        let e = tracker.fill_scene_with(id, neighbours, scene).unwrap_err();
        assert_eq!(format!("{e:?}"), format!("{error:?}"), "{message}"); // NaN-safe
        assert_eq!(e.to_string(), message);
        assert_eq!(
            format!("{scene:?}"),
            scene_before,
            "{message}: the scene changed"
        );
        let lib: Error = e.into();
        assert_eq!(lib.to_string(), format!("tracker: {message}"));
    }
    // fill_scene is fill_scene_with(.., ALL, ..)
    assert_eq!(
        tracker.fill_scene(4, &mut scenes[right]),
        Err(TrackerError::UnknownTrack { id: 4 })
    );
    assert_eq!(
        tracker
            .fill_scene(1, &mut scenes[long])
            .unwrap_err()
            .to_string(),
        shape(t_obs + 1, joints).0
    );
    assert_eq!(
        state(&mut tracker),
        before,
        "a refused request changed the tracker"
    );
    // zero and negative zero are radii
    for r in [0.0, -0.0] {
        tracker
            .fill_scene_with(1, radius(r), &mut scenes[right])
            .unwrap();
        assert_eq!(ids(&scenes[right]), ["1"]);
    }
    // after clear, every id is unknown
    tracker.clear();
    for id in [1, 2, 3] {
        assert_eq!(
            tracker.fill_scene(id, &mut scenes[right]),
            Err(TrackerError::UnknownTrack { id })
        );
    }

    // Tracker::new
    for (capacity, message) in [
        (
            TrackerCapacity { tracks: 0, history: 9 },
            "invalid argument: tracker capacity must be at least 1 track and 1 observation, got 0 tracks and 9 observations",
        ),
        (
            TrackerCapacity { tracks: 9, history: 0 },
            "invalid argument: tracker capacity must be at least 1 track and 1 observation, got 9 tracks and 0 observations",
        ),
        (
            TrackerCapacity { tracks: usize::MAX, history: 2 },
            "invalid argument: tracker capacity of 18446744073709551615 tracks × 2 observations is too large",
        ),
        (
            TrackerCapacity { tracks: 1 << 40, history: 1 << 20 },
            "invalid argument: tracker capacity of 1099511627776 tracks × 1048576 observations is too large",
        ),
        (
            // Past the limit (a stream with frames microseconds apart once asked for 54 GB and aborted).
            TrackerCapacity { tracks: 1024, history: 3_300_000 },
            "invalid argument: tracker capacity of 1024 tracks × 3300000 observations needs about 3274218 MiB, \
             more than the 4096 MiB a tracker may hold",
        ),
    ] {
        let e = Tracker::new(&c, capacity).unwrap_err();
        assert!(matches!(e, Error::InvalidArgument(_)), "{e}");
        assert_eq!(e.to_string(), message);
    }
}
