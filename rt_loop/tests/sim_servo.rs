//! urcem-servo's loop against the stand-in urcem-sim over real RTDE, script and dashboard connections, with the
//! robot-side faults urcem-sim injects (`--fault-port`) and an RTDE proxy that rewrites the controller's replies.
//!
//! Each test starts its own urcem-sim on its own 127.0.0.x address and uses its own iceoryx2 domain. The sim binary
//! is taken from `$URCEM_SIM`, from next to this test executable, or built with cargo for the same profile.

#![allow(clippy::needless_range_loop)]

use std::io::{BufRead, BufReader, Write};
use std::net::{IpAddr, SocketAddr, TcpListener, TcpStream};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use drivers::rtde::client::StateField;
use drivers::rtde::wire::{
    self, ClientMessage, PackageDecoder, PackageType, ProtocolVersion, ServerMessage,
};
use rt_loop::config::ServoConfig;
use rt_loop::io::Endpoints;
use rt_loop::runner::{Ports, Summary, run};
use shm_types::clock::monotonic_ns;
use shm_types::ipc::{Domain, Node, Publisher, Subscriber};
use shm_types::{
    DOF, Fault, JointState, OperatorCommand, OperatorKind, OperatorResult, ServoState, ServoStatus,
    VelocitySegment,
};
use test_support::segments::SegmentSource;
use test_support::sim::{Sim, find_sim, servo_config_toml};

/// The servo config of these tests (test_support's, shared with `urcem bench servo`), for a robot at `host`.
fn sim_config(host: &str, domain: &str, fifo: i32, cpu: Option<usize>) -> ServoConfig {
    ServoConfig::from_toml(
        &servo_config_toml(host, domain, fifo, cpu),
        std::path::Path::new("<sim_servo>"),
    )
    .expect("the tests' servo config is valid")
}

fn sim_bin() -> PathBuf {
    if let Some(p) = find_sim() {
        return p;
    }
    // Build it for the profile this test was built with (target/<profile>/deps/<test>).
    let exe = std::env::current_exe().unwrap();
    let profile_dir = exe.parent().unwrap().parent().unwrap();
    let profile = match profile_dir.file_name().unwrap().to_str().unwrap() {
        "debug" => "dev".to_string(),
        other => other.to_string(),
    };
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.toml");
    let status = std::process::Command::new(cargo)
        .args([
            "build",
            "-p",
            "sim_backend",
            "--bin",
            "urcem-sim",
            "--profile",
            &profile,
        ])
        .args(["--manifest-path", manifest])
        .env("CARGO_TARGET_DIR", profile_dir.parent().unwrap())
        .status()
        .expect("running cargo to build urcem-sim");
    assert!(status.success(), "building urcem-sim failed");
    find_sim().expect("urcem-sim built but not found")
}

/// Log lines of the servo loop's thread, captured for the test.
#[derive(Clone, Default)]
struct Captured(Arc<Mutex<Vec<u8>>>);

impl Captured {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.0.lock().unwrap()).into_owned()
    }
}

impl Write for Captured {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The servo loop on its own thread, with the test's subscribers and an operator-command publisher.
struct Servo {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Summary>>,
    _node: Node,
    status: Subscriber<ServoStatus>,
    joints: Subscriber<JointState>,
    segments: Subscriber<VelocitySegment>,
    operator: Publisher<OperatorCommand>,
    last: ServoStatus,
    log: Captured,
    token: u64,
}

impl Servo {
    fn start(ip: &str, domain: &str) -> Self {
        Self::start_with(sim_config(ip, domain, 0, None), domain)
    }

    /// Runs the loop with `cfg`; its log lines (info and up) are captured in `self.log`.
    fn start_with(cfg: ServoConfig, domain: &str) -> Self {
        let endpoints = Endpoints::from_config(&cfg).unwrap();
        Self::start_endpoints(cfg, endpoints, domain)
    }

    fn start_endpoints(cfg: ServoConfig, endpoints: Endpoints, domain: &str) -> Self {
        let node = Domain::new(domain).unwrap().node("test").unwrap();
        let status = node.subscriber::<ServoStatus>().unwrap();
        let joints = node.subscriber_with_buffer::<JointState>(64).unwrap();
        let segments = node.subscriber::<VelocitySegment>().unwrap();
        let operator = node.publisher::<OperatorCommand>().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let d = domain.to_string();
        let log = Captured::default();
        let writer = log.clone();
        let thread = std::thread::spawn(move || {
            let subscriber = tracing_subscriber::fmt()
                .with_max_level(tracing::Level::INFO)
                .with_ansi(false)
                .with_writer(move || writer.clone())
                .finish();
            let _guard = tracing::subscriber::set_default(subscriber);
            let node = Domain::new(&d).unwrap().node("urcem-servo").unwrap();
            let mut ports = Ports::open(&node).unwrap();
            run(&cfg, endpoints, &mut ports, &s, &mut ()).unwrap()
        });
        Servo {
            stop,
            thread: Some(thread),
            _node: node,
            status,
            joints,
            segments,
            operator,
            last: ServoStatus::default(),
            log,
            token: 0,
        }
    }

    /// Polls the status until `pred` holds or `secs` pass.
    fn wait_for(
        &mut self,
        secs: f64,
        what: &str,
        pred: impl Fn(&ServoStatus) -> bool,
    ) -> ServoStatus {
        let t0 = Instant::now();
        loop {
            if let Ok(Some(s)) = self.status.latest() {
                self.last = s;
                if pred(&s) {
                    return s;
                }
            }
            assert!(
                t0.elapsed().as_secs_f64() < secs,
                "timed out waiting for {what}; last status {:?}",
                self.last
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn state(&mut self) -> ServoState {
        if let Ok(Some(s)) = self.status.latest() {
            self.last = s;
        }
        ServoState::from_u32(self.last.state).unwrap()
    }

    fn drain_joints(&mut self, into: &mut Vec<JointState>) {
        while let Ok(Some(js)) = self.joints.next_frame() {
            into.push(js);
        }
    }

    /// Sends an operator command (as `urcem ack` / `urcem stop` do) and waits up to `secs` for the servo's final
    /// answer to it.
    fn operator(&mut self, kind: OperatorKind, secs: f64) -> ServoStatus {
        self.token += 1;
        let token = (std::process::id() as u64) << 32 | self.token;
        let mut c = OperatorCommand {
            kind: kind as u32,
            token,
            ..Default::default()
        };
        c.header.stamp_ns = monotonic_ns();
        self.operator.publish(&c).unwrap();
        self.wait_for(secs, "the answer to the operator command", |s| {
            s.operator_token == token
                && OperatorResult::from_u32(s.operator_result).is_some_and(|r| r.is_final())
        })
    }

    /// Acknowledges and asserts it was accepted.
    fn ack(&mut self, secs: f64) -> ServoStatus {
        let st = self.operator(OperatorKind::Ack, secs);
        assert_eq!(
            OperatorResult::from_u32(st.operator_result),
            Some(OperatorResult::Accepted),
            "acknowledgement refused: {st:?}"
        );
        st
    }

    /// Asserts that for `secs` nothing moves the arm: no Follow command, no Following, no segment accepted.
    fn assert_no_motion_for(&mut self, secs: f64, why: &str) {
        let accepted = self.wait_for(1.0, "status", |_| true).segments_accepted;
        let mut js = Vec::new();
        self.drain_joints(&mut js);
        js.clear();
        let t0 = Instant::now();
        while t0.elapsed().as_secs_f64() < secs {
            assert_ne!(self.state(), ServoState::Following, "{why}");
            assert_ne!(self.state(), ServoState::Ready, "{why}");
            std::thread::sleep(Duration::from_millis(10));
        }
        self.drain_joints(&mut js);
        for j in &js {
            assert_eq!(j.qd_cmd, [0.0; DOF], "{why}: a velocity was commanded");
        }
        assert_eq!(
            self.last.segments_accepted, accepted,
            "{why}: a segment was accepted"
        );
    }
}

/// One line to urcem-sim's fault port; returns the reply.
fn inject(ip: &str, port: u16, line: &str) -> String {
    let mut s = TcpStream::connect((ip, port)).expect("fault port");
    s.write_all(format!("{line}\n").as_bytes()).unwrap();
    let mut reply = String::new();
    BufReader::new(s).read_line(&mut reply).unwrap();
    assert!(reply.starts_with("ok"), "{line}: {reply}");
    reply
}

impl Drop for Servo {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn is(s: ServoState) -> impl Fn(&ServoStatus) -> bool {
    move |st| st.state == s as u32
}

const A_MAX: [f64; DOF] = [2.0, 2.0, 2.0, 2.5, 2.5, 2.5];
const V_MAX: [f64; DOF] = [1.0, 1.0, 1.0, 1.2, 1.2, 1.2];

#[test]
fn follows_segments_then_brakes_along_the_last_plan_when_the_source_stops() {
    let ip = "127.0.0.71";
    let domain = format!("t-sim-follow-{}", std::process::id());
    let _sim = Sim::start(&sim_bin(), ip.parse().unwrap(), &[]).unwrap();
    let mut servo = Servo::start(ip, &domain);
    servo.wait_for(15.0, "ready", is(ServoState::Ready));
    let source = SegmentSource::start(&domain, 5).unwrap();
    servo.wait_for(5.0, "following", is(ServoState::Following));
    // Follow a while: twenty plans (0.8 s at the stand-in's 25 Hz) accepted.
    let trips_before = servo
        .wait_for(10.0, "twenty plans followed", |s| {
            s.state == ServoState::Following as u32 && s.segments_accepted >= 20
        })
        .watchdog_trips;
    let mut js = Vec::new();
    servo.drain_joints(&mut js);
    js.clear();

    // The planner dies: the last segment is finished (it ends at rest), no ramp of our own.
    source.paused.store(true, Ordering::Relaxed);
    let st = servo.wait_for(3.0, "ready after the last segment", is(ServoState::Ready));
    // Read after Ready: a segment published while the pause was being set is in the queue by now.
    let last = servo
        .segments
        .latest()
        .unwrap()
        .expect("the stand-in planner published segments");
    // The measured velocity follows the last (zero) command within the joint lag.
    test_support::wait_until(
        "the arm at rest after the last segment",
        Duration::from_secs(2),
        || {
            servo.drain_joints(&mut js);
            js.last()
                .is_some_and(|j| j.qd.iter().all(|v| v.abs() < 0.01))
        },
    );
    assert_eq!(
        st.watchdog_trips, trips_before,
        "finished the plan, no watchdog ramp"
    );

    // Commands were continuous and within the limits; the arm is at rest at the plan's end.
    assert!(js.len() > 50, "{} joint states", js.len());
    for w in js.windows(2) {
        let dt = (w[1].header.stamp_ns - w[0].header.stamp_ns) as f64 * 1e-9;
        for j in 0..DOF {
            assert!(w[1].qd_cmd[j].abs() <= V_MAX[j] + 1e-9);
            let a = (w[1].qd_cmd[j] - w[0].qd_cmd[j]) / dt.max(0.008);
            assert!(a.abs() <= A_MAX[j] * 1.001 + 1e-6, "joint {j}: a {a}");
            assert!(
                w[1].qd[j].abs() <= V_MAX[j] * 1.1,
                "measured speed joint {j}: {}",
                w[1].qd[j]
            );
        }
    }
    let end = js.last().unwrap();
    assert_eq!(end.qd_cmd, [0.0; DOF]);
    // The followed plan is the last one published; the arm ends where it planned to.
    let planned_end = last.q[last.n as usize - 1];
    for j in 0..DOF {
        assert!(
            (end.q[j] - planned_end[j]).abs() < 0.02,
            "joint {j}: at {} planned {}",
            end.q[j],
            planned_end[j]
        );
    }
    drop(source);
}

#[test]
fn connection_loss_faults_and_after_the_sim_returns_moves_only_after_an_ack() {
    let ip = "127.0.0.72";
    let domain = format!("t-sim-reconnect-{}", std::process::id());
    let bin = sim_bin();
    let mut sim = Sim::start(&bin, ip.parse().unwrap(), &[]).unwrap();
    let mut servo = Servo::start(ip, &domain);
    servo.wait_for(15.0, "ready", is(ServoState::Ready));
    let source = SegmentSource::start(&domain, 5).unwrap();
    servo.wait_for(5.0, "following", is(ServoState::Following));

    sim.kill();
    let st = servo.wait_for(3.0, "faulted", is(ServoState::Faulted));
    assert_eq!(Fault::from_u32(st.fault), Some(Fault::ConnectionLost));
    let accepted_at_loss = st.segments_accepted;
    // While the robot is away an acknowledgement is refused, and nothing is followed.
    let st = servo.operator(OperatorKind::Ack, 3.0);
    assert_eq!(
        OperatorResult::from_u32(st.operator_result),
        Some(OperatorResult::Refused)
    );
    assert_eq!(
        Fault::from_u32(st.operator_detail),
        Some(Fault::ConnectionLost)
    );

    let _sim2 = Sim::start(&bin, ip.parse().unwrap(), &[]).unwrap();
    // Reconnected: the cause is gone, the planner stand-in keeps publishing, but nothing moves by itself.
    servo.wait_for(15.0, "stopped after reconnect", is(ServoState::Stopped));
    servo.assert_no_motion_for(1.5, "after a reconnection, before the acknowledgement");
    assert_eq!(servo.last.segments_accepted, accepted_at_loss);
    let acked = servo.ack(3.0);
    let st = servo.wait_for(5.0, "following again", is(ServoState::Following));
    assert!(st.segments_accepted > accepted_at_loss);
    assert!(st.last_transition_ns > acked.last_transition_ns - 1);
    assert_eq!(st.fault, Fault::None as u32);
    drop(source);
}

#[test]
fn protective_stop_means_no_commands_until_unlocked_and_acknowledged() {
    let ip = "127.0.0.73";
    let domain = format!("t-sim-pstop-{}", std::process::id());
    let _sim = Sim::start(
        &sim_bin(),
        ip.parse().unwrap(),
        &["--unlock-delay-s", "0.5"],
    )
    .unwrap();
    let mut servo = Servo::start(ip, &domain);
    servo.wait_for(15.0, "ready", is(ServoState::Ready));
    let source = SegmentSource::start(&domain, 5).unwrap();
    servo.wait_for(5.0, "following", is(ServoState::Following));

    // Someone else drives a joint beyond its speed limit: the controller protective-stops. The servo sees the arm
    // leave its command (a fault of its own) or the protective stop, whichever comes first.
    let ipa: IpAddr = ip.parse().unwrap();
    let mut s = TcpStream::connect(SocketAddr::new(ipa, 30002)).unwrap();
    s.write_all(b"speedj([4.0,0,0,0,0,0],40,1.0)\n").unwrap();
    drop(s);
    let st = servo.wait_for(3.0, "faulted", is(ServoState::Faulted));
    assert!(
        matches!(
            Fault::from_u32(st.fault),
            Some(Fault::PositionVsCommand | Fault::ProtectiveStop)
        ),
        "{st:?}"
    );
    servo.wait_for(3.0, "the protective stop", |s| {
        s.blocking == Fault::ProtectiveStop as u32
    });
    let mut js = Vec::new();
    servo.drain_joints(&mut js);
    js.clear();
    // An observation window (nothing may happen in it), not a wait for something.
    std::thread::sleep(Duration::from_millis(1000));
    servo.drain_joints(&mut js);
    assert!(!js.is_empty());
    for j in &js {
        assert_eq!(j.qd_cmd, [0.0; DOF], "no command while protective-stopped");
        assert_eq!(j.servo_state, ServoState::Faulted as u32);
    }
    assert_eq!(servo.state(), ServoState::Faulted, "waits for the operator");

    // The operator unlocks on the dashboard; the servo re-uploads its program, and still waits for the ack.
    let mut d = drivers::dashboard::DashboardClient::connect(
        SocketAddr::new(ipa, 29999),
        Duration::from_secs(1),
    )
    .unwrap();
    d.unlock_protective_stop().unwrap();
    servo.wait_for(10.0, "stopped after unlock", is(ServoState::Stopped));
    servo.assert_no_motion_for(1.0, "unlocked but not acknowledged");
    servo.ack(3.0);
    servo.wait_for(5.0, "following after the ack", is(ServoState::Following));
    drop(source);
}

#[test]
fn ack_unlocks_a_protective_stop_over_the_dashboard_once_allowed_then_resumes() {
    let mut r = FaultRig::start_with(
        "127.0.0.74",
        "ackunlock",
        &["--unlock-delay-s", "0.5"],
        |c| {
            c.robot.protective_stop_unlock_delay_ms = 700;
        },
    );
    let (st, _) = r.fault_after("protective_stop", 1.0);
    assert_eq!(Fault::from_u32(st.fault), Some(Fault::ProtectiveStop));
    // One acknowledgement: the servo waits out the unlock delay, unlocks, restarts its program, resumes.
    let t = Instant::now();
    let st = r.servo.ack(15.0);
    assert_eq!(st.acks, 1);
    assert!(
        t.elapsed() >= Duration::from_millis(600),
        "unlocked too early"
    );
    r.servo
        .wait_for(5.0, "following after the ack", is(ServoState::Following));
    assert!(
        r.servo
            .log
            .text()
            .contains("protective stop unlocked over the dashboard")
    );
}

/// A sim with a fault port, a servo, a planner stand-in moving joint 0 at 0.47 rad/s: following.
struct FaultRig {
    ip: &'static str,
    fault_port: u16,
    _sim: Sim,
    servo: Servo,
    source: Option<SegmentSource>,
}

/// Joint 0 speeds up at 0.4 rad/s² (from the first plan on) to 0.47 rad/s and keeps it; the others hold.
fn joint0_to_047(j: usize, t: f64) -> f64 {
    static T0: std::sync::OnceLock<f64> = std::sync::OnceLock::new();
    let t0 = *T0.get_or_init(|| t);
    if j == 0 {
        (0.4 * (t - t0)).clamp(0.0, 0.47)
    } else {
        0.0
    }
}

impl FaultRig {
    fn start(ip: &'static str, name: &str) -> Self {
        Self::start_with(ip, name, &[], |_| {})
    }

    fn start_with(
        ip: &'static str,
        name: &str,
        sim_args: &[&str],
        cfg: impl FnOnce(&mut ServoConfig),
    ) -> Self {
        let fault_port = 30010;
        let domain = format!("t-sim-{name}-{}", std::process::id());
        let port = fault_port.to_string();
        let mut args = vec!["--fault-port", port.as_str()];
        args.extend_from_slice(sim_args);
        let sim = Sim::start(&sim_bin(), ip.parse().unwrap(), &args).unwrap();
        let mut c = sim_config(ip, &domain, 0, None);
        cfg(&mut c);
        let mut servo = Servo::start_with(c, &domain);
        servo.wait_for(15.0, "ready", is(ServoState::Ready));
        let source = SegmentSource::start_with(&domain, 5, joint0_to_047).unwrap();
        servo.wait_for(5.0, "following", is(ServoState::Following));
        let t0 = Instant::now();
        loop {
            let mut js = Vec::new();
            servo.drain_joints(&mut js);
            if js.last().is_some_and(|j| j.qd[0] > 0.45) {
                break;
            }
            assert!(t0.elapsed() < Duration::from_secs(10), "not up to speed");
            std::thread::sleep(Duration::from_millis(10));
        }
        FaultRig {
            ip,
            fault_port,
            _sim: sim,
            servo,
            source: Some(source),
        }
    }

    fn inject(&self, line: &str) -> String {
        inject(self.ip, self.fault_port, line)
    }

    /// Injects `line`, waits for the fault; returns (status, ms from the injection to the fault).
    fn fault_after(&mut self, line: &str, secs: f64) -> (ServoStatus, f64) {
        let t = monotonic_ns();
        self.inject(line);
        let st = self
            .servo
            .wait_for(secs, "faulted", |s| s.state == ServoState::Faulted as u32);
        (st, st.fault_since_ns.saturating_sub(t) as f64 * 1e-6)
    }
}

impl Drop for FaultRig {
    fn drop(&mut self) {
        self.source.take();
    }
}

#[test]
fn frozen_actual_q_on_the_robot_is_detected_the_arm_brakes_and_nothing_resumes_by_itself() {
    let mut r = FaultRig::start("127.0.0.75", "freeze");
    let (st, ms) = r.fault_after("freeze_q 1.5", 1.0);
    eprintln!(
        "frozen actual_q at 0.47 rad/s: fault {:?} after {ms:.1} ms ({:.1} ticks)",
        Fault::from_u32(st.fault),
        ms / 8.0
    );
    assert_eq!(Fault::from_u32(st.fault), Some(Fault::PositionVsVelocity));
    assert!(ms < 60.0, "detected {ms} ms after the freeze");
    // The arm brakes (its measured velocity, still live, falls to zero) within v/a = 0.47/2.5 s and a margin.
    let t0 = Instant::now();
    let frozen_q = loop {
        let mut js = Vec::new();
        r.servo.drain_joints(&mut js);
        if let Some(j) = js.last()
            && j.qd.iter().all(|v| v.abs() < 0.005)
        {
            break j.q;
        }
        assert!(
            t0.elapsed() < Duration::from_millis(600),
            "the arm did not stop"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    // actual_q comes back (1.5 s after the freeze) and jumps to where the arm is (it moved on and braked while
    // the data stood still); the servo does not resume by itself.
    test_support::wait_until(
        "actual_q back after the freeze",
        Duration::from_secs(5),
        || {
            let mut js = Vec::new();
            r.servo.drain_joints(&mut js);
            js.iter().any(|j| (j.q[0] - frozen_q[0]).abs() > 1e-3)
        },
    );
    r.servo
        .assert_no_motion_for(2.0, "after the data came back, before the acknowledgement");
    assert_eq!(r.servo.state(), ServoState::Stopped);
    assert_eq!(
        Fault::from_u32(r.servo.last.fault),
        Some(Fault::PositionVsVelocity)
    );
    r.servo.ack(3.0);
    r.servo
        .wait_for(5.0, "following after the ack", is(ServoState::Following));
}

#[test]
fn nan_in_the_robot_state_stops_the_arm_and_waits_for_an_ack() {
    let mut r = FaultRig::start("127.0.0.76", "nan");
    let (st, ms) = r.fault_after("nan_q 0.3", 1.0);
    assert_eq!(Fault::from_u32(st.fault), Some(Fault::NonFiniteState));
    assert!(ms < 30.0, "{ms} ms");
    let st = r.servo.wait_for(3.0, "cause gone", is(ServoState::Stopped));
    assert_eq!(Fault::from_u32(st.fault), Some(Fault::NonFiniteState));
    r.servo
        .assert_no_motion_for(1.5, "after the NaN, before the ack");
    r.servo.ack(3.0);
    r.servo
        .wait_for(5.0, "following", is(ServoState::Following));
}

#[test]
fn a_controller_restart_under_the_servo_faults_and_waits_for_an_ack() {
    let mut r = FaultRig::start("127.0.0.77", "restart");
    let (st, ms) = r.fault_after("restart", 1.0);
    assert_eq!(Fault::from_u32(st.fault), Some(Fault::ControllerRestarted));
    assert!(ms < 30.0, "{ms} ms");
    // The program was stopped; the servo uploads it again (it plays, in stop mode) and then waits.
    r.servo.wait_for(
        10.0,
        "program back, waiting for the ack",
        is(ServoState::Stopped),
    );
    r.servo
        .assert_no_motion_for(1.5, "after a robot restart, before the ack");
    r.servo.ack(3.0);
    r.servo
        .wait_for(5.0, "following", is(ServoState::Following));
}

#[test]
fn a_dropped_rtde_link_faults_and_reconnects_but_waits_for_an_ack() {
    let mut r = FaultRig::start("127.0.0.78", "droplink");
    let (st, ms) = r.fault_after("drop_rtde 0.8", 1.0);
    assert_eq!(Fault::from_u32(st.fault), Some(Fault::ConnectionLost));
    assert!(ms < 100.0, "{ms} ms");
    r.servo
        .wait_for(10.0, "reconnected, waiting", is(ServoState::Stopped));
    r.servo
        .assert_no_motion_for(1.5, "after reconnecting, before the ack");
    r.servo.ack(3.0);
    r.servo
        .wait_for(5.0, "following", is(ServoState::Following));
}

#[test]
fn a_controller_flooding_text_messages_is_rate_limited_in_the_servo_log() {
    let mut r = FaultRig::start("127.0.0.79", "flood");
    let per_conn = 100_000u64;
    // Every RTDE connection of the servo (receive and control) gets the flood.
    let reply = r.inject(&format!("flood_text {per_conn}"));
    let conns: u64 = reply
        .split(" to ")
        .nth(1)
        .and_then(|x| x.split(' ').next())
        .and_then(|x| x.parse().ok())
        .unwrap();
    assert!(conns >= 1, "{reply}");
    let n = per_conn * conns;
    // Every message is either logged or counted in a "suppressed" summary: wait until all are accounted for.
    let t0 = Instant::now();
    let (lines, logged, suppressed) = loop {
        let text = r.servo.log.text();
        let logged = text
            .matches("urcem-sim fault injection: text message")
            .count() as u64;
        let suppressed: u64 = text
            .lines()
            .filter_map(|l| l.split("suppressed ").nth(1))
            .filter_map(|rest| rest.split(' ').next()?.parse::<u64>().ok())
            .sum();
        if logged + suppressed >= n {
            break (text.lines().count(), logged, suppressed);
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "{logged} logged + {suppressed} suppressed of {n}"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let secs = t0.elapsed().as_secs_f64();
    eprintln!(
        "text flood of {n}: {lines} log lines in all, {logged} messages logged, {suppressed} suppressed, {secs:.1} s"
    );
    // Every flood message is logged or counted (the count also holds the sim's few other messages).
    assert!(
        (n..n + 10).contains(&(logged + suppressed)),
        "{logged} + {suppressed}"
    );
    // At most 10 lines a second per connection plus one summary a second (and a few lines of its own).
    assert!(
        (logged as f64) <= 10.0 * conns as f64 * (secs + 2.0),
        "{logged} lines in {secs} s"
    );
    assert!(lines < 200, "{lines} log lines");
    // The flood does not stop the servo from following.
    assert_eq!(r.servo.state(), ServoState::Following);
}

/// An RTDE proxy between the servo and urcem-sim that answers the controller's output recipe reply with
/// NOT_FOUND for `actual_q`, as a controller without it would.
struct NotFoundProxy {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
}

impl NotFoundProxy {
    fn start(bind: &str, upstream: SocketAddr, hide: &'static str) -> Self {
        let listener = TcpListener::bind((bind, 30004)).unwrap();
        listener.set_nonblocking(true).unwrap();
        let addr = listener.local_addr().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                match listener.accept() {
                    Ok((client, _)) => {
                        let Ok(server) = TcpStream::connect(upstream) else {
                            continue;
                        };
                        let s2 = s.clone();
                        std::thread::spawn(move || proxy_pair(client, server, hide, &s2));
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(10)),
                }
            }
        });
        NotFoundProxy { addr, stop }
    }
}

impl Drop for NotFoundProxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

fn forward(ptype: PackageType, payload: &[u8], out: &mut Vec<u8>) {
    let start = wire::begin_package(out, ptype);
    out.extend_from_slice(payload);
    wire::finish_package(out, start).unwrap();
}

fn proxy_pair(client: TcpStream, server: TcpStream, hide: &'static str, stop: &AtomicBool) {
    // The names of the client's last output setup request, shared with the reply direction.
    let names: Arc<Mutex<Vec<String>>> = Arc::default();
    let (mut c_in, mut c_out) = (client.try_clone().unwrap(), client);
    let (mut s_in, mut s_out) = (server.try_clone().unwrap(), server);
    for st in [&c_in, &s_in] {
        st.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
    }
    let n2 = names.clone();
    let up = std::thread::spawn(move || {
        let mut dec = PackageDecoder::new();
        let mut out = Vec::new();
        loop {
            match dec.read_from(&mut c_in) {
                Ok(0) => return,
                Ok(_) => {}
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => continue,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                Err(_) => return,
            }
            out.clear();
            while let Ok(Some(pkg)) = dec.next_package() {
                if let Ok(ClientMessage::SetupOutputs { variables, .. }) =
                    ClientMessage::decode(pkg, ProtocolVersion::V2)
                {
                    *n2.lock().unwrap() = wire::split_list(variables).map(str::to_owned).collect();
                }
                forward(pkg.ptype, pkg.payload, &mut out);
            }
            if s_out.write_all(&out).is_err() {
                return;
            }
        }
    });
    let mut dec = PackageDecoder::new();
    let mut out = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        match dec.read_from(&mut s_in) {
            Ok(0) => break,
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => continue,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
            Err(_) => break,
        }
        out.clear();
        while let Ok(Some(pkg)) = dec.next_package() {
            match ServerMessage::decode(pkg, ProtocolVersion::V2) {
                Ok(ServerMessage::SetupOutputsReply { types, .. }) => {
                    let names = names.lock().unwrap().clone();
                    let mut hidden = false;
                    let types: Vec<&str> = wire::split_list(types)
                        .zip(names.iter())
                        .map(|(t, n)| {
                            if n == hide {
                                hidden = true;
                                wire::NOT_FOUND
                            } else {
                                t
                            }
                        })
                        .collect();
                    let list = types.join(",");
                    // A controller that answers NOT_FOUND sets up no recipe (id 0).
                    let id = if hidden { 0 } else { 1 };
                    ServerMessage::SetupOutputsReply {
                        recipe_id: Some(id),
                        types: &list,
                    }
                    .encode(ProtocolVersion::V2, &mut out)
                    .unwrap();
                }
                _ => forward(pkg.ptype, pkg.payload, &mut out),
            }
        }
        if c_out.write_all(&out).is_err() {
            break;
        }
    }
    let _ = c_out.shutdown(std::net::Shutdown::Both);
    let _ = up.join();
}

#[test]
fn a_controller_answering_not_found_for_actual_q_never_lets_the_servo_leave_connect() {
    // urcem-sim on one address; the proxy (the "controller" the servo sees) on another, same ports otherwise.
    let sim_ip = "127.0.0.80";
    let proxy_ip = "127.0.0.81";
    let _sim = Sim::start(&sim_bin(), sim_ip.parse().unwrap(), &[]).unwrap();
    let upstream: SocketAddr = format!("{sim_ip}:30004").parse().unwrap();
    let proxy = NotFoundProxy::start(proxy_ip, upstream, "actual_q");
    assert_eq!(proxy.addr.port(), 30004);
    let domain = format!("t-sim-notfound-{}", std::process::id());
    let mut cfg = sim_config(sim_ip, &domain, 0, None);
    cfg.robot.host = proxy_ip.into();
    // The script and dashboard ports are the sim's own (the proxy serves only RTDE).
    let mut endpoints = Endpoints::from_config(&cfg).unwrap();
    endpoints.script = format!("{sim_ip}:30002").parse().unwrap();
    endpoints.dashboard = format!("{sim_ip}:29999").parse().unwrap();
    let mut servo = Servo::start_endpoints(cfg, endpoints, &domain);
    let source = SegmentSource::start(&domain, 5).unwrap();
    // The true arm, read straight from the sim.
    let mut rx =
        drivers::rtde::client::RtdeReceive::connect(drivers::rtde::client::ReceiveConfig::new(
            drivers::rtde::client::ConnectConfig::new(upstream),
        ))
        .unwrap();
    let mut truth = drivers::rtde::client::RobotState::default();
    rx.recv_into(&mut truth).unwrap();
    let q0 = truth.actual_q;

    let st = servo.wait_for(10.0, "the missing output reported", |s| {
        s.blocking == Fault::MissingRobotOutput as u32
    });
    assert_eq!(st.blocking_detail, StateField::ActualQ as i32);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(3) {
        assert_eq!(servo.state(), ServoState::Connect, "never leaves Connect");
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut js = Vec::new();
    servo.drain_joints(&mut js);
    assert!(
        js.is_empty(),
        "no JointState (no q = 0 published as real state)"
    );
    assert_eq!(servo.last.segments_accepted, 0);
    rx.recv_into(&mut truth).unwrap();
    for j in 0..DOF {
        assert!(
            (truth.actual_q[j] - q0[j]).abs() < 1e-3,
            "the arm moved: {q0:?} -> {:?}",
            truth.actual_q
        );
    }
    let log = servo.log.text();
    assert!(
        log.contains("does not provide [\"actual_q\"]") && log.contains("ERROR"),
        "the log names the missing variable: {log}"
    );
    drop(source);
}
