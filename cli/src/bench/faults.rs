//! `urcem bench faults`: the fault-injection suite against urcem-sim, judged on the simulator's truth.
//!
//! Each scenario starts its own urcem-sim (with `--fault-port`, on a loopback address of its own), urcem-servo as a
//! process (the sim config with `ack_at_start`, so every start waits for `urcem ack` as on the real arm) and a
//! planner stand-in process (`urcem bench faults --segment-source`: joint 0 at 0.47 rad/s). After `urcem ack` the
//! arm moves; at full speed the fault is injected; then, from urcem-sim's own state (`truth` on the fault port: the
//! true q and velocity, safety mode, protective-stop cause, never what RTDE reports):
//! - when and how far the arm came to rest, against its braking limit (v·budget + v²/2a),
//! - that it stays at rest while nothing acknowledged (1.5 s once the cause is gone),
//! - that `urcem ack` (the real command) resumes it,
//! - that no protective stop other than the injected one happened (collision).
//!
//! Each scenario also records its run: urcem-sim publishes its `WorldTruth` in the scenario's iceoryx2 domain and
//! `urcem record` (started before the servo, as the demo does) writes `<out>/<scenario>/run.mcap`. Afterwards the
//! file is opened with the reader `urcem report` uses and must tell the story on its own ([`recording`]): read to
//! its end, the servo's fault state and code in the recorded servo status, the stop in the recorded truth and joint
//! states, and (for the cases that acknowledge) the recorded `urcem ack` followed by Following. A case whose
//! recording does not tell it fails.
//!
//! The planner is a stand-in (a constant-velocity segment source), not urcem-planner: the servo's faults do not
//! depend on what plans, and a known speed gives known stopping distances. `planner_sigstop` therefore stops the
//! stand-in, which shows what the servo does with a planner that stops publishing, not urcem-planner's own
//! behaviour under SIGSTOP.

/// The true joint-0 speed at which a case counts the arm as moving again after the ack, rad/s: twice the speed at
/// which the recording's check does ([`recording::MOVING`]). The recording reads the truth from another stream
/// (urcem-sim's WorldTruth) that can run a few frames behind the one the case watches, so the case stops it only
/// once the arm is clearly past the recording's threshold.
const RESUMED_SPEED: f64 = 2.0 * recording::MOVING;

mod recording;

use std::io::{BufRead, BufReader, Write};
use std::net::{IpAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use serde::Serialize;
use shm_types::clock::monotonic_ns;
use shm_types::ipc::{Domain, Node, Subscriber};
use shm_types::{DOF, Fault, ServoState, ServoStatus};

use crate::demo::procs::{self, Proc};
use recording::{Expect, RecordingCheck, Resume, ServoStory};

/// UR's safety_mode code of a protective stop (`drivers::rtde::codes`).
const PROTECTIVE_STOP: i32 = drivers::rtde::codes::SafetyModeCode::ProtectiveStop as i32;

/// Arguments of `urcem bench faults`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print the results as JSON.
    #[arg(long)]
    json: bool,
    /// Run only these scenarios (comma-separated names, see the table).
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Keep the processes' logs here (default: a directory in the system's temp dir).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Internal: be the suite's planner process in this iceoryx2 domain (joint 0 to 0.47 rad/s, the others hold).
    #[arg(long, hide = true)]
    segment_source: Option<String>,
}

/// The fault-port of every scenario's urcem-sim (each sim has its own address).
const FAULT_PORT: u16 = 30010;
/// The planner stand-in's speed on joint 0, rad/s.
const SPEED: f64 = 0.47;
/// The arm counts as at rest below this true speed on every joint, rad/s.
const REST_SPEED: f64 = 0.002;
/// Held still: the true q stays within this of where it came to rest, rad.
const HOLD_TOL: f64 = 0.002;
/// How long "no motion until acknowledged" is watched, s.
const HOLD_S: f64 = 1.5;
/// From a stop command to braking: one servo period (8 ms), the control program's cycle (2 ms) and the arm's
/// command delay (urcem-sim's default 4 ms), with margin, s.
const ACTUATION_S: f64 = 0.02;
/// The servo's stop (stopj) acceleration in the suite's config, rad/s² (`servo.command_acceleration`).
const STOP_ACCEL: f64 = 2.0;

/// One fault of the suite.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scenario {
    MissingActualQ,
    FrozenQ,
    NanQ,
    RobotRestart,
    RtdeDrop,
    ProtectiveStop,
    KillServo,
    StopPlanner,
}

impl Scenario {
    const ALL: [Scenario; 8] = [
        Scenario::MissingActualQ,
        Scenario::FrozenQ,
        Scenario::NanQ,
        Scenario::RobotRestart,
        Scenario::RtdeDrop,
        Scenario::ProtectiveStop,
        Scenario::KillServo,
        Scenario::StopPlanner,
    ];

    fn name(self) -> &'static str {
        match self {
            Scenario::MissingActualQ => "missing_actual_q",
            Scenario::FrozenQ => "frozen_q",
            Scenario::NanQ => "nan_q",
            Scenario::RobotRestart => "robot_restart",
            Scenario::RtdeDrop => "rtde_drop",
            Scenario::ProtectiveStop => "protective_stop",
            Scenario::KillServo => "servo_sigkill",
            Scenario::StopPlanner => "planner_sigstop",
        }
    }

    /// Latency allowed before braking starts, s: the servo's detection (package checks 60 ms, the 50 ms state
    /// timeout), the control program's RTDE watchdog (10 Hz: 100 ms + 20 ms margin) when the link is gone or the
    /// servo dead (+150 ms for the kill's own latency), or the rest of the planner's last
    /// segment (0.8 s horizon), each plus [`ACTUATION_S`].
    fn budget_s(self) -> f64 {
        ACTUATION_S
            + match self {
                Scenario::MissingActualQ => 0.0,
                Scenario::FrozenQ | Scenario::NanQ | Scenario::RobotRestart => 0.06,
                Scenario::ProtectiveStop => 0.0,
                Scenario::RtdeDrop => 0.12,
                Scenario::KillServo => 0.25,
                Scenario::StopPlanner => 0.8,
            }
    }

    /// The fault the servo must latch (None: no servo fault expected).
    fn expected(self) -> &'static [Fault] {
        match self {
            Scenario::MissingActualQ => &[Fault::MissingRobotOutput],
            // A frozen q is caught by the velocity or the command check, whichever window closes first.
            Scenario::FrozenQ => &[Fault::PositionVsVelocity, Fault::PositionVsCommand],
            Scenario::NanQ => &[Fault::NonFiniteState],
            Scenario::RobotRestart => &[Fault::ControllerRestarted],
            Scenario::RtdeDrop => &[Fault::ConnectionLost],
            Scenario::ProtectiveStop => &[Fault::ProtectiveStop],
            // The restarted servo latches "servo started" (ack_at_start).
            Scenario::KillServo => &[Fault::Started],
            Scenario::StopPlanner => &[],
        }
    }

    /// What the scenario's recording must tell, for an injection at `t_inj_ns` (and, for the planner, its
    /// continuation at `t_cont_ns`).
    fn story(self, t_inj_ns: u64, t_cont_ns: u64) -> Expect {
        Expect {
            t_inj_ns,
            moving: self != Scenario::MissingActualQ,
            servo: match self {
                Scenario::MissingActualQ => ServoStory::Blocking(Fault::MissingRobotOutput),
                Scenario::KillServo => ServoStory::Restarted,
                Scenario::StopPlanner => ServoStory::NoFault,
                _ => ServoStory::Fault(self.expected()),
            },
            protective_stop: self == Scenario::ProtectiveStop,
            resume: if self == Scenario::StopPlanner {
                Resume::Continue(t_cont_ns)
            } else {
                Resume::Ack
            },
        }
    }
}

/// One scenario's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Scenario name.
    pub fault: &'static str,
    /// The servo's fault (or blocking cause) as it reported it; "none" when there is none.
    pub servo_fault: String,
    /// From the injection to the servo's fault stamp, ms (watchdog and planner cases: to the first braking in the
    /// truth).
    pub detection_ms: Option<f64>,
    /// True joint-0 speed at the injection, rad/s.
    pub speed_rad_s: f64,
    /// From the injection to rest in the truth, ms.
    pub stop_ms: Option<f64>,
    /// Largest true joint travel from the injection to rest, rad.
    pub stop_rad: Option<f64>,
    /// The braking limit for that speed: v·budget + v²/2a, rad.
    pub limit_rad: f64,
    /// Came to rest within the limit.
    pub within_limit: bool,
    /// No motion (true q still) until acknowledged.
    pub held: bool,
    /// A protective stop other than the injected one (a collision or limit) in the truth.
    pub collision: bool,
    /// Moved again after `urcem ack` (None: no acknowledgement needed, see `resumed`).
    pub resumed_on_ack: Option<bool>,
    /// Moved again after the cause was gone.
    pub resumed: bool,
    /// What the scenario's recording tells (None: the scenario ended before it was checked).
    pub recording: Option<RecordingCheck>,
    /// Every check of the scenario held.
    pub ok: bool,
    /// What went wrong, if anything.
    pub failure: Option<String>,
}

/// The whole suite's output.
#[derive(Debug, Serialize)]
struct Report {
    rows: Vec<Row>,
    speed_rad_s: f64,
    stop_accel_rad_s2: f64,
    load: String,
    all_ok: bool,
}

pub fn run(a: Args) -> anyhow::Result<u8> {
    if let Some(domain) = &a.segment_source {
        return segment_source(domain);
    }
    let scenarios: Vec<Scenario> = if a.only.is_empty() {
        Scenario::ALL.to_vec()
    } else {
        a.only
            .iter()
            .map(|n| {
                Scenario::ALL
                    .into_iter()
                    .find(|s| s.name() == n)
                    .with_context(|| {
                        let names: Vec<_> = Scenario::ALL.iter().map(|s| s.name()).collect();
                        format!("--only {n}: no such scenario (one of {})", names.join(", "))
                    })
            })
            .collect::<anyhow::Result<_>>()?
    };
    let out = a.out.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("urcem-bench-faults-{}", std::process::id()))
    });
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut rows = Vec::new();
    for (k, sc) in scenarios.iter().enumerate() {
        if !a.json {
            eprintln!("{} ...", sc.name());
        }
        let row = match run_scenario(*sc, k, &out) {
            Ok(r) => r,
            Err(e) => failed_row(*sc, format!("{e:#}")),
        };
        if !a.json && !row.ok {
            eprintln!(
                "  {}: FAILED: {}",
                sc.name(),
                row.failure.as_deref().unwrap_or("")
            );
        }
        rows.push(row);
    }
    let all_ok = rows.iter().all(|r| r.ok);
    let report = Report {
        rows,
        speed_rad_s: SPEED,
        stop_accel_rad_s2: STOP_ACCEL,
        load: std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
            .to_string(),
        all_ok,
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report, &out);
    }
    Ok(if all_ok { 0 } else { 1 })
}

fn failed_row(sc: Scenario, why: String) -> Row {
    Row {
        fault: sc.name(),
        servo_fault: "?".into(),
        detection_ms: None,
        speed_rad_s: 0.0,
        stop_ms: None,
        stop_rad: None,
        limit_rad: 0.0,
        within_limit: false,
        held: false,
        collision: false,
        resumed_on_ack: None,
        resumed: false,
        recording: None,
        ok: false,
        failure: Some(why),
    }
}

fn print_table(r: &Report, out: &Path) {
    let ms = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.0}"));
    let rad = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
    let yn = |b: bool| if b { "yes" } else { "no" };
    println!(
        "fault-injection suite: joint 0 at {} rad/s, stop limit v·budget + v²/(2·{} rad/s²); truth from urcem-sim; \
         load {}",
        r.speed_rad_s, r.stop_accel_rad_s2, r.load
    );
    println!(
        "| fault | servo fault | detection ms | stop ms | stop rad | limit rad | held until ack | collision | resumed on ack | recording | ok |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for row in &r.rows {
        println!(
            "| {} | {} | {} | {} | {} | {:.3} | {} | {} | {} | {} | {} |",
            row.fault,
            row.servo_fault,
            ms(row.detection_ms),
            ms(row.stop_ms),
            rad(row.stop_rad),
            row.limit_rad,
            yn(row.held),
            yn(row.collision),
            match row.resumed_on_ack {
                Some(b) => yn(b).to_string(),
                None => format!("n/a (resumed: {})", yn(row.resumed)),
            },
            row.recording
                .as_ref()
                .map_or("not checked".to_string(), RecordingCheck::cell),
            if row.ok { "ok" } else { "FAILED" },
        );
    }
    for row in r.rows.iter().filter(|r| !r.ok) {
        println!("{}: {}", row.fault, row.failure.as_deref().unwrap_or("?"));
    }
    println!("what each recording tells (ms from the injection):");
    for row in &r.rows {
        if let Some(c) = &row.recording {
            println!("  {}: {}", row.fault, c.story);
        }
    }
    println!("logs and recordings (<fault>/run.mcap): {}", out.display());
}

/// The planner stand-in process: publishes plans until SIGTERM/SIGINT.
fn segment_source(domain: &str) -> anyhow::Result<u8> {
    let stop = shm_types::signals::StopFlag::install()?;
    let _source = test_support::segments::SegmentSource::start_with(domain, 5, joint0_ramp)
        .map_err(anyhow::Error::msg)?;
    while !stop.is_set() {
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(0)
}

/// Joint 0 speeds up at 0.4 rad/s² from the first plan on to [`SPEED`] and keeps it; the others hold.
fn joint0_ramp(j: usize, t: f64) -> f64 {
    static T0: std::sync::OnceLock<f64> = std::sync::OnceLock::new();
    let t0 = *T0.get_or_init(|| t);
    if j == 0 {
        (0.4 * (t - t0)).clamp(0.0, SPEED)
    } else {
        0.0
    }
}

/// One sample of urcem-sim's truth.
#[derive(Debug, Clone)]
struct Sample {
    /// When it was read, CLOCK_MONOTONIC ns.
    mono_ns: u64,
    q: [f64; DOF],
    qd: [f64; DOF],
    safety_mode: i64,
    last_stop: Option<String>,
}

impl Sample {
    fn at_rest(&self) -> bool {
        self.qd.iter().all(|v| v.abs() < REST_SPEED)
    }
    fn travel_from(&self, q0: &[f64; DOF]) -> f64 {
        self.q
            .iter()
            .zip(q0)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
    }
}

/// Reads `truth` from the fault port as fast as it answers into a shared list.
struct TruthPoller {
    samples: Arc<Mutex<Vec<Sample>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

fn fault_line(ip: IpAddr, line: &str) -> anyhow::Result<String> {
    let mut s = TcpStream::connect((ip, FAULT_PORT)).context("urcem-sim's fault port")?;
    s.set_read_timeout(Some(Duration::from_secs(2)))?;
    s.write_all(format!("{line}\n").as_bytes())?;
    let mut reply = String::new();
    BufReader::new(s).read_line(&mut reply)?;
    if !reply.starts_with("ok") {
        bail!("urcem-sim refused `{line}`: {}", reply.trim());
    }
    Ok(reply.trim().to_string())
}

fn parse_truth(reply: &str, mono_ns: u64) -> anyhow::Result<Sample> {
    let v: serde_json::Value = serde_json::from_str(reply.trim_start_matches("ok").trim())
        .context("urcem-sim's truth reply")?;
    let arr = |k: &str| -> anyhow::Result<[f64; DOF]> {
        let a = v[k]
            .as_array()
            .with_context(|| format!("truth without {k}"))?;
        let mut out = [0.0; DOF];
        for (o, x) in out.iter_mut().zip(a) {
            *o = x
                .as_f64()
                .with_context(|| format!("truth {k}: not a number"))?;
        }
        Ok(out)
    };
    Ok(Sample {
        mono_ns,
        q: arr("q")?,
        qd: arr("qd")?,
        safety_mode: v["safety_mode"].as_i64().unwrap_or(-1),
        last_stop: v["last_stop"].as_str().map(str::to_string),
    })
}

impl TruthPoller {
    fn start(ip: IpAddr) -> anyhow::Result<Self> {
        let s = TcpStream::connect((ip, FAULT_PORT)).context("urcem-sim's fault port")?;
        s.set_read_timeout(Some(Duration::from_secs(2)))?;
        s.set_nodelay(true)?;
        let samples = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (sm, st) = (samples.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("truth".into())
            .spawn(move || {
                let mut w = match s.try_clone() {
                    Ok(w) => w,
                    Err(_) => return,
                };
                let mut r = BufReader::new(s);
                let mut line = String::new();
                while !st.load(Ordering::Relaxed) {
                    if w.write_all(b"truth\n").is_err() {
                        return;
                    }
                    line.clear();
                    if r.read_line(&mut line).is_err() || line.is_empty() {
                        return;
                    }
                    if let Ok(x) = parse_truth(&line, monotonic_ns()) {
                        sm.lock().unwrap_or_else(|e| e.into_inner()).push(x);
                    }
                    std::thread::sleep(Duration::from_millis(2));
                }
            })?;
        Ok(Self {
            samples,
            stop,
            thread: Some(thread),
        })
    }

    fn since(&self, t_ns: u64) -> Vec<Sample> {
        let s = self.samples.lock().unwrap_or_else(|e| e.into_inner());
        s.iter().filter(|x| x.mono_ns >= t_ns).cloned().collect()
    }

    fn latest(&self) -> Option<Sample> {
        self.samples
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .last()
            .cloned()
    }

    /// Waits (up to `secs`) for a sample read after `after_ns` for which `pred` holds.
    fn wait(&self, secs: f64, after_ns: u64, pred: impl Fn(&Sample) -> bool) -> Option<Sample> {
        let deadline = Instant::now() + Duration::from_secs_f64(secs);
        let mut seen = 0;
        while Instant::now() < deadline {
            let s = self.since(after_ns);
            if let Some(x) = s[seen.min(s.len())..].iter().find(|x| pred(x)) {
                return Some(x.clone());
            }
            seen = s.len();
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    }

    /// A collision or limit stop (a protective stop not caused by the injection) among all samples.
    fn foreign_protective_stop(&self) -> Option<String> {
        let s = self.samples.lock().unwrap_or_else(|e| e.into_inner());
        s.iter()
            .filter(|x| x.safety_mode == i64::from(PROTECTIVE_STOP))
            .find_map(|x| match &x.last_stop {
                Some(c) if !c.contains("fault injection") => Some(c.clone()),
                None => Some("protective stop (no cause)".into()),
                _ => None,
            })
    }
}

impl Drop for TruthPoller {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The processes and channels of one scenario.
struct Rig {
    ip: IpAddr,
    domain: String,
    log_dir: PathBuf,
    config: PathBuf,
    _sim: test_support::sim::Sim,
    truth: TruthPoller,
    /// `urcem record` of the scenario's domain, until [`Rig::finish_recording`].
    recorder: Option<Proc>,
    recording: PathBuf,
    servo: Option<Proc>,
    servo_starts: u32,
    source: Option<Proc>,
    _node: Node,
    status: Subscriber<ServoStatus>,
    last: ServoStatus,
}

/// The servo config of the suite: the servo bench's ([`test_support::sim::servo_config_toml`]) with the
/// protective-stop unlock delay shortened to 700 ms, the braking acceleration the stop limits are computed with, and
/// the operator's acknowledgement required at start and after every fault.
fn servo_config(ip: IpAddr, domain: &str) -> anyhow::Result<String> {
    fn set(t: &mut toml::Table, section: &str, key: &str, v: impl Into<toml::Value>) {
        if let Some(sec) = t
            .entry(section)
            .or_insert_with(|| toml::Table::new().into())
            .as_table_mut()
        {
            sec.insert(key.into(), v.into());
        }
    }
    let base = test_support::sim::servo_config_toml(&ip.to_string(), domain, 0, None);
    let mut t: toml::Table = toml::from_str(&base).context("the servo bench's config")?;
    set(&mut t, "robot", "protective_stop_unlock_delay_ms", 700);
    set(&mut t, "servo", "command_acceleration", STOP_ACCEL);
    set(&mut t, "safety", "auto_resume", false);
    set(&mut t, "safety", "ack_at_start", true);
    Ok(format!(
        "# urcem bench faults: the servo against urcem-sim at {ip}\n{}",
        toml::to_string(&t)?
    ))
}

impl Rig {
    fn start(sc: Scenario, k: usize, out: &Path) -> anyhow::Result<Self> {
        // One address per scenario (not per run): two suites running at once do not share a sim.
        let slot = Scenario::ALL.iter().position(|s| *s == sc).unwrap_or(0);
        let ip: IpAddr = format!("127.0.0.{}", 120 + slot).parse()?;
        let domain = format!("bench-faults-{}-{k}", std::process::id());
        let log_dir = out.join(sc.name());
        std::fs::create_dir_all(&log_dir)?;
        let config = log_dir.join("servo.toml");
        std::fs::write(&config, servo_config(ip, &domain)?)?;
        let sim_bin = procs::binary("urcem-sim")?;
        let port = FAULT_PORT.to_string();
        let sim = test_support::sim::Sim::start(
            &sim_bin,
            ip,
            &[
                "--fault-port",
                &port,
                "--unlock-delay-s",
                "0.5",
                "--no-natnet",
                "--domain",
                &domain,
            ],
        )
        .map_err(anyhow::Error::msg)?;
        // The sim's fault port comes up with its other servers; wait for it.
        let t0 = Instant::now();
        while TcpStream::connect((ip, FAULT_PORT)).is_err() {
            if t0.elapsed() > Duration::from_secs(5) {
                bail!("urcem-sim's fault port {ip}:{FAULT_PORT} did not open");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let truth = TruthPoller::start(ip)?;
        // The recorder subscribes to every topic before the servo starts (ready over sd_notify, as in the demo):
        // the recording covers the whole run.
        let recording = log_dir.join("run.mcap");
        let exe = std::env::current_exe()?;
        let rec_args: Vec<String> = [
            "record",
            "--out",
            &recording.display().to_string(),
            "--domain",
            &domain,
            "--no-viz",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let recorder = procs::spawn_ready(
            "recorder",
            &exe,
            &rec_args,
            &log_dir,
            Duration::from_secs(10),
        )?;
        let node = Domain::new(&domain)?.node("urcem-bench-faults")?;
        let status = node.subscriber::<ServoStatus>()?;
        Ok(Self {
            ip,
            domain,
            log_dir,
            config,
            _sim: sim,
            truth,
            recorder: Some(recorder),
            recording,
            servo: None,
            servo_starts: 0,
            source: None,
            _node: node,
            status,
            last: ServoStatus::default(),
        })
    }

    /// Stops the recorder (SIGTERM: it finalises the file) and checks what the recording tells.
    fn finish_recording(&mut self, e: &Expect) -> RecordingCheck {
        let exit = self
            .recorder
            .take()
            .and_then(|mut r| r.stop(Duration::from_secs(10)));
        let mut c = recording::check(&self.recording, e);
        if !exit.is_some_and(|s| s.success()) {
            c.missing.push(format!(
                "a clean exit of the recorder ({})",
                exit.map_or("still running".to_string(), |s| s.to_string())
            ));
            c.ok = false;
        }
        c
    }

    fn inject(&self, line: &str) -> anyhow::Result<String> {
        fault_line(self.ip, line)
    }

    fn start_servo(&mut self) -> anyhow::Result<()> {
        self.servo_starts += 1;
        let bin = procs::binary("urcem-servo")?;
        let args = vec!["--config".to_string(), self.config.display().to_string()];
        self.servo = Some(procs::spawn_nth(
            "urcem-servo",
            &bin,
            &args,
            &self.log_dir,
            self.servo_starts,
        )?);
        Ok(())
    }

    fn start_source(&mut self) -> anyhow::Result<()> {
        let exe = std::env::current_exe()?;
        let args: Vec<String> = ["bench", "faults", "--segment-source", &self.domain]
            .iter()
            .map(|s| s.to_string())
            .collect();
        self.source = Some(procs::spawn("planner-standin", &exe, &args, &self.log_dir)?);
        Ok(())
    }

    /// The newest ServoStatus (kept in `self.last`) if fresher than 0.5 s.
    fn status(&mut self) -> Option<ServoStatus> {
        if let Ok(Some(s)) = self.status.latest() {
            self.last = s;
        }
        (monotonic_ns().saturating_sub(self.last.header.stamp_ns) < 500_000_000)
            .then_some(self.last)
    }

    fn wait_status(
        &mut self,
        secs: f64,
        what: &str,
        pred: impl Fn(&ServoStatus) -> bool,
    ) -> anyhow::Result<ServoStatus> {
        let deadline = Instant::now() + Duration::from_secs_f64(secs);
        loop {
            if let Some(s) = self.status()
                && pred(&s)
            {
                return Ok(s);
            }
            if let Some(p) = self.servo.as_mut()
                && let Some(e) = p.exited()
            {
                bail!(
                    "urcem-servo exited ({e}) waiting for {what}; see {}",
                    p.log.display()
                );
            }
            if Instant::now() >= deadline {
                bail!(
                    "no {what} within {secs} s; the servo: {}",
                    crate::operator::describe(&self.last)
                );
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// `urcem ack` in the scenario's domain, as an operator runs it; whether it was accepted.
    fn ack(&self) -> anyhow::Result<bool> {
        let exe = std::env::current_exe()?;
        let o = std::process::Command::new(exe)
            .args(["ack", "--domain", &self.domain, "--timeout", "20", "--json"])
            .stderr(std::process::Stdio::null())
            .output()
            .context("running urcem ack")?;
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_default();
        Ok(v["result"].as_str() == Some("Accepted"))
    }

    /// Waits until the arm moves in the truth (joint 0 faster than `v`), up to `secs`.
    fn wait_moving(&self, secs: f64, v: f64) -> Option<Sample> {
        self.truth.wait(secs, monotonic_ns(), |s| s.qd[0].abs() > v)
    }

    /// Watches the truth for `secs`: the arm stays within [`HOLD_TOL`] of where it is and at rest.
    fn holds_still(&self, secs: f64) -> Result<(), String> {
        let t0 = monotonic_ns();
        let start = self.truth.latest().ok_or("no truth")?;
        std::thread::sleep(Duration::from_secs_f64(secs));
        for s in self.truth.since(t0) {
            let d = s.travel_from(&start.q);
            if d > HOLD_TOL || !s.at_rest() {
                return Err(format!(
                    "the arm moved before the acknowledgement: {d:.4} rad, speed {:.3} rad/s",
                    s.qd.iter().fold(0.0_f64, |m, v| m.max(v.abs()))
                ));
            }
        }
        Ok(())
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        if let Some(r) = self.recorder.as_mut() {
            r.stop(Duration::from_secs(5));
        }
        if let Some(s) = self.source.as_mut() {
            procs::signal(s.id(), libc::SIGCONT);
            s.stop(Duration::from_secs(3));
        }
        if let Some(s) = self.servo.as_mut() {
            s.stop(Duration::from_secs(3));
        }
    }
}

fn fault_name(s: &ServoStatus) -> String {
    let f = Fault::from_u32(s.fault).unwrap_or(Fault::None);
    if f == Fault::None {
        let b = Fault::from_u32(s.blocking).unwrap_or(Fault::None);
        if b == Fault::None {
            return "none".into();
        }
        return format!(
            "blocked: {}",
            crate::operator::fault_text(b, s.blocking_detail)
        );
    }
    crate::operator::fault_text(f, s.fault_detail)
}

fn run_scenario(sc: Scenario, k: usize, out: &Path) -> anyhow::Result<Row> {
    let mut rig = Rig::start(sc, k, out)?;
    let mut row = failed_row(sc, String::new());
    let mut problems: Vec<String> = Vec::new();
    if sc == Scenario::MissingActualQ {
        rig.inject("hide_output actual_q")?;
        let t0 = monotonic_ns();
        rig.start_servo()?;
        rig.start_source()?;
        let st = rig.wait_status(15.0, "the servo naming the missing output", |s| {
            s.blocking == Fault::MissingRobotOutput as u32
        })?;
        row.servo_fault = format!(
            "blocked: {}",
            crate::operator::fault_text(Fault::MissingRobotOutput, st.blocking_detail)
        );
        row.detection_ms = Some(st.header.stamp_ns.saturating_sub(t0) as f64 * 1e-6);
        if !row.servo_fault.contains("actual_q") {
            problems.push(format!(
                "the servo does not name actual_q: {}",
                row.servo_fault
            ));
        }
        if st.state != ServoState::Connect as u32 {
            problems.push(format!(
                "servo left Connect: {}",
                crate::operator::describe(&st)
            ));
        }
        match rig.holds_still(HOLD_S) {
            Ok(()) => row.held = true,
            Err(e) => problems.push(e),
        }
        let st = rig.status().unwrap_or(rig.last);
        if st.state != ServoState::Connect as u32 {
            problems.push(format!(
                "servo left Connect: {}",
                crate::operator::describe(&st)
            ));
        }
        row.within_limit = true;
        // The controller gets the output back: the servo connects, then waits for the operator.
        rig.inject("clear")?;
        rig.wait_status(15.0, "the servo connected and waiting", |s| {
            s.state == ServoState::Stopped as u32 && s.fault == Fault::Started as u32
        })?;
        let acked = rig.ack()?;
        let moved = rig.wait_moving(5.0, RESUMED_SPEED).is_some();
        row.resumed_on_ack = Some(acked && moved);
        row.resumed = moved;
        return Ok(finish(row, &mut rig, problems, sc.story(t0, 0)));
    }

    rig.start_servo()?;
    rig.start_source()?;
    rig.wait_status(
        15.0,
        "the servo waiting for the start acknowledgement",
        |s| s.state == ServoState::Stopped as u32 && s.fault == Fault::Started as u32,
    )?;
    if rig.truth.latest().is_some_and(|s| !s.at_rest()) {
        problems.push("the arm moved before the start acknowledgement".into());
    }
    if !rig.ack()? {
        bail!(
            "the start acknowledgement was refused: {}",
            crate::operator::describe(&rig.last)
        );
    }
    rig.wait_moving(10.0, SPEED - 0.02)
        .context("the arm did not reach speed after the start acknowledgement")?;
    let s0 = rig.truth.latest().context("no truth")?;
    let t_inj = monotonic_ns();
    match sc {
        Scenario::FrozenQ => drop(rig.inject("freeze_q 1.5")?),
        Scenario::NanQ => drop(rig.inject("nan_q 0.3")?),
        Scenario::RobotRestart => drop(rig.inject("restart")?),
        Scenario::RtdeDrop => drop(rig.inject("drop_rtde 0.8")?),
        Scenario::ProtectiveStop => drop(rig.inject("protective_stop")?),
        Scenario::KillServo => {
            rig.servo.as_mut().context("no servo")?.kill();
        }
        Scenario::StopPlanner => {
            let p = rig.source.as_mut().context("no planner")?;
            procs::signal(p.id(), libc::SIGSTOP);
        }
        Scenario::MissingActualQ => unreachable!(),
    }
    let v0 = s0.qd[0].abs();
    row.speed_rad_s = v0;
    row.limit_rad = v0 * sc.budget_s() + v0 * v0 / (2.0 * STOP_ACCEL);
    // Rest in the truth: at rest over 40 ms of samples.
    let rest = rig.truth.wait(4.0, t_inj, |s| s.at_rest());
    match &rest {
        Some(r) => {
            row.stop_ms = Some(r.mono_ns.saturating_sub(t_inj) as f64 * 1e-6);
            let d = rig
                .truth
                .since(t_inj)
                .iter()
                .filter(|s| s.mono_ns <= r.mono_ns)
                .map(|s| s.travel_from(&s0.q))
                .fold(0.0, f64::max);
            row.stop_rad = Some(d);
            row.within_limit = d <= row.limit_rad + 0.002;
            if !row.within_limit {
                problems.push(format!(
                    "stopped after {d:.3} rad, beyond the braking limit {:.3} rad",
                    row.limit_rad
                ));
            }
        }
        None => problems.push("the arm did not come to rest within 4 s".into()),
    }
    // Detection: the servo's fault stamp, else the first braking in the truth.
    let braking = rig
        .truth
        .since(t_inj)
        .into_iter()
        .find(|s| s.qd[0].abs() < 0.97 * v0)
        .map(|s| s.mono_ns.saturating_sub(t_inj) as f64 * 1e-6);
    match sc {
        Scenario::KillServo | Scenario::StopPlanner => row.detection_ms = braking,
        _ => {
            let st = rig.wait_status(3.0, "the servo's fault", |s| {
                s.fault != Fault::None as u32 && s.fault_since_ns >= t_inj
            })?;
            row.servo_fault = fault_name(&st);
            row.detection_ms = Some(st.fault_since_ns.saturating_sub(t_inj) as f64 * 1e-6);
            let f = Fault::from_u32(st.fault).unwrap_or(Fault::None);
            if !sc.expected().contains(&f) {
                problems.push(format!("unexpected servo fault: {}", row.servo_fault));
            }
        }
    }
    // The cause goes away; nothing moves before the acknowledgement.
    match sc {
        Scenario::FrozenQ | Scenario::NanQ | Scenario::RtdeDrop | Scenario::RobotRestart => {
            rig.wait_status(15.0, "the cause gone (Stopped)", |s| {
                s.state == ServoState::Stopped as u32
            })?;
        }
        Scenario::ProtectiveStop => {
            rig.wait_status(3.0, "the protective stop", |s| {
                s.blocking == Fault::ProtectiveStop as u32
            })?;
        }
        Scenario::KillServo => {
            // The servo is dead: the control program's watchdog stopped the arm; it stays stopped.
            match rig.holds_still(1.0) {
                Ok(()) => {}
                Err(e) => problems.push(format!("with the servo dead: {e}")),
            }
            rig.start_servo()?;
            let st = rig.wait_status(15.0, "the restarted servo waiting", |s| {
                s.state == ServoState::Stopped as u32 && s.fault == Fault::Started as u32
            })?;
            row.servo_fault = format!("(restarted) {}", fault_name(&st));
        }
        Scenario::StopPlanner => {
            let st = rig.status().unwrap_or(rig.last);
            row.servo_fault = fault_name(&st);
            if st.fault != Fault::None as u32 {
                problems.push(format!(
                    "a stopped planner faulted the servo: {}",
                    row.servo_fault
                ));
            }
        }
        Scenario::MissingActualQ => unreachable!(),
    }
    match rig.holds_still(HOLD_S) {
        Ok(()) => row.held = true,
        Err(e) => problems.push(e),
    }
    if sc == Scenario::StopPlanner {
        // A planner that runs again is followed at once: not a fault, no acknowledgement.
        let p = rig.source.as_mut().context("no planner")?;
        let t_cont = monotonic_ns();
        procs::signal(p.id(), libc::SIGCONT);
        row.resumed = rig.wait_moving(5.0, RESUMED_SPEED).is_some();
        if !row.resumed {
            problems.push("no motion after the planner continued".into());
        }
        return Ok(finish(row, &mut rig, problems, sc.story(t_inj, t_cont)));
    }
    let acked = rig.ack()?;
    let moved = rig.wait_moving(8.0, RESUMED_SPEED).is_some();
    row.resumed_on_ack = Some(acked && moved);
    row.resumed = moved;
    if !(acked && moved) {
        problems.push(format!(
            "no motion after `urcem ack` (accepted: {acked}); the servo: {}",
            crate::operator::describe(&rig.last)
        ));
    }
    Ok(finish(row, &mut rig, problems, sc.story(t_inj, 0)))
}

fn finish(mut row: Row, rig: &mut Rig, mut problems: Vec<String>, story: Expect) -> Row {
    if let Some(c) = rig.truth.foreign_protective_stop() {
        row.collision = true;
        problems.push(format!("protective stop in the simulator: {c}"));
    }
    if row.resumed_on_ack == Some(false) && !problems.iter().any(|p| p.contains("ack")) {
        problems.push("not resumed after the acknowledgement".into());
    }
    let rec = rig.finish_recording(&story);
    if !rec.ok {
        problems.push(format!(
            "the recording {} does not tell what happened: {}",
            rec.file,
            rec.missing.join("; ")
        ));
    }
    row.recording = Some(rec);
    row.ok = problems.is_empty() && row.held && row.within_limit && !row.collision;
    row.failure = (!problems.is_empty()).then(|| problems.join("; "));
    row
}
