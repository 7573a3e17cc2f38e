//! `urcem demo`: a thesis scenario end to end against the simulated arm.
//!
//! It starts urcem-sim (the UR5e stand-in with the scene and its NatNet stream), urcem-mocap (on that stream),
//! urcem-servo and urcem-planner as separate processes in an iceoryx2 domain of their own, plus the recorder, then
//! watches every topic: a live status line, goal times, reaction latency. The verdict on collisions, clearance,
//! protective stops and goals comes from urcem-sim's truth (`WorldTruth` on `urcem/truth`, UR's official meshes
//! against the scene's true bodies, the arm's true q; [`truth`], [`goals`]), never from the planner's model, the
//! servo's measured state or the mocap stream: a run without the truth fails, and so does a run whose planner
//! claims a goal the true arm did not reach. At the end (scenario done, `--duration` over, a protective stop, or Ctrl-C) it stops them all and prints
//! a summary table, writes `demo.png`, `summary.json` and the recording into `--out`. Exit code 0 only when the
//! scenario succeeds.

pub mod goals;
pub mod monitor;
pub mod offline;
pub mod procs;
pub mod scenario;
pub mod stack;
pub mod summary;
pub mod truth;
pub mod watch;

use std::io::Write;
use std::net::Ipv4Addr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use shm_types::clock::monotonic_ns;
use shm_types::ipc::Domain;
use sim_backend::world::Scene;

use monitor::Monitor;
use scenario::Scenario;
use stack::{Launch, Stack};
use summary::DemoSummary;

pub use stack::PLANNER_THREADS;

/// The scenarios the demo knows (DESIGN §10).
pub const SCENARIOS: [&str; 5] = [
    "collision_avoidance",
    "push",
    "moving_obstacle",
    "offline_wall",
    "reaction",
];

/// The real-time scheduling a stack gets: what this process may give it, or off on request.
pub fn realtime(off: bool) -> procs::Realtime {
    if off {
        procs::Realtime::off("--no-realtime")
    } else {
        procs::Realtime::probe()
    }
}

/// Arguments of `urcem demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario: collision_avoidance, push, moving_obstacle, offline_wall or reaction (or a path to a scene TOML).
    #[arg(long, default_value = "collision_avoidance")]
    pub scenario: String,
    /// Give up after this many seconds (default: per scenario).
    #[arg(long)]
    pub duration: Option<f64>,
    /// No live status line (plain log lines only), for CI and scripts.
    #[arg(long)]
    pub headless: bool,
    /// Write the summary as one JSON object to this file ("-" for stdout).
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Output folder (default out/demo-SCENARIO).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Planner and simulator seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Do not record the run to MCAP.
    #[arg(long)]
    pub no_record: bool,
    /// Run the servo, planner and urcem-sim on the default scheduler even where real-time scheduling is permitted
    /// (by default, as root or with CAP_SYS_NICE: servo loop SCHED_FIFO 80, planner and urcem-sim nice -5).
    #[arg(long)]
    pub no_realtime: bool,
    /// The servo's tick rate, Hz (default config/servo-sim.toml's 125; an e-Series arm streams RTDE at 500, so the
    /// servo may tick at up to 500 there with the same checks).
    #[arg(long)]
    pub servo_rate_hz: Option<f64>,
    /// The planner plans only on joint states, not also at once on a mocap frame that moves a tracked obstacle
    /// into the followed plan (the planner config's `react_to_mocap = false`; the baseline of that reaction).
    #[arg(long)]
    pub no_mocap_ticks: bool,
    /// Fault injection for tests: kill urcem-planner after this many seconds (SIGKILL) ...
    #[arg(long, hide = true)]
    pub kill_planner_at: Option<f64>,
    /// ... and start it again after this many seconds.
    #[arg(long, hide = true)]
    pub restart_planner_at: Option<f64>,
    /// Fault injection for tests: kill urcem-mocap after this many seconds (SIGKILL).
    #[arg(long, hide = true)]
    pub kill_mocap_at: Option<f64>,
    /// Fault injection for tests: start urcem-sim without `--domain`, so no truth is published, and the demo must
    /// fail rather than judge the run from the planner's model.
    #[arg(long, hide = true)]
    pub withhold_truth: bool,
    /// Fault injection for tests: open urcem-sim's fault port (`--fault-port`, on the demo's loopback address), through
    /// which a test makes the simulated arm protective-stop mid-run.
    #[arg(long, hide = true)]
    pub sim_fault_port: Option<u16>,
}

/// Finds `config/` of the repository (or an installation) for `scene` (the scene file, when there is one):
/// `URCEM_CONFIG_DIR`, else above the scene file, else upwards from the current folder and from the executable,
/// else the clone this binary was built from ([`episode::config_dir`]).
pub fn config_dir(scene: Option<&Path>) -> anyhow::Result<PathBuf> {
    let mut starts = vec![std::env::current_dir()?];
    if let Ok(exe) = std::env::current_exe() {
        starts.push(exe);
    }
    Ok(episode::config_dir::find(scene, &starts)?)
}

pub fn scene_path(scenario: &str) -> anyhow::Result<PathBuf> {
    let p = Path::new(scenario);
    if p.extension().is_some_and(|e| e == "toml") {
        return Ok(p.to_path_buf());
    }
    if !SCENARIOS.contains(&scenario) {
        bail!(
            "unknown scenario `{scenario}`: choose one of {} or give a scene .toml",
            SCENARIOS.join(", ")
        );
    }
    Ok(config_dir(None)?
        .join("scenes")
        .join(format!("{scenario}.toml")))
}

/// A loopback address of our own, so parallel demos (and tests) never share ports.
fn loopback_for_run() -> Ipv4Addr {
    let pid = std::process::id();
    Ipv4Addr::new(
        127,
        77,
        ((pid >> 8) & 0xff) as u8,
        ((pid & 0xff) as u8).max(1),
    )
}

pub fn run(args: Args) -> anyhow::Result<u8> {
    let summary = run_summary(&args)?;
    Ok(if summary.run.success { 0 } else { 1 })
}

/// The iceoryx2 domain of this process's demo run (one run at a time per process): `urcem bench reaction` watches
/// its truth there.
pub fn domain_name() -> String {
    format!("demo{}", std::process::id())
}

/// Runs the demo and returns its summary (also printed, and written to `--out`/summary.json and `--json`): the
/// [`Scenario`] from the scene and the arguments, the [`Stack`] launched, the monitor loop ([`watch::watch`]),
/// then the verdict ([`truth::verdict`]) and the summary.
pub fn run_summary(args: &Args) -> anyhow::Result<DemoSummary> {
    let scene_file = scene_path(&args.scenario)?;
    let scene = Scene::load(&scene_file)?;
    let scn = Scenario::new(&scene, std::fs::canonicalize(&scene_file)?, args.duration)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(format!("demo-{}", scn.name)));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let out = std::fs::canonicalize(&out)?;
    let domain_name = domain_name();

    let term = shm_types::signals::StopFlag::install().context("installing signal handlers")?;
    let domain = Domain::new(&domain_name)?;
    let node = domain.node("urcem-demo")?;
    let mut stack = Stack::launch(&Launch {
        scenario: &scn,
        scene: &scene,
        out: &out,
        domain: &domain_name,
        addr: loopback_for_run(),
        seed: args.seed,
        record: !args.no_record,
        withhold_truth: args.withhold_truth,
        sim_fault_port: args.sim_fault_port,
        realtime: realtime(args.no_realtime),
        servo_rate_hz: args.servo_rate_hz,
        react_to_mocap: !args.no_mocap_ticks,
    })?;
    eprintln!("{}", stack.realtime.describe());

    let t0_ns = monotonic_ns();
    let started = Instant::now();
    let mut mon = Monitor::new(&node, &domain_name, &scene, t0_ns)?;
    let ended = watch::watch(
        args,
        &scn,
        &scene,
        &node,
        &domain_name,
        &mut stack,
        &mut mon,
        &term,
        started,
    )?;
    // Let the last frames arrive, then stop everything safely.
    std::thread::sleep(Duration::from_millis(200));
    mon.poll()?;
    stack.stop_all();

    // Reached, and when: the truth's (the true arm), as the scene counts them.
    let counted = scn.rules.counted(&mon.goals.reached);
    let mut summary = DemoSummary::from_monitor(
        &scn.name,
        scn.n_goals(),
        &counted,
        ended.motion_started_at,
        &mon,
        ended.elapsed_s,
        args.seed,
    );
    // Monitor times count from the monitor's start (t0_ns), the loop's from `started`: the same instant to within
    // a millisecond.
    if let Some(k) = ended.planner_killed_at {
        let until = ended.planner_restarted_at.unwrap_or(f64::INFINITY);
        summary.run.rest_after_planner_kill_s = mon
            .cmd_speed
            .iter()
            .find(|(t, v)| *t >= k && *t < until && *v < 1e-6)
            .map(|(t, _)| t - k);
    }
    if let Some(r) = ended.planner_restarted_at {
        summary.run.goals_after_restart = Some(counted.iter().filter(|g| g.t >= r).count());
    }
    // Claims younger than the confirmation window at the end stay unjudged (the goals themselves are the truth's).
    let false_claim = ended.false_claim.or_else(|| {
        mon.goals
            .truth_time()
            .and_then(|now| mon.goals.false_claim(now))
    });
    let failure = truth::verdict(
        ended.failure,
        &mon.truth,
        false_claim,
        summary.run.goals.iter().all(|g| g.reached),
        mon.joint_states(),
    );
    summary.run.success = failure.is_none();
    summary.run.failure = failure;
    print!("{}", summary.table());
    let png = out.join("demo.png");
    if let Err(e) = summary::plot(&png, &scene, &mon) {
        tracing::warn!(error = %e, "could not write the plot");
    } else {
        println!("  plot                   {}", png.display());
    }
    if !args.no_record {
        println!(
            "  recording              {}",
            out.join("run.mcap").display()
        );
    }
    println!("  logs and configs       {}", out.display());
    let json = serde_json::to_string_pretty(&summary)?;
    std::fs::write(out.join("summary.json"), &json)?;
    match &args.json {
        Some(p) if p.as_os_str() == "-" => println!("{json}"),
        Some(p) => std::fs::write(p, &json).with_context(|| format!("writing {}", p.display()))?,
        None => {}
    }
    std::io::stdout().flush()?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use clap::{CommandFactory, Parser};

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        demo: super::Args,
    }

    #[test]
    fn the_test_hooks_are_hidden_flags() {
        let c =
            Cli::try_parse_from(["demo", "--withhold-truth", "--sim-fault-port", "30500"]).unwrap();
        assert!(c.demo.withhold_truth);
        assert_eq!(c.demo.sim_fault_port, Some(30500));
        let plain = Cli::try_parse_from(["demo"]).unwrap();
        assert!(!plain.demo.withhold_truth && plain.demo.sim_fault_port.is_none());
        let e = Cli::try_parse_from(["demo", "--sim-fault-port", "70000"]).unwrap_err();
        assert!(e.to_string().contains("--sim-fault-port"), "{e}");
        let help = Cli::command().render_long_help().to_string();
        assert!(
            !help.contains("withhold")
                && !help.contains("fault-port")
                && !help.contains("kill-planner"),
            "{help}"
        );
    }
}
