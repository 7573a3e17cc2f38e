//! `urcem up`: the stack as a service. Starts the processes (with `--sim`, urcem-sim too) in one iceoryx2 domain,
//! keeps them running until Ctrl-C or SIGTERM, and accepts tasks (`urcem task`, any program publishing
//! `TaskCommand`). The scene gives the world and the start task; a scene without goals (`cell`, the default) holds
//! the arm until a task arrives. One status line a second: servo state, the current task, the pose error, clearance.
//!
//! A supervisor: a planner or urcem-mocap that dies is started again after a backoff (1 s, doubling to 30 s, reset
//! after a minute of running), as the systemd units restart them; the servo holds the arm meanwhile (it finishes
//! its last segment, which ends at rest). A servo that dies is started again and waits for `urcem ack`. urcem-sim or
//! the recorder dying ends `urcem up` with exit code 1 (the arm is gone or the record incomplete).

use std::io::Write;
use std::net::Ipv4Addr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use shm_types::ipc::Domain;
use shm_types::{PlannerStatus, ServoState, ServoStatus, TaskStatus, WorldTruth};
use sim_backend::world::Scene;

use crate::demo::scenario::Scenario;
use crate::demo::stack::{Launch, Stack};

/// Arguments of `urcem up`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene: a name under config/scenes/ (cell, collision_avoidance, moving_obstacle, ...) or a path to a scene
    /// TOML. Default `cell`: the table and two spheres, no goals (the arm holds until a task arrives).
    #[arg(long, default_value = "cell")]
    pub scene: String,
    /// Run against urcem-sim, the simulated UR5e (started on `--bind`).
    #[arg(long)]
    pub sim: bool,
    /// urcem-sim's address (its RTDE, dashboard, script and NatNet ports).
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: Ipv4Addr,
    /// iceoryx2 domain of the stack (what `urcem task --domain` and the Python client address).
    #[arg(long, default_value = Domain::DEFAULT)]
    pub domain: String,
    /// Output folder: configs, logs, the recording, the planner's state.
    #[arg(long, default_value = "out/up")]
    pub out: PathBuf,
    /// Do not record to MCAP.
    #[arg(long)]
    pub no_record: bool,
    /// Planner and simulator seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// No status line (log lines only).
    #[arg(long)]
    pub quiet: bool,
    /// Run the servo, planner and urcem-sim on the default scheduler even where real-time scheduling is permitted
    /// (by default, as root or with CAP_SYS_NICE: servo loop SCHED_FIFO 80, planner and urcem-sim nice -5).
    #[arg(long)]
    pub no_realtime: bool,
    /// The servo's tick rate, Hz (default config/servo-sim.toml's 125; up to 500, RTDE's rate on an e-Series arm).
    #[arg(long)]
    pub servo_rate_hz: Option<f64>,
}

/// Restart backoff of a supervised process.
#[derive(Debug)]
struct Backoff {
    name: &'static str,
    starts: u32,
    delay: Duration,
    /// When it was last started (to reset the backoff after a minute of running).
    started: Instant,
    /// When it died and is due to start again.
    due: Option<Instant>,
}

const BACKOFF_MIN: Duration = Duration::from_secs(1);
const BACKOFF_MAX: Duration = Duration::from_secs(30);
const BACKOFF_RESET: Duration = Duration::from_secs(60);

/// The processes `urcem up` restarts.
const SUPERVISED: [&str; 3] = ["urcem-planner", "urcem-mocap", "urcem-servo"];

pub(crate) fn scene_file(name: &str) -> anyhow::Result<PathBuf> {
    let p = std::path::Path::new(name);
    if p.extension().is_some_and(|e| e == "toml") {
        return Ok(p.to_path_buf());
    }
    let f = crate::demo::config_dir(None)?
        .join("scenes")
        .join(format!("{name}.toml"));
    if !f.is_file() {
        bail!(
            "unknown scene `{name}`: no {} (give a name under config/scenes/ or a .toml path)",
            f.display()
        );
    }
    Ok(f)
}

/// `urcem up`.
pub fn run(a: Args) -> anyhow::Result<u8> {
    if !a.sim {
        bail!(
            "urcem up drives urcem-sim (--sim); on a robot PC the systemd units in deploy/ run the same stack \
             against the arm (see docs/operations.md), and `urcem task` works against either"
        );
    }
    let file = scene_file(&a.scene)?;
    let scene = Scene::load(&file)?;
    let file = std::fs::canonicalize(&file)?;
    let mut scn = Scenario::new(&scene, file, Some(3600.0))?;
    if !scn.planner {
        bail!(
            "scene `{}` is an offline plan (urcem plan / urcem demo); urcem up needs an MPC scene",
            scene.name
        );
    }
    // Task sequences advance through their goals.
    scn.advance_goals = true;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let out = std::fs::canonicalize(&a.out)?;
    let domain = Domain::new(&a.domain)?;
    let term = shm_types::signals::StopFlag::install().context("installing signal handlers")?;
    let mut stack = Stack::launch(&Launch {
        scenario: &scn,
        scene: &scene,
        out: &out,
        domain: &a.domain,
        addr: a.bind,
        seed: a.seed,
        record: !a.no_record,
        withhold_truth: false,
        sim_fault_port: None,
        realtime: crate::demo::realtime(a.no_realtime),
        servo_rate_hz: a.servo_rate_hz,
        react_to_mocap: true,
    })?;
    eprintln!("urcem up: {}", stack.realtime.describe());
    let rt_off = stack.realtime.why_not.is_some();
    let node = domain.node(&format!("urcem-up-{}", std::process::id()))?;
    let mut servo = node.subscriber::<ServoStatus>()?;
    let mut planner = node.subscriber::<PlannerStatus>()?;
    let mut tasks = node.subscriber::<TaskStatus>()?;
    let mut truth = node.subscriber::<WorldTruth>()?;
    eprintln!(
        "urcem up: scene {} on urcem-sim at {}, domain `{}`, logs and recording in {}",
        scene.name,
        a.bind,
        a.domain,
        out.display()
    );
    eprintln!(
        "  send tasks with `urcem task goto --pose X,Y,Z,QW,QX,QY,QZ --domain {} --wait`; Ctrl-C stops",
        a.domain
    );
    let mut backoff: Vec<Backoff> = SUPERVISED
        .iter()
        .filter(|n| stack.names().contains(n))
        .map(|&name| Backoff {
            name,
            starts: 1,
            delay: BACKOFF_MIN,
            started: Instant::now(),
            due: None,
        })
        .collect();
    let (mut s_servo, mut s_planner, mut s_task, mut s_truth) = (None, None, None, None);
    let mut next_line = Instant::now() + Duration::from_secs(1);
    let code = loop {
        if term.is_set() {
            break 0;
        }
        std::thread::sleep(Duration::from_millis(50));
        // The supervisor.
        let supervised: Vec<&str> = backoff.iter().map(|b| b.name).collect();
        if let Some(fatal) = stack.exited_early(&supervised) {
            eprintln!("urcem up: {fatal}; stopping the stack");
            break 1;
        }
        for b in &mut backoff {
            let exited = stack.get(b.name).and_then(|p| p.exited());
            if let (Some(status), None) = (exited, b.due) {
                if b.started.elapsed() > BACKOFF_RESET {
                    b.delay = BACKOFF_MIN;
                }
                eprintln!(
                    "urcem up: {} exited ({status}); starting it again in {:.0} s",
                    b.name,
                    b.delay.as_secs_f64()
                );
                b.due = Some(Instant::now() + b.delay);
                b.delay = (b.delay * 2).min(BACKOFF_MAX);
            }
            if b.due.is_some_and(|d| Instant::now() >= d) {
                b.starts += 1;
                b.due = None;
                b.started = Instant::now();
                match stack.restart(b.name, b.starts) {
                    Ok(()) => eprintln!(
                        "urcem up: {} started again (start {}){}",
                        b.name,
                        b.starts,
                        if b.name == "urcem-servo" {
                            "; it waits for `urcem ack`"
                        } else {
                            ""
                        }
                    ),
                    Err(e) => eprintln!("urcem up: starting {} again failed: {e:#}", b.name),
                }
            }
        }
        // The status line.
        if let Some(s) = servo.latest()? {
            s_servo = Some(s);
        }
        if let Some(s) = planner.latest()? {
            s_planner = Some(s);
        }
        if let Some(s) = tasks.latest()? {
            s_task = Some(s);
        }
        if let Some(s) = truth.latest()? {
            s_truth = Some(s);
        }
        if Instant::now() >= next_line {
            next_line += Duration::from_secs(1);
            if !a.quiet {
                println!(
                    "{}{}",
                    status_line(
                        s_servo.as_ref(),
                        s_planner.as_ref(),
                        s_task.as_ref(),
                        s_truth.as_ref()
                    ),
                    if rt_off { " | rt off" } else { "" }
                );
                std::io::stdout().flush()?;
            }
        }
    };
    eprintln!("urcem up: stopping (planner, servo brakes the arm, the rest)");
    stack.stop_all();
    Ok(code)
}

/// One line on the stack: servo state, current task, pose error, clearance.
fn status_line(
    servo: Option<&ServoStatus>,
    planner: Option<&PlannerStatus>,
    task: Option<&TaskStatus>,
    truth: Option<&WorldTruth>,
) -> String {
    let servo = servo.map_or("servo -".into(), |s| {
        let state = ServoState::from_u32(s.state).map_or("?".into(), |s| format!("{s:?}"));
        let fault = shm_types::Fault::from_u32(s.fault).unwrap_or(shm_types::Fault::None);
        if fault == shm_types::Fault::None {
            format!("servo {state}")
        } else {
            format!(
                "servo {state} ({})",
                crate::operator::fault_text(fault, s.fault_detail)
            )
        }
    });
    let task = task.map_or("task -".into(), |t| {
        let c = &t.current;
        format!(
            "task {:#x} {} {} {}/{}",
            c.id,
            c.kind().name(),
            c.state().name(),
            (c.goal_index + 1).min(c.n_goals.max(1)),
            c.n_goals
        )
    });
    let err = planner.map_or("error -".into(), |p| {
        format!("error {:.1} mm {:.3} rad", p.pos_err_m * 1e3, p.rot_err_rad)
    });
    let clearance = truth.map_or("clearance -".into(), |t| {
        format!("clearance {:.1} mm", t.min_clearance_m * 1e3)
    });
    format!("{servo} | {task} | {err} | {clearance}")
}
