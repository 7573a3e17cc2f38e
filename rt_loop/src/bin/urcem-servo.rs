//! `urcem-servo --config FILE`: the 125 Hz servo loop that alone commands the arm (ARCHITECTURE.md, "Segments" and "The
//! servo's faults").
//!
//! Start-up: load and validate the config, lock memory, pin the CPU and set SCHED_FIFO (warning where not
//! permitted), open shared memory, then run the loop: connect RTDE, upload the control program, follow segments.
//! SIGINT/SIGTERM: stop the arm (mode stop, zero velocity) and exit 0.
//!
//! systemd (`Type=notify`, `WatchdogSec=`): `READY=1` once the robot is connected and the first JointState with a
//! robot state is published; `WATCHDOG=1` about once a second (at most half of `WATCHDOG_USEC`) from the loop itself,
//! so a stuck loop is restarted. Both are sent from the tick's observer as one non-blocking `send(2)` of a constant
//! message on a socket connected at start-up: no allocation, no lock.

use std::path::PathBuf;
use std::process::ExitCode;

use rt_loop::config::ServoConfig;
use rt_loop::io::Endpoints;
use rt_loop::runner::{Observer, Ports, TickRecord, run};
use rt_loop::tick::TickOutput;
use shm_types::sd_notify::{Notifier, WatchdogPinger};
use shm_types::signals::StopFlag;

/// Tells systemd when the servo is up and that its loop is alive. Runs inside the tick: constant messages only.
struct SystemdObserver {
    notifier: Notifier,
    pinger: WatchdogPinger,
    ready: bool,
}

impl Observer for SystemdObserver {
    fn on_tick(&mut self, rec: &TickRecord, out: &TickOutput) {
        // robot_mode 0 (DISCONNECTED) is the value before the first RTDE data package of a connection.
        if !self.ready && rec.connected && out.joint_state_valid && out.joint_state.robot_mode != 0
        {
            self.ready = true;
            let _ = self.notifier.ready();
        }
        self.pinger.tick(&self.notifier, rec.wake_ns);
    }
}

fn usage() -> ExitCode {
    eprintln!("usage: urcem-servo --config FILE [--check]");
    ExitCode::from(2)
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let mut args = std::env::args().skip(1);
    let mut config: Option<PathBuf> = None;
    let mut check = false;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--config" => match args.next() {
                Some(p) => config = Some(p.into()),
                None => return usage(),
            },
            "--check" => check = true,
            "-h" | "--help" => {
                usage();
                return ExitCode::SUCCESS;
            }
            _ => return usage(),
        }
    }
    let Some(path) = config else {
        return usage();
    };
    let cfg = match ServoConfig::load(&path) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let endpoints = match Endpoints::from_config(&cfg) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("error: {}: {e}", path.display());
            return ExitCode::from(2);
        }
    };
    if check {
        println!("{}: ok", path.display());
        return ExitCode::SUCCESS;
    }
    let notifier = match Notifier::from_env() {
        Ok(n) => n,
        Err(e) => {
            eprintln!("error: connecting to NOTIFY_SOCKET: {e}");
            return ExitCode::from(1);
        }
    };
    let mut observer = SystemdObserver {
        pinger: WatchdogPinger::new(&notifier),
        notifier,
        ready: false,
    };
    let stop = match StopFlag::install() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(1);
        }
    };
    let applied = rt_loop::rt::apply(&cfg.realtime);
    tracing::info!(
        config = %path.display(),
        robot = %cfg.robot.host,
        rate_hz = cfg.servo.rate_hz,
        domain = %cfg.ipc.domain,
        fifo = applied.fifo_priority,
        cpu = ?applied.cpu,
        mlockall = applied.mlockall,
        "urcem-servo starting"
    );
    let ports = shm_types::ipc::Domain::new(&cfg.ipc.domain)
        .and_then(|d| d.node("urcem-servo"))
        .and_then(|node| Ports::open(&node).map(|p| (node, p)));
    let (_node, mut ports) = match ports {
        Ok(p) => p,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(1);
        }
    };
    let result = run(&cfg, endpoints, &mut ports, stop.as_atomic(), &mut observer);
    let _ = observer.notifier.stopping();
    match result {
        Ok(s) => {
            tracing::info!(
                ticks = s.ticks,
                overruns = s.overruns,
                missed = s.missed_ticks,
                period_err_max_us = s.period_err_max_ns as f64 / 1e3,
                "urcem-servo stopped"
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}
