//! The demo's summary: a table for people, a JSON object for scripts, and a PNG.

use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;
use serde::Serialize;
use sim_backend::world::{Scene, Shape};

use super::monitor::{GoalEvent, Monitor};
use crate::bench::stats::Summary;

use episode::summary::RunSummary;

/// The demo's result (`--json`): the keys every run's summary has ([`RunSummary`], the same as `urcem episode`'s),
/// plus the reaction samples `urcem bench reaction` reads (not in the JSON).
#[derive(Debug, Clone, Serialize)]
pub struct DemoSummary {
    /// The keys every run's summary has (flattened into the same JSON object).
    #[serde(flatten)]
    pub run: RunSummary,
    /// Every reaction latency, ms, in order (for `urcem bench reaction`; not in the JSON).
    #[serde(skip)]
    pub reaction_samples_ms: Vec<f64>,
    /// Per reaction, ms from the intruding frame to the first command from a plan that had seen it (the
    /// pipeline part of the reaction; for `urcem bench reaction`, not in the JSON).
    #[serde(skip)]
    pub replan_samples_ms: Vec<f64>,
    /// Per reaction, (stamp of the intruding mocap frame, stamp of the reacting command), CLOCK_MONOTONIC ns (for
    /// `urcem bench reaction`; not in the JSON).
    #[serde(skip)]
    pub reaction_at_ns: Vec<(u64, u64)>,
}

impl DemoSummary {
    /// Builds the summary from what the monitor saw; `counted` are the goals as the scenario counts them (reached
    /// by the true arm, [`super::goals::GoalJudge`]), their times from `motion_start` (s on the monitor's clock: the
    /// servo's first Following state; 0 when it never moved).
    pub fn from_monitor(
        scenario: &str,
        n_goals: usize,
        counted: &[GoalEvent],
        motion_start: Option<f64>,
        m: &Monitor,
        duration_s: f64,
        seed: u64,
    ) -> Self {
        let goals = episode::summary::goal_results(n_goals, counted, motion_start.unwrap_or(0.0));
        let tick = Summary::of(&mut m.planner_tick_ms.clone());
        let mut per: Vec<f64> = m.servo_period_err_us.iter().map(|v| v.abs()).collect();
        let per = Summary::of(&mut per);
        let reaction = Summary::of(&mut m.reaction_ms.clone());
        let opt = |v: f64| if v.is_finite() { Some(v) } else { None };
        let run = RunSummary {
            scenario: scenario.to_string(),
            success: false,
            failure: None,
            goals,
            collisions: m.truth.collisions,
            protective_stops: m.truth.protective_stops,
            protective_stop_causes: m.truth.stops.iter().map(|s| s.describe()).collect(),
            min_clearance_m: m.truth.min_clearance_m,
            min_clearance_part: m.truth.min_clearance_at.as_ref().map(|a| a.0.clone()),
            min_clearance_body: m.truth.min_clearance_at.as_ref().map(|a| a.1.clone()),
            min_self_clearance_m: m.truth.min_self_clearance_m,
            min_self_clearance_parts: m
                .truth
                .min_self_clearance_parts
                .clone()
                .map(|(a, b)| [a, b]),
            min_pushable_clearance_m: m.truth.min_pushable_clearance_m,
            planned_min_clearance_m: m.planned_min_clearance_m,
            truth_frames: m.truth.frames,
            truth_steps_missed: m.truth.steps_missed,
            truth_steps: m
                .truth
                .first_step
                .zip(m.truth.last_step)
                .map(|(a, b)| [a, b]),
            planner_tick_p50_ms: tick.p50,
            planner_tick_p99_ms: tick.p99,
            planner_ticks: tick.n,
            mocap_ticks: m.mocap_ticks,
            servo_period_err_p99_us: per.p99,
            servo_overruns: m.last_servo.map_or(0, |s| s.overruns),
            reaction_latency_p50_ms: opt(reaction.p50),
            reaction_latency_p99_ms: opt(reaction.p99),
            reaction_latency_max_ms: opt(reaction.max),
            reactions: reaction.n,
            invalid_obstacles_max: m.invalid_obstacles_max,
            max_tracking_err_rad: m.samples.iter().map(|s| s.tracking_err).fold(0.0, f64::max),
            max_cmd_accel_rad_s2: m.max_cmd_accel,
            max_cmd_vel_rad_s: m.max_cmd_vel,
            rest_after_planner_kill_s: None,
            goals_after_restart: None,
            goals_reached_before_restart: m.planner_restarts.first().map(|r| r.1),
            resumed_at_goal: m.planner_restarts.first().map(|r| r.2),
            mocap_stops: m.mocap_stops.len(),
            mocap_lost_bodies: m.mocap_stops.iter().map(|(_, b)| b.clone()).collect(),
            rest_after_mocap_loss_s: episode::summary::rest_after_first_stop(
                &m.mocap_stops,
                &m.cmd_speed,
            ),
            duration_s,
            seed,
        };
        Self {
            run,
            reaction_samples_ms: m.reaction_ms.clone(),
            // (A reaction still pending at the end has its replan time but no reaction: left out.)
            replan_samples_ms: m.replan_ms[..m.replan_ms.len().min(m.reaction_ms.len())].to_vec(),
            reaction_at_ns: m.reaction_at_ns.clone(),
        }
    }

    /// The table printed at the end.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let r = &self.run;
        let _ = writeln!(
            s,
            "urcem demo: {} (seed {}, {:.1} s)",
            r.scenario, r.seed, r.duration_s
        );
        episode::summary::write_goal_rows(&mut s, &r.goals);
        let fmt =
            |v: Option<f64>, unit: &str| v.map_or("n/a".to_string(), |v| format!("{v:.2} {unit}"));
        r.write_mesh_clearances(&mut s, "truth: ");
        let _ = writeln!(
            s,
            "  min planned clearance  {:.4} m (planner's capsules along its best plans)",
            r.planned_min_clearance_m
        );
        let _ = writeln!(
            s,
            "  collisions             {} (truth: contact on the official meshes)",
            r.collisions
        );
        let _ = writeln!(
            s,
            "  protective stops       {} (truth: the simulated controller)",
            r.protective_stops
        );
        for c in &r.protective_stop_causes {
            let _ = writeln!(s, "    {c}");
        }
        let _ = writeln!(
            s,
            "  truth                  {} WorldTruth frames, {} steps missed",
            r.truth_frames, r.truth_steps_missed
        );
        let _ = writeln!(
            s,
            "  planner tick           p50 {:.2} ms, p99 {:.2} ms ({} ticks)",
            r.planner_tick_p50_ms, r.planner_tick_p99_ms, r.planner_ticks
        );
        let _ = writeln!(
            s,
            "  servo period error     p99 {:.0} µs, {} overruns",
            r.servo_period_err_p99_us, r.servo_overruns
        );
        let _ = writeln!(
            s,
            "  reaction latency       p50 {}, p99 {}, max {} ({} reactions)",
            fmt(r.reaction_latency_p50_ms, "ms"),
            fmt(r.reaction_latency_p99_ms, "ms"),
            fmt(r.reaction_latency_max_ms, "ms"),
            r.reactions
        );
        let _ = writeln!(
            s,
            "  max tracking error     {:.4} rad",
            r.max_tracking_err_rad
        );
        r.write_mocap_lost(&mut s);
        r.write_planner_restart(&mut s);
        r.write_result(&mut s);
        s
    }
}

/// Writes `demo.png`: the TCP path over the obstacles (top view), cost, clearance and tracking error over time.
pub fn plot(path: &Path, scene: &Scene, m: &Monitor) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1400, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(700);
    let panels = right.split_evenly((3, 1));

    // Top view (x, y) of the TCP path with obstacles and goals.
    let xs: Vec<f64> = m.samples.iter().map(|s| s.tcp.x).collect();
    let ys: Vec<f64> = m.samples.iter().map(|s| s.tcp.y).collect();
    let (mut x0, mut x1, mut y0, mut y1) = (-0.7_f64, 0.7_f64, -1.0_f64, 0.1_f64);
    for (&x, &y) in xs.iter().zip(&ys) {
        x0 = x0.min(x - 0.05);
        x1 = x1.max(x + 0.05);
        y0 = y0.min(y - 0.05);
        y1 = y1.max(y + 0.05);
    }
    let mut chart = ChartBuilder::on(&left)
        .caption(
            format!("{}: TCP path (top view)", scene.name),
            ("sans-serif", 22),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .draw()?;
    for o in &scene.obstacles {
        let p = o.pose.pos;
        match o.shape {
            Shape::Sphere { radius } => {
                let pts: Vec<(f64, f64)> = (0..=48)
                    .map(|k| k as f64 / 48.0 * std::f64::consts::TAU)
                    .map(|a| (p.x + radius * a.cos(), p.y + radius * a.sin()))
                    .collect();
                chart.draw_series(std::iter::once(Polygon::new(pts, RED.mix(0.35))))?;
            }
            Shape::Box { half_extents } if half_extents.z < 0.1 => {} // the table: everything is above it
            Shape::Box { half_extents } => {
                chart.draw_series(std::iter::once(Rectangle::new(
                    [
                        (p.x - half_extents.x, p.y - half_extents.y),
                        (p.x + half_extents.x, p.y + half_extents.y),
                    ],
                    RED.mix(0.35).filled(),
                )))?;
            }
            _ => {}
        }
    }
    if !m.obstacle_trail.is_empty() {
        chart.draw_series(
            m.obstacle_trail
                .iter()
                .step_by(4)
                .map(|&(x, y)| Circle::new((x, y), 2, RED.mix(0.3).filled())),
        )?;
    }
    for g in &scene.task.goals {
        chart.draw_series(std::iter::once(Cross::new(
            (g.position.x, g.position.y),
            6,
            GREEN.stroke_width(2),
        )))?;
    }
    if let Some(push) = &scene.task.push {
        for pad in &push.pads {
            chart.draw_series(std::iter::once(Circle::new(
                (pad[0], pad[1]),
                8,
                GREEN.stroke_width(2),
            )))?;
        }
        chart.draw_series(LineSeries::new(
            m.pushable_trail.iter().map(|&(_, x, y)| (x, y)),
            MAGENTA.stroke_width(2),
        ))?;
    }
    chart.draw_series(LineSeries::new(
        xs.iter().copied().zip(ys.iter().copied()),
        BLUE.stroke_width(2),
    ))?;

    let t_end = m.samples.last().map_or(1.0, |s| s.t.max(1.0));
    let of_samples = |f: fn(&super::monitor::Sample) -> f64| -> Vec<(f64, f64)> {
        m.samples.iter().map(|s| (s.t, f(s))).collect()
    };
    // The clearance is the truth's (every 4th frame of 500 Hz is plenty for the plot).
    let truth_clearance: Vec<(f64, f64)> = m
        .truth
        .clearance_series
        .iter()
        .step_by(4)
        .map(|&(t, c)| (t, c.min(0.3)))
        .collect();
    type Panel<'a> = (&'a str, &'a str, Vec<(f64, f64)>);
    let series: [Panel<'_>; 3] = [
        ("best cost", "cost", of_samples(|s| s.cost)),
        (
            "mesh clearance to obstacles, truth (m)",
            "m",
            truth_clearance,
        ),
        (
            "tracking error |q - planned q| (rad)",
            "rad",
            of_samples(|s| s.tracking_err),
        ),
    ];
    for (panel, (title, unit, vals)) in panels.iter().zip(series) {
        let vals: Vec<(f64, f64)> = vals.into_iter().filter(|(_, v)| v.is_finite()).collect();
        let (lo, hi) = vals.iter().fold((0.0_f64, 1e-6_f64), |(lo, hi), &(_, v)| {
            (lo.min(v), hi.max(v))
        });
        let mut c = ChartBuilder::on(panel)
            .caption(title, ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_end, lo..hi * 1.05)?;
        c.configure_mesh().x_desc("t (s)").y_desc(unit).draw()?;
        c.draw_series(LineSeries::new(vals, BLUE))?;
        for g in &m.goals.reached {
            c.draw_series(std::iter::once(PathElement::new(
                vec![(g.t, lo), (g.t, hi)],
                GREEN.mix(0.6),
            )))?;
        }
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
