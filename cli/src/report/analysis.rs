//! The analysis of a recording: every figure of `urcem report` ([`Summary`]) and the time series the plots draw
//! ([`Series`]), read from the raw `/urcem/...` frame channels of the MCAP.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::Serialize;
use shm_types::{
    Frame, JointState, MocapFrame, MocapStatus, PlannerStatus, ServoState, ServoStatus,
    TaskOutcome, TaskStatus, VelocitySegment, WorldTruth,
};
use sim_backend::world::{Robot, Scene};

use crate::demo::truth::{ProtectiveStop, TruthWatch};
use crate::ops::codec::{self, from_bytes};
use crate::ops::metrics::{quantile, tracking_error};
use crate::ops::reader::{self, Recording};

/// UR's safety_mode code of a protective stop (`drivers::rtde::codes`).
const PROTECTIVE_STOP: i32 = drivers::rtde::codes::SafetyModeCode::ProtectiveStop as i32;

/// Median, 99th percentile and maximum of a quantity.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Stat {
    /// Samples.
    pub n: usize,
    /// Median.
    pub p50: f64,
    /// 99th percentile (nearest rank).
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

impl Stat {
    /// Of `values` (non-finite values ignored); `None` when there are none.
    pub fn of(values: &[f64]) -> Option<Stat> {
        Some(Stat {
            n: values.len(),
            p50: quantile(values, 0.5)?,
            p99: quantile(values, 0.99)?,
            max: values
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .fold(f64::NEG_INFINITY, f64::max),
        })
    }
}

/// Messages and rate of one topic.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TopicStats {
    /// MCAP topic.
    pub topic: String,
    /// Messages.
    pub messages: u64,
    /// Mean rate over the topic's own first-to-last span, Hz.
    pub rate_hz: f64,
}

/// A servo state transition.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Transition {
    /// Time since the start of the recording, s.
    pub t_s: f64,
    /// State before.
    pub from: String,
    /// State after.
    pub to: String,
}

/// The servo loop (from `/urcem/status/servo`; counters are the increase during the recording).
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct ServoSummary {
    /// Status frames.
    pub frames: u64,
    /// Wake-up time minus deadline, µs.
    pub period_err_us: Option<Stat>,
    /// Work per tick, µs.
    pub tick_work_us: Option<Stat>,
    /// Segment arrival to command on the wire, µs.
    pub command_latency_us: Option<Stat>,
    /// Ticks that started more than a period late.
    pub overruns: u64,
    /// Whole periods skipped.
    pub missed_ticks: u64,
    /// Ramps to zero because no usable segment was there.
    pub watchdog_trips: u64,
    /// Segments rejected as stale.
    pub segments_stale: u64,
    /// Segments rejected as invalid.
    pub segments_invalid: u64,
    /// Times the arm was off the plan.
    pub off_plan: u64,
    /// State transitions seen.
    pub transitions: Vec<Transition>,
}

/// A goal reached.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct GoalReached {
    /// Index of the goal in the task sequence.
    pub goal_index: u32,
    /// Time since the start of the recording, s.
    pub t_s: f64,
    /// Time since the previous goal was reached (or since the start), s.
    pub dt_s: f64,
}

/// The planner (from `/urcem/status/planner`).
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct PlannerSummary {
    /// Status frames.
    pub frames: u64,
    /// Tick duration, ms.
    pub tick_ms: Option<Stat>,
    /// Ticks skipped (increase during the recording).
    pub skipped: u64,
    /// Best cost of the first and last tick, and the lowest.
    pub best_cost_first: f64,
    /// See `best_cost_first`.
    pub best_cost_last: f64,
    /// See `best_cost_first`.
    pub best_cost_min: f64,
    /// Lowest clearance along any best plan (the planner's capsules against the obstacles it believed in), m:
    /// what was planned, not what happened.
    pub planned_min_clearance_m: f64,
    /// Ticks whose best plan had clearance < 0 in the planner's model (not a collision: a plan).
    pub planned_clearance_below_zero_ticks: u64,
    /// Goals reached, from `goals_reached` increments.
    pub goals: Vec<GoalReached>,
}

/// Mocap ingest (from `/urcem/mocap` and `/urcem/status/mocap`).
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct MocapSummary {
    /// Mocap frames recorded.
    pub frames: u64,
    /// Packet arrival to frame published, µs.
    pub latency_us: Option<Stat>,
    /// Frames with at least one invalid body.
    pub frames_with_invalid_bodies: u64,
    /// Most invalid bodies in one frame.
    pub max_invalid_bodies: u32,
    /// Frame-number gaps (increase during the recording).
    pub gaps: u64,
    /// Packets dropped (increase during the recording).
    pub drops: u64,
}

/// The arm (from `/urcem/joint_state` and `/urcem/segment`).
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct RobotSummary {
    /// Joint states recorded.
    pub frames: u64,
    /// |q − planned q| (largest joint) against the segment being followed, rad.
    pub tracking_err_rad: Option<Stat>,
    /// Times (s since the start) at which the robot's safety_mode (as the servo received it) became 3
    /// (PROTECTIVE_STOP).
    pub protective_stops: Vec<f64>,
}

/// The simulated world's truth (from `/urcem/truth`: urcem-sim's `WorldTruth`, UR's official collision meshes
/// against the scene's true bodies).
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct TruthSummary {
    /// Truth frames recorded.
    pub frames: u64,
    /// Simulator steps between the first and the last frame that no recorded frame reports (a minimum may lie in
    /// them).
    pub steps_missed: u64,
    /// Minimum mesh clearance robot–obstacles, m.
    pub min_clearance_m: f64,
    /// The robot part of `min_clearance_m`.
    pub min_clearance_part: Option<String>,
    /// The obstacle of `min_clearance_m`.
    pub min_clearance_body: Option<String>,
    /// When, s since the start.
    pub min_clearance_t_s: Option<f64>,
    /// Minimum self clearance (meshes of links without a common joint), m.
    pub min_self_clearance_m: f64,
    /// Minimum clearance to the pushables, m (pushing touches them by design).
    pub min_pushable_clearance_m: f64,
    /// Transitions into contact with an obstacle or with itself.
    pub collisions: u64,
    /// Frames in such contact.
    pub contact_frames: u64,
    /// The simulated controller's protective stops, with their causes.
    pub protective_stops: Vec<ProtectiveStop>,
}

/// The summary of a run.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Summary {
    /// The recording.
    pub file: PathBuf,
    /// The file had no footer (recorder killed): this covers it up to its last complete chunk.
    pub truncated: bool,
    /// First to last message, s.
    pub duration_s: f64,
    /// Every topic.
    pub topics: Vec<TopicStats>,
    /// Servo loop, if recorded.
    pub servo: Option<ServoSummary>,
    /// Planner, if recorded.
    pub planner: Option<PlannerSummary>,
    /// Mocap, if recorded.
    pub mocap: Option<MocapSummary>,
    /// Arm, if recorded.
    pub robot: Option<RobotSummary>,
    /// The simulated world's truth, when the recording has `/urcem/truth`.
    pub truth: Option<TruthSummary>,
    /// Collisions: transitions into contact on the truth's meshes (`truth.collisions`); null when the recording has
    /// no truth (it cannot tell).
    pub collisions: Option<u64>,
    /// The recorder's own statistics (messages written, dropped per topic), if the file was finalised.
    pub recorder: BTreeMap<String, String>,
    /// Every task the planner answered (`/urcem/status/task`), in the order it took them, each as it was last
    /// seen: the outcome of `urcem task --json`, plus `started_s` since the start of the recording.
    pub tasks: Vec<serde_json::Value>,
    /// The same tasks for people (`urcem task` lines, with their start).
    #[serde(skip)]
    pub task_lines: Vec<String>,
}

/// Time series for the plots (t in s since the start of the recording).
#[derive(Debug, Clone, Default)]
pub struct Series {
    /// Planner best cost.
    pub cost: Vec<(f64, f64)>,
    /// Planner minimum clearance (planned), m.
    pub clearance: Vec<(f64, f64)>,
    /// The truth's mesh clearance to obstacles, m.
    pub truth_clearance: Vec<(f64, f64)>,
    /// Tracking error, rad.
    pub tracking: Vec<(f64, f64)>,
    /// Servo period error samples, µs.
    pub period_err_us: Vec<f64>,
    /// Planner tick samples, ms.
    pub tick_ms: Vec<f64>,
    /// Mocap latency samples, µs.
    pub mocap_latency_us: Vec<f64>,
    /// Measured TCP positions (x, y), m.
    pub tcp_xy: Vec<(f64, f64)>,
    /// Goal positions (x, y), m (from the scene).
    pub goals_xy: Vec<(f64, f64)>,
}

fn decode_all<F: Frame>(rec: &Recording) -> Vec<F> {
    let topic = codec::topic::<F>();
    rec.topic(&topic)
        .filter_map(|m| from_bytes::<F>(&m.data).ok())
        .collect()
}

/// The tasks of the recording: each id's last published outcome (current or ended), by start.
fn tasks(rec: &Recording, secs: &dyn Fn(u64) -> f64) -> (Vec<serde_json::Value>, Vec<String>) {
    let mut last: HashMap<u64, TaskOutcome> = HashMap::new();
    for st in decode_all::<TaskStatus>(rec) {
        for o in std::iter::once(&st.current).chain(st.recent()) {
            if o.id != 0 {
                last.insert(o.id, *o);
            }
        }
    }
    let mut v: Vec<TaskOutcome> = last.into_values().collect();
    v.sort_by_key(|o| (o.started_ns, o.id));
    v.iter()
        .map(|o| {
            let mut j = planner::client::outcome_json(o);
            j["started_s"] = serde_json::json!(secs(o.started_ns));
            let line = format!(
                "at {:>7.2} s {}",
                secs(o.started_ns),
                crate::task::outcome_line(o)
            );
            (j, line)
        })
        .unzip()
}

fn servo_state_name(v: u32) -> String {
    ServoState::from_u32(v)
        .map(|s| format!("{s:?}"))
        .unwrap_or_else(|| format!("unknown({v})"))
}

/// Counter increase over a run of status frames: last − first, or last when the first frame is the publisher's
/// first tick (the recording covers the whole run).
fn delta(first: u64, last: u64, from_start: bool) -> u64 {
    if from_start {
        last
    } else {
        last.saturating_sub(first)
    }
}

/// The summary and plot series of a recording. `robot` (optional) turns joint states into TCP positions.
pub fn analyze(
    rec: &Recording,
    file: &Path,
    robot: Option<&Robot>,
    scene: Option<&Scene>,
) -> (Summary, Series) {
    let mut s = Summary {
        file: file.to_path_buf(),
        truncated: rec.truncated,
        ..Default::default()
    };
    let mut series = Series::default();
    if let Some(m) = rec.metadata.get("urcem.recorder_stats") {
        s.recorder = m.clone();
    }
    // Time base: the earliest frame stamp (CLOCK_MONOTONIC) of the raw channels.
    let raw = |m: &&reader::Msg| m.topic.starts_with("/urcem/");
    let t0 = rec
        .messages
        .iter()
        .filter(raw)
        .map(|m| m.publish_time)
        .filter(|&t| t > 0)
        .min()
        .unwrap_or(0);
    let secs = |stamp: u64| (stamp as i128 - t0 as i128) as f64 * 1e-9;

    // Topics.
    let mut by_topic: BTreeMap<&str, (u64, u64, u64)> = BTreeMap::new();
    for m in &rec.messages {
        let e = by_topic.entry(&m.topic).or_insert((0, u64::MAX, 0));
        e.0 += 1;
        e.1 = e.1.min(m.log_time);
        e.2 = e.2.max(m.log_time);
    }
    let (lo, hi) = by_topic
        .values()
        .fold((u64::MAX, 0), |(lo, hi), e| (lo.min(e.1), hi.max(e.2)));
    s.duration_s = if hi > lo {
        (hi - lo) as f64 * 1e-9
    } else {
        0.0
    };
    s.topics = by_topic
        .iter()
        .map(|(t, &(n, a, b))| TopicStats {
            topic: t.to_string(),
            messages: n,
            rate_hz: if n > 1 && b > a {
                (n - 1) as f64 / ((b - a) as f64 * 1e-9)
            } else {
                0.0
            },
        })
        .collect();

    // Servo.
    let servo: Vec<ServoStatus> = decode_all(rec);
    if let (Some(first), Some(last)) = (servo.first(), servo.last()) {
        let from_start = first.ticks <= 1;
        let mut sv = ServoSummary {
            frames: servo.len() as u64,
            overruns: delta(first.overruns, last.overruns, from_start),
            missed_ticks: delta(first.missed_ticks, last.missed_ticks, from_start),
            watchdog_trips: delta(first.watchdog_trips, last.watchdog_trips, from_start),
            segments_stale: delta(first.segments_stale, last.segments_stale, from_start),
            segments_invalid: delta(first.segments_invalid, last.segments_invalid, from_start),
            off_plan: delta(first.off_plan, last.off_plan, from_start),
            ..Default::default()
        };
        series.period_err_us = servo
            .iter()
            .map(|f| f.period_err_ns as f64 * 1e-3)
            .collect();
        sv.period_err_us = Stat::of(&series.period_err_us);
        sv.tick_work_us = Stat::of(
            &servo
                .iter()
                .map(|f| f.tick_work_ns as f64 * 1e-3)
                .collect::<Vec<_>>(),
        );
        sv.command_latency_us = Stat::of(
            &servo
                .iter()
                .filter(|f| f.command_latency_ns > 0)
                .map(|f| f.command_latency_ns as f64 * 1e-3)
                .collect::<Vec<_>>(),
        );
        for w in servo.windows(2) {
            if w[1].state != w[0].state {
                sv.transitions.push(Transition {
                    t_s: secs(w[1].header.stamp_ns),
                    from: servo_state_name(w[0].state),
                    to: servo_state_name(w[1].state),
                });
            }
        }
        s.servo = Some(sv);
    }

    // Planner.
    let planner: Vec<PlannerStatus> = decode_all(rec);
    if let (Some(first), Some(last)) = (planner.first(), planner.last()) {
        let mut pl = PlannerSummary {
            frames: planner.len() as u64,
            skipped: delta(first.skipped, last.skipped, first.ticks <= 1),
            best_cost_first: first.best_cost,
            best_cost_last: last.best_cost,
            best_cost_min: planner
                .iter()
                .map(|p| p.best_cost)
                .fold(f64::INFINITY, f64::min),
            planned_min_clearance_m: planner
                .iter()
                .map(|p| p.min_clearance_m)
                .fold(f64::INFINITY, f64::min),
            planned_clearance_below_zero_ticks: planner
                .iter()
                .filter(|p| p.min_clearance_m < 0.0)
                .count() as u64,
            ..Default::default()
        };
        series.tick_ms = planner.iter().map(|p| p.tick_ns as f64 * 1e-6).collect();
        pl.tick_ms = Stat::of(&series.tick_ms);
        series.cost = planner
            .iter()
            .map(|p| (secs(p.header.stamp_ns), p.best_cost))
            .collect();
        series.clearance = planner
            .iter()
            .map(|p| (secs(p.header.stamp_ns), p.min_clearance_m))
            .collect();
        let mut last_t = 0.0;
        for w in planner.windows(2) {
            if w[1].goals_reached > w[0].goals_reached {
                let t = secs(w[1].header.stamp_ns);
                pl.goals.push(GoalReached {
                    goal_index: w[0].goal_index,
                    t_s: t,
                    dt_s: t - last_t,
                });
                last_t = t;
            }
        }
        s.planner = Some(pl);
    }

    // The truth: collisions, mesh clearance, protective stops (one home for how frames are judged: the demo's).
    let truth: Vec<WorldTruth> = decode_all(rec);
    if !truth.is_empty() {
        let mut w = TruthWatch::new(t0);
        w.log = false;
        for f in &truth {
            w.on_frame(f);
        }
        series.truth_clearance = w.clearance_series.iter().step_by(4).copied().collect();
        s.collisions = Some(w.collisions as u64);
        s.truth = Some(TruthSummary {
            frames: w.frames,
            steps_missed: w.steps_missed,
            min_clearance_m: w.min_clearance_m,
            min_clearance_part: w.min_clearance_at.as_ref().map(|a| a.0.clone()),
            min_clearance_body: w.min_clearance_at.as_ref().map(|a| a.1.clone()),
            min_clearance_t_s: w.min_clearance_t_s,
            min_self_clearance_m: w.min_self_clearance_m,
            min_pushable_clearance_m: w.min_pushable_clearance_m,
            collisions: w.collisions as u64,
            contact_frames: w.contact_frames,
            protective_stops: w.stops,
        });
    }

    // Mocap.
    let mocap: Vec<MocapFrame> = decode_all(rec);
    let mocap_status: Vec<MocapStatus> = decode_all(rec);
    if !mocap.is_empty() || !mocap_status.is_empty() {
        let mut mo = MocapSummary {
            frames: mocap.len() as u64,
            ..Default::default()
        };
        for f in &mocap {
            let invalid = f.bodies().iter().filter(|b| !b.is_valid()).count() as u32;
            if invalid > 0 {
                mo.frames_with_invalid_bodies += 1;
            }
            mo.max_invalid_bodies = mo.max_invalid_bodies.max(invalid);
        }
        if let (Some(first), Some(last)) = (mocap_status.first(), mocap_status.last()) {
            let from_start = first.frames <= 1;
            mo.gaps = delta(first.gaps, last.gaps, from_start);
            mo.drops = delta(first.drops, last.drops, from_start);
        }
        series.mocap_latency_us = mocap_status
            .iter()
            .filter(|m| m.latency_ns > 0)
            .map(|m| m.latency_ns as f64 * 1e-3)
            .collect();
        mo.latency_us = Stat::of(&series.mocap_latency_us);
        s.mocap = Some(mo);
    }

    // Arm: protective stops, tracking error, TCP path.
    let js: Vec<JointState> = decode_all(rec);
    if !js.is_empty() {
        let seg_topic = codec::topic::<VelocitySegment>();
        let segs: Vec<&reader::Msg> = rec.topic(&seg_topic).collect();
        let by_seq: HashMap<u64, usize> = segs
            .iter()
            .enumerate()
            .filter_map(|(i, m)| {
                from_bytes::<VelocitySegment>(&m.data)
                    .ok()
                    .map(|f| (f.header.seq, i))
            })
            .collect();
        // Segments by stamp, for joint states that do not name theirs.
        let mut by_stamp: Vec<(u64, usize)> = segs
            .iter()
            .enumerate()
            .map(|(i, m)| (m.publish_time, i))
            .collect();
        by_stamp.sort_unstable();
        let mut cache: Option<(usize, VelocitySegment)> = None;
        let mut rb = RobotSummary {
            frames: js.len() as u64,
            ..Default::default()
        };
        let mut errs = Vec::new();
        let mut prev_safety = 1;
        let stride = js.len().div_ceil(5000).max(1);
        for (k, j) in js.iter().enumerate() {
            if j.safety_mode == PROTECTIVE_STOP && prev_safety != PROTECTIVE_STOP {
                rb.protective_stops.push(secs(j.header.stamp_ns));
            }
            prev_safety = j.safety_mode;
            let idx = by_seq
                .get(&j.segment_seq)
                .copied()
                .filter(|_| j.segment_seq != 0)
                .or_else(|| {
                    let p = by_stamp.partition_point(|&(t, _)| t <= j.header.stamp_ns);
                    p.checked_sub(1).map(|i| by_stamp[i].1)
                });
            if let Some(i) = idx {
                if cache.as_ref().is_none_or(|(ci, _)| *ci != i)
                    && let Ok(seg) = from_bytes::<VelocitySegment>(&segs[i].data)
                {
                    cache = Some((i, seg));
                }
                if let Some((ci, seg)) = &cache
                    && *ci == i
                    && let Some(e) = tracking_error(seg, &j.q, j.header.stamp_ns)
                {
                    errs.push(e);
                    series.tracking.push((secs(j.header.stamp_ns), e));
                }
            }
            if let Some(r) = robot
                && k % stride == 0
            {
                let p = r.fk(&j.q).tcp_position;
                series.tcp_xy.push((p.x, p.y));
            }
        }
        rb.tracking_err_rad = Stat::of(&errs);
        s.robot = Some(rb);
    }
    (s.tasks, s.task_lines) = tasks(rec, &secs);
    if let Some(sc) = scene {
        series.goals_xy = sc
            .task
            .goals
            .iter()
            .map(|g| (g.position.x, g.position.y))
            .collect();
    }
    (s, series)
}
