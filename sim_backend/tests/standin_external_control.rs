//! The UR Client Library's `external_control` program (what `ur_robot_driver` uploads) against urcem-sim, driven by a
//! small peer written here from the library's protocol documentation (reverse interface, trajectory point interface,
//! script command interface): no client of it (C++ library, ROS 2 driver) is installable on this machine.
//!
//! The peer listens on loopback ports, sends the program (as the driver does in headless mode: `stop program`, then
//! `def externalControl():` with the script body indented) to the primary port, accepts the program's three
//! connections in the script's order, and writes 8-int32 reverse messages, 21-int32 trajectory points and 28-int32
//! script commands, all big-endian with values scaled by 10⁶.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant};

use sim_backend::standin::arm::{ArmConfig, runtime_state};
use sim_backend::standin::clock::Pacing;
use sim_backend::standin::controller::{ControllerConfig, Event, ProgramKind};
use sim_backend::standin::server::{self, SimConfig, SimHandle};
use test_support::wait_until;

const MULT: f64 = 1e6;
const START: [f64; 6] = [1.5, -1.8, 1.75, -1.25, -1.6, 0.0];

// Control modes and trajectory actions of the protocol.
const MODE_STOPPED: i32 = -2;
const MODE_IDLE: i32 = 0;
const MODE_SERVOJ: i32 = 1;
const MODE_SPEEDJ: i32 = 2;
const MODE_FORWARD: i32 = 3;
const TRAJ_NOOP: i32 = 0;
const TRAJ_RECEIVE: i32 = 1;
const TRAJ_CANCEL: i32 = -1;
const POINT_MOVEJ: i32 = 0;
const POINT_SPLINE: i32 = 51;
const SPLINE_CUBIC: i32 = 1;
const SPLINE_QUINTIC: i32 = 2;
const END_TOOL_CONTACT: i32 = 6;

fn sim() -> SimHandle {
    server::start(SimConfig {
        bind: "127.0.0.1".parse().unwrap(),
        dashboard_port: 0,
        rtde_port: 0,
        script_ports: [0, 0, 0],
        pacing: Pacing::Realtime { speed: 1.0 },
        mocap: None,
        controller: ControllerConfig {
            arm: ArmConfig {
                start_running: true,
                q_init: START,
                ..ArmConfig::default()
            },
            ..Default::default()
        },
    })
    .expect("start urcem-sim")
}

/// The PC side: three listening sockets and, once the program connected, the three streams.
struct Peer {
    reverse: TcpStream,
    trajectory: TcpStream,
    command: TcpStream,
}

/// The parts of external_control.urscript the stand-in reads, filled in as the driver's ScriptReader does, around a
/// body that is not interpreted (the real script is ~1200 lines).
fn program(host: &str, reverse: u16, trajectory: u16, command: u16) -> String {
    let body = format!(
        "steptime = get_steptime()\nMULT_jointstate = 1000000\nMULT_time = 1000000\nSTOPJ_ACCELERATION = 4.0\n\
         thread servoThread():\n  while control_mode == MODE_SERVOJ:\n    servoj(q, t=steptime, lookahead_time=0.03, gain=2000)\n  end\nend\n\
         traj_flag = connect_socket_with_retry(\"{host}\", {trajectory}, \"trajectory_socket\")\n\
         com_flag = connect_socket_with_retry(\"{host}\", {command}, \"script_command_socket\")\n\
         rev_flag = connect_socket_with_retry(\"{host}\", {reverse}, \"reverse_socket\")\n\
         while control_mode > MODE_STOPPED:\n  params_mult = socket_read_binary_integer(8, \"reverse_socket\", read_timeout)\nend\n"
    );
    let mut p = String::from("stop program\ndef externalControl():\n");
    for line in body.lines() {
        p.push('\t');
        p.push_str(line);
        p.push('\n');
    }
    p.push_str("end\n");
    p
}

fn accept(l: &TcpListener, what: &str) -> TcpStream {
    l.set_nonblocking(true).unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        match l.accept() {
            Ok((s, _)) => {
                s.set_nonblocking(false).unwrap();
                s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
                s.set_nodelay(true).unwrap();
                return s;
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                assert!(
                    Instant::now() < deadline,
                    "the program never connected its {what}"
                );
                std::thread::sleep(Duration::from_millis(2));
            }
            Err(e) => panic!("{what}: {e}"),
        }
    }
}

impl Peer {
    /// Listen, upload the program to the primary port, accept the program's connections.
    fn start(h: &SimHandle) -> Self {
        let rl = TcpListener::bind("127.0.0.1:0").unwrap();
        let tl = TcpListener::bind("127.0.0.1:0").unwrap();
        let cl = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = |l: &TcpListener| l.local_addr().unwrap().port();
        let text = program("127.0.0.1", port(&rl), port(&tl), port(&cl));
        let mut s = TcpStream::connect(h.addrs.script[0]).unwrap();
        s.write_all(text.as_bytes()).unwrap();
        drop(s);
        // The script connects trajectory, script command, then reverse.
        let trajectory = accept(&tl, "trajectory socket");
        let command = accept(&cl, "script command socket");
        let reverse = accept(&rl, "reverse socket");
        wait_until("the program running", Duration::from_secs(2), || {
            let c = h.shared.ctrl();
            c.runtime_state() == runtime_state::PLAYING
                && c.program_kind() == Some(ProgramKind::ExternalControl)
        });
        Self {
            reverse,
            trajectory,
            command,
        }
    }

    fn ints(stream: &mut TcpStream, v: &[i32]) {
        let mut b = Vec::new();
        for x in v {
            b.extend_from_slice(&x.to_be_bytes());
        }
        stream.write_all(&b).unwrap();
    }

    /// ReverseInterface::write: [read timeout ms, 6 values × 10⁶, mode].
    fn reverse(&mut self, timeout_ms: i32, values: [f64; 6], mode: i32) {
        let mut m = vec![timeout_ms];
        m.extend(values.iter().map(|v| (v * MULT).round() as i32));
        m.push(mode);
        Self::ints(&mut self.reverse, &m);
    }

    /// writeTrajectoryControlMessage: [timeout, action, points, 0 × 4, FORWARD].
    fn trajectory_control(&mut self, timeout_ms: i32, action: i32, points: i32) {
        Self::ints(
            &mut self.reverse,
            &[timeout_ms, action, points, 0, 0, 0, 0, MODE_FORWARD],
        );
    }

    /// A trajectory point: positions, second and third blocks, time, blend or spline type, motion type.
    fn point(
        &mut self,
        q: [f64; 6],
        second: [f64; 6],
        third: [f64; 6],
        time: f64,
        blend_or_type: i32,
        kind: i32,
    ) {
        let mut m: Vec<i32> = Vec::new();
        for block in [q, second, third] {
            m.extend(block.iter().map(|v| (v * MULT).round() as i32));
        }
        m.push((time * MULT).round() as i32);
        m.push(blend_or_type);
        m.push(kind);
        assert_eq!(m.len(), 21);
        Self::ints(&mut self.trajectory, &m);
    }

    fn read_int(stream: &mut TcpStream) -> i32 {
        let mut b = [0u8; 4];
        stream
            .read_exact(&mut b)
            .expect("an int32 from the program");
        i32::from_be_bytes(b)
    }

    /// Keep the reverse socket alive with `mode` messages every 2 ms while `done` is false (at most `max`).
    fn keepalive_until(
        &mut self,
        mode: i32,
        values: [f64; 6],
        max: Duration,
        mut done: impl FnMut() -> bool,
    ) {
        let deadline = Instant::now() + max;
        while !done() {
            assert!(
                Instant::now() < deadline,
                "condition not reached while keeping alive"
            );
            if mode == MODE_FORWARD {
                self.trajectory_control(200, TRAJ_NOOP, 0);
            } else {
                self.reverse(200, values, mode);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

fn closed(s: &mut TcpStream) -> bool {
    let mut b = [0u8; 64];
    matches!(s.read(&mut b), Ok(0) | Err(_))
}

#[test]
fn external_control_servoj_stream_is_followed_and_the_keepalive_timeout_stops_the_program() {
    let h = sim();
    let mut peer = Peer::start(&h);
    // Stream a 0.2 rad/s ramp on joints 0 and 5 at 500 Hz for 1 s (read timeout 100 ms in every message).
    let t0 = Instant::now();
    let mut q = START;
    let mut mid = None;
    while t0.elapsed() < Duration::from_secs(1) {
        let t = t0.elapsed().as_secs_f64();
        q[0] = START[0] + 0.2 * t;
        q[5] = START[5] - 0.2 * t;
        peer.reverse(100, q, MODE_SERVOJ);
        if mid.is_none() && t >= 0.5 {
            mid = Some(h.shared.latest());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let s = h.shared.latest();
    let mid = mid.expect("a snapshot half-way through the stream");
    // Behind by the servo filter, command delay, joint lag and transport: well under 0.2 rad/s × 50 ms.
    assert!(
        (s.actual_q[0] - q[0]).abs() < 0.01,
        "{} vs {}",
        s.actual_q[0],
        q[0]
    );
    assert!((s.actual_q[5] - q[5]).abs() < 0.01);
    // The commanded speed over the second half of the stream (the controller's target_q against its own clock): the
    // target_qd of one 2 ms cycle follows this test's sleep-paced sender, whose spacing jitters under load.
    let speed = (s.target_q[0] - mid.target_q[0]) / ((s.time_ns - mid.time_ns) as f64 * 1e-9);
    assert!(
        (speed - 0.2).abs() < 0.02,
        "moving at the streamed speed: {speed} rad/s (target_qd now {})",
        s.target_qd[0]
    );
    // The PC goes silent: after the 100 ms read timeout the program stops the arm and ends.
    let silent = Instant::now();
    wait_until("the program to stop", Duration::from_secs(2), || {
        h.shared.ctrl().runtime_state() == runtime_state::STOPPED
    });
    assert!(
        silent.elapsed() >= Duration::from_millis(90),
        "not before the timeout"
    );
    wait_until("rest", Duration::from_secs(2), || {
        h.shared.ctrl().arm().at_rest()
    });
    assert!(closed(&mut peer.reverse), "the program closed its sockets");
    let events = h.shared.ctrl().take_events();
    assert!(events.iter().any(
        |e| matches!(e, Event::ProgramStopped(n, r) if n == "externalControl" && r.contains("keepalive"))
    ), "{events:?}");
}

#[test]
fn external_control_speedj_idle_and_mode_stopped() {
    let h = sim();
    let mut peer = Peer::start(&h);
    let qd = [0.0, 0.0, 0.0, 0.0, 0.0, 0.3];
    peer.keepalive_until(MODE_SPEEDJ, qd, Duration::from_secs(2), || {
        (h.shared.latest().target_qd[5] - 0.3).abs() < 1e-9
    });
    // IDLE: the speed thread ends with stopj(4): 0.3 rad/s → 0 in 75 ms, no faster.
    let t_idle = h.shared.latest().time_ns;
    peer.keepalive_until(MODE_IDLE, [0.0; 6], Duration::from_secs(2), || {
        h.shared.ctrl().arm().target_at_rest()
    });
    let braked_s = (h.shared.latest().time_ns - t_idle) as f64 * 1e-9;
    assert!(braked_s >= 0.07, "braked in {braked_s} s");
    assert_eq!(
        h.shared.ctrl().runtime_state(),
        runtime_state::PLAYING,
        "idle keeps the program"
    );
    // MODE_STOPPED: the program ends.
    peer.reverse(0, [0.0; 6], MODE_STOPPED);
    wait_until("the program to end", Duration::from_secs(2), || {
        h.shared.ctrl().runtime_state() == runtime_state::STOPPED
    });
    assert!(closed(&mut peer.reverse));
}

#[test]
fn external_control_forwards_a_joint_trajectory_and_reports_success() {
    let h = sim();
    let mut peer = Peer::start(&h);
    let zero = [0.0; 6];
    let mut a = START;
    a[0] += 0.3;
    let mut b = a;
    b[1] -= 0.2;
    b[5] += 0.4;
    let mut c = b;
    c[2] -= 0.1;
    // movej (v 1 rad/s, a 2 rad/s²), a cubic spline through b with a velocity, a quintic spline to rest at c.
    peer.trajectory_control(200, TRAJ_RECEIVE, 3);
    peer.point(a, zero, [1.0, 2.0, 0.0, 0.0, 0.0, 0.0], 0.0, 0, POINT_MOVEJ);
    peer.point(
        b,
        [0.0, -0.1, 0.0, 0.0, 0.0, 0.2],
        zero,
        1.0,
        SPLINE_CUBIC,
        POINT_SPLINE,
    );
    peer.point(c, zero, zero, 1.0, SPLINE_QUINTIC, POINT_SPLINE);
    // The driver keeps the reverse socket alive with NOOP messages while the trajectory runs.
    let mut traj = peer.trajectory.try_clone().unwrap();
    traj.set_read_timeout(Some(Duration::from_millis(1)))
        .unwrap();
    let mut result = None;
    let mut buf = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(6);
    while result.is_none() {
        assert!(Instant::now() < deadline, "no trajectory result");
        peer.trajectory_control(200, TRAJ_NOOP, 0);
        let mut b4 = [0u8; 4];
        if let Ok(n) = traj.read(&mut b4) {
            buf.extend_from_slice(&b4[..n]);
        }
        if buf.len() >= 4 {
            result = Some(i32::from_be_bytes([buf[0], buf[1], buf[2], buf[3]]));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    assert_eq!(result, Some(0), "TRAJECTORY_RESULT_SUCCESS");
    let s = h.shared.latest();
    for (j, want) in c.iter().enumerate() {
        assert!(
            (s.target_q[j] - want).abs() < 1e-9,
            "joint {j} ends at the last point"
        );
        assert!((s.actual_q[j] - want).abs() < 1e-3);
    }
    // Cancel: a long movej, canceled half way, reports CANCELED and stops short.
    let mut far = c;
    far[0] -= 1.0;
    peer.trajectory_control(200, TRAJ_RECEIVE, 1);
    peer.point(
        far,
        zero,
        [0.5, 1.0, 0.0, 0.0, 0.0, 0.0],
        0.0,
        0,
        POINT_MOVEJ,
    );
    let t0 = Instant::now();
    peer.keepalive_until(MODE_FORWARD, zero, Duration::from_secs(2), || {
        t0.elapsed() > Duration::from_millis(600)
    });
    peer.trajectory_control(200, TRAJ_CANCEL, 0);
    traj.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    assert_eq!(Peer::read_int(&mut traj), 1, "TRAJECTORY_RESULT_CANCELED");
    peer.keepalive_until(MODE_FORWARD, zero, Duration::from_secs(2), || {
        h.shared.ctrl().arm().target_at_rest()
    });
    let q0 = h.shared.latest().target_q[0];
    assert!(
        q0 < c[0] - 0.05 && q0 > far[0] + 0.05,
        "stopped on the way: {q0}"
    );
    // Failure: two points announced, one sent; the second never arrives within 0.5 s.
    let mut back = h.shared.latest().target_q;
    back[0] += 0.05;
    peer.trajectory_control(200, TRAJ_RECEIVE, 2);
    peer.point(
        back,
        zero,
        [1.0, 2.0, 0.0, 0.0, 0.0, 0.0],
        0.0,
        0,
        POINT_MOVEJ,
    );
    let t0 = Instant::now();
    peer.keepalive_until(MODE_FORWARD, zero, Duration::from_secs(3), || {
        t0.elapsed() > Duration::from_millis(1500)
    });
    assert_eq!(Peer::read_int(&mut traj), 2, "TRAJECTORY_RESULT_FAILURE");
    assert_eq!(h.shared.ctrl().runtime_state(), runtime_state::PLAYING);
}

#[test]
fn external_control_script_commands_and_a_program_for_another_host() {
    let h = sim();
    let mut peer = Peer::start(&h);
    // endToolContact without a contact answers UNTIL_TOOL_CONTACT_RESULT_CANCELED on the script command socket.
    let mut cmd = vec![0i32; 28];
    cmd[0] = END_TOOL_CONTACT;
    Peer::ints(&mut peer.command, &cmd);
    let mut cmd = vec![0i32; 28];
    cmd[0] = 1; // setPayload: accepted, logged as not simulated
    cmd[1] = 1_500_000;
    Peer::ints(&mut peer.command, &cmd);
    let mut answer = None;
    let mut c = peer.command.try_clone().unwrap();
    c.set_read_timeout(Some(Duration::from_millis(5))).unwrap();
    let deadline = Instant::now() + Duration::from_secs(2);
    let mut b = [0u8; 4];
    while answer.is_none() {
        assert!(Instant::now() < deadline, "no tool contact answer");
        peer.reverse(200, [0.0; 6], MODE_IDLE);
        if c.read_exact(&mut b).is_ok() {
            answer = Some(i32::from_be_bytes(b));
        }
    }
    assert_eq!(answer, Some(1));
    // A program that would connect off this machine is refused before any connection attempt.
    let text = program("192.0.2.10", 50001, 50003, 50004);
    let mut s = TcpStream::connect(h.addrs.script[0]).unwrap();
    s.write_all(text.as_bytes()).unwrap();
    drop(s);
    wait_until("the refusal", Duration::from_secs(2), || {
        h.shared.ctrl().take_events().iter().any(|e| {
            matches!(e, Event::RuntimeError(n, m) if n == "externalControl" && m.contains("refusing to connect to 192.0.2.10"))
        })
    });
    assert_eq!(h.shared.ctrl().runtime_state(), runtime_state::STOPPED);
    assert!(
        closed(&mut peer.reverse),
        "the first program ended when it was replaced"
    );
}
