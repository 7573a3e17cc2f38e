//! The summary of a run as the table `urcem report` prints on stdout.

use super::analysis::{Stat, Summary};

fn fmt_stat(s: &Option<Stat>, unit: &str) -> String {
    match s {
        Some(s) => format!(
            "p50 {:.1} / p99 {:.1} / max {:.1} {unit} (n {})",
            s.p50, s.p99, s.max, s.n
        ),
        None => "-".into(),
    }
}

/// The summary as a table on stdout.
pub fn print_table(s: &Summary) {
    println!(
        "recording {}{}: {:.1} s",
        s.file.display(),
        if s.truncated {
            " (not finalised: read up to its last complete chunk)"
        } else {
            ""
        },
        s.duration_s
    );
    println!("{:<26} {:>10} {:>10}", "topic", "messages", "rate Hz");
    for t in &s.topics {
        println!("{:<26} {:>10} {:>10.1}", t.topic, t.messages, t.rate_hz);
    }
    if let Some(sv) = &s.servo {
        println!(
            "servo     period error   {}",
            fmt_stat(&sv.period_err_us, "µs")
        );
        println!(
            "          tick work      {}",
            fmt_stat(&sv.tick_work_us, "µs")
        );
        println!(
            "          cmd latency    {}",
            fmt_stat(&sv.command_latency_us, "µs")
        );
        println!(
            "          overruns {}  missed {}  watchdog trips {}  stale {}  invalid {}  off-plan {}",
            sv.overruns,
            sv.missed_ticks,
            sv.watchdog_trips,
            sv.segments_stale,
            sv.segments_invalid,
            sv.off_plan
        );
        for tr in &sv.transitions {
            println!("          {:>8.3} s  {} -> {}", tr.t_s, tr.from, tr.to);
        }
    }
    if let Some(pl) = &s.planner {
        println!("planner   tick           {}", fmt_stat(&pl.tick_ms, "ms"));
        println!(
            "          best cost first {:.4}  last {:.4}  min {:.4}  skipped {}",
            pl.best_cost_first, pl.best_cost_last, pl.best_cost_min, pl.skipped
        );
        println!(
            "          min planned clearance {:.4} m  planned clearance < 0 (ticks) {}",
            pl.planned_min_clearance_m, pl.planned_clearance_below_zero_ticks
        );
        for g in &pl.goals {
            println!(
                "          goal {} reached at {:.2} s (+{:.2} s)",
                g.goal_index, g.t_s, g.dt_s
            );
        }
    }
    if let Some(mo) = &s.mocap {
        println!(
            "mocap     latency        {}",
            fmt_stat(&mo.latency_us, "µs")
        );
        println!(
            "          frames {}  with invalid bodies {}  max invalid {}  gaps {}  drops {}",
            mo.frames, mo.frames_with_invalid_bodies, mo.max_invalid_bodies, mo.gaps, mo.drops
        );
    }
    if let Some(rb) = &s.robot {
        println!(
            "arm       tracking error {}",
            fmt_stat(&rb.tracking_err_rad, "rad")
        );
        println!(
            "          protective stops (robot safety_mode) {}{}",
            rb.protective_stops.len(),
            if rb.protective_stops.is_empty() {
                String::new()
            } else {
                format!(
                    " at {}",
                    rb.protective_stops
                        .iter()
                        .map(|t| format!("{t:.2} s"))
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            }
        );
    }
    match &s.truth {
        Some(t) => {
            let at = match (
                &t.min_clearance_part,
                &t.min_clearance_body,
                t.min_clearance_t_s,
            ) {
                (Some(p), Some(b), Some(ts)) => format!(" ({p} to '{b}' at {ts:.2} s)"),
                _ => String::new(),
            };
            println!(
                "truth     min mesh clearance {:.4} m{at}  self {:.4} m  pushables {:.4} m",
                t.min_clearance_m, t.min_self_clearance_m, t.min_pushable_clearance_m
            );
            println!(
                "          collisions {} ({} frames in contact)  protective stops {}  ({} frames, {} steps missed)",
                t.collisions,
                t.contact_frames,
                t.protective_stops.len(),
                t.frames,
                t.steps_missed
            );
            for st in &t.protective_stops {
                println!("          protective stop {}", st.describe());
            }
        }
        None => println!(
            "truth     not recorded (no /urcem/truth: a real arm, or urcem-sim without --domain): collisions and \
             mesh clearance unknown"
        ),
    }
    if !s.task_lines.is_empty() {
        println!("tasks     {} answered", s.task_lines.len());
        for l in &s.task_lines {
            println!("          {l}");
        }
    }
    let dropped: Vec<String> = s
        .recorder
        .iter()
        .filter(|(k, v)| k.starts_with("dropped") && v.as_str() != "0")
        .map(|(k, v)| format!("{} {v}", &k["dropped".len()..]))
        .collect();
    if !s.recorder.is_empty() {
        println!(
            "recorder  dropped: {}",
            if dropped.is_empty() {
                "none".to_string()
            } else {
                dropped.join(", ")
            }
        );
    }
}
