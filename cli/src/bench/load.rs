//! `urcem bench load`: `urcem demo` beside busy loops, with the stack's real-time scheduling (servo loop
//! SCHED_FIFO 80, planner and urcem-sim nice -5, where this process may give it) and without (`--no-realtime`):
//! per run the servo's period error p99 and overruns, the planner's tick p99, and the run's verdict (the truth's
//! collisions). The busy loops are threads of this process at the default scheduler and nice 0, as any neighbour.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, bail};
use serde_json::Value;

use crate::demo::procs::Realtime;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Busy loops beside the demo, one figure per value.
    #[arg(long, value_delimiter = ',', default_value = "2,4")]
    loads: Vec<usize>,
    /// Runs per load and scheduling.
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// The demo's scenario.
    #[arg(long, default_value = "collision_avoidance")]
    scenario: String,
    /// Output folder of the runs (each run's demo folder and JSON).
    #[arg(long, default_value = "out/bench-load")]
    out: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Busy loops until dropped.
struct Busy(Arc<AtomicBool>, Vec<std::thread::JoinHandle<()>>);

impl Busy {
    fn start(n: usize) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let threads = (0..n)
            .map(|_| {
                let s = stop.clone();
                std::thread::spawn(move || {
                    let mut x = 0u64;
                    while !s.load(Ordering::Relaxed) {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                })
            })
            .collect();
        Self(stop, threads)
    }
}

impl Drop for Busy {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
        for t in self.1.drain(..) {
            let _ = t.join();
        }
    }
}

pub fn run(a: Args) -> anyhow::Result<u8> {
    if a.runs == 0 || a.runs > 20 || a.loads.iter().any(|&n| n > 64) {
        bail!("--runs 1 to 20 and --loads 0 to 64 each");
    }
    let rt = Realtime::probe();
    let modes: Vec<(&str, bool)> = if rt.why_not.is_none() {
        vec![("realtime", false), ("default", true)]
    } else {
        eprintln!("{}: only the default scheduler is measured", rt.describe());
        vec![("default", true)]
    };
    let exe = std::env::current_exe().context("finding the urcem binary")?;
    let mut rows = Vec::new();
    let mut failed = false;
    for &load in &a.loads {
        for &(mode, off) in &modes {
            for run in 1..=a.runs {
                let dir = a.out.join(format!("load{load}-{mode}-{run}"));
                std::fs::create_dir_all(&dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
                let json = dir.join("summary.json");
                let _ = std::fs::remove_file(&json);
                let busy = Busy::start(load);
                let mut cmd = Command::new(&exe);
                cmd.args(["demo", "--scenario", &a.scenario, "--no-record", "--out"])
                    .arg(&dir)
                    .arg("--json")
                    .arg(&json)
                    .stdin(Stdio::null())
                    .stdout(Stdio::null())
                    .stderr(Stdio::null());
                if off {
                    cmd.arg("--no-realtime");
                }
                let status = cmd.status().context("running urcem demo")?;
                drop(busy);
                let v: Value = std::fs::read_to_string(&json)
                    .ok()
                    .and_then(|t| serde_json::from_str(&t).ok())
                    .unwrap_or(Value::Null);
                let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
                let row = serde_json::json!({
                    "load": load, "scheduling": mode, "run": run,
                    "success": v["success"].as_bool().unwrap_or(false) && status.success(),
                    "collisions": v["collisions"].as_u64(),
                    "servo_period_err_p99_us": f("servo_period_err_p99_us"),
                    "servo_overruns": v["servo_overruns"].as_u64(),
                    "planner_tick_p99_ms": f("planner_tick_p99_ms"),
                    "planner_tick_p50_ms": f("planner_tick_p50_ms"),
                });
                failed |= row["collisions"].as_u64() != Some(0);
                if !a.json {
                    eprintln!("{row}");
                }
                rows.push(row);
            }
        }
    }
    if a.json {
        println!(
            "{}",
            serde_json::json!({ "scenario": a.scenario, "realtime": rt.describe(), "runs": rows })
        );
        return Ok(u8::from(failed));
    }
    println!(
        "urcem demo --scenario {} beside busy loops ({} CPUs); {}",
        a.scenario,
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        rt.describe()
    );
    println!(
        "{:>5} {:<9} {:>4} {:>8} {:>16} {:>9} {:>16} {:>16}",
        "loops", "sched", "run", "result", "period err p99", "overruns", "tick p50", "tick p99"
    );
    for r in &rows {
        println!(
            "{:>5} {:<9} {:>4} {:>8} {:>13.0} µs {:>9} {:>13.2} ms {:>13.2} ms",
            r["load"].as_u64().unwrap_or(0),
            r["scheduling"].as_str().unwrap_or(""),
            r["run"].as_u64().unwrap_or(0),
            if r["success"].as_bool() == Some(true) {
                "ok"
            } else {
                "FAILED"
            },
            r["servo_period_err_p99_us"].as_f64().unwrap_or(f64::NAN),
            r["servo_overruns"]
                .as_u64()
                .map_or("-".into(), |n| n.to_string()),
            r["planner_tick_p50_ms"].as_f64().unwrap_or(f64::NAN),
            r["planner_tick_p99_ms"].as_f64().unwrap_or(f64::NAN),
        );
    }
    Ok(u8::from(failed))
}
