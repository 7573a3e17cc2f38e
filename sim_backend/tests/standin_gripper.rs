//! urcem-sim's Robotiq gripper socket: the URCap's protocol on a real TCP socket (activation, SET/GET of every
//! variable, motion timing on simulated time, object detection and the grasp of a part in the pick_place scene, bad
//! input), and `drivers::robotiq`'s client against it.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::time::Duration;

use drivers::robotiq::protocol::{Obj, Var, fault, status};
use drivers::robotiq::{RobotiqClient, RobotiqError};
use glam::{DQuat, DVec3};
use shm_types::{Frame, NO_BODY, TruthBodyKind};
use sim_backend::standin::arm::ArmConfig;
use sim_backend::standin::clock::Pacing;
use sim_backend::standin::controller::ControllerConfig;
use sim_backend::standin::gripper::{self, GripperSim, pos_of};
use sim_backend::standin::server::{self, SimConfig, SimHandle};
use sim_backend::standin::sim::Shared;
use sim_backend::standin::worldmodel::SceneModel;
use sim_backend::world::{Scene, WorldModel, reach};
use test_support::{repo, wait_for, wait_until};

fn cfg(pacing: Pacing) -> SimConfig {
    SimConfig {
        dashboard_port: 0,
        rtde_port: 0,
        script_ports: [0, 0, 0],
        pacing,
        controller: ControllerConfig {
            arm: ArmConfig {
                start_running: true,
                ..ArmConfig::ideal()
            },
            ..Default::default()
        },
        ..SimConfig::default()
    }
}

/// A stand-in with a gripper and its socket on a free loopback port.
fn with_gripper(mut h: SimHandle, g: GripperSim) -> (SimHandle, SocketAddr) {
    h.shared.ctrl().install_gripper(g);
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    let shared = h.shared.clone();
    h.attach(std::thread::spawn(move || gripper::serve(l, shared)));
    (h, addr)
}

fn manual() -> (SimHandle, SocketAddr) {
    with_gripper(
        server::start(cfg(Pacing::Manual)).unwrap(),
        GripperSim::default(),
    )
}

/// A raw connection: send lines, read replies exactly as they come.
struct Raw {
    s: TcpStream,
    buf: Vec<u8>,
}

impl Raw {
    fn connect(addr: SocketAddr) -> Raw {
        let s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        Raw { s, buf: Vec::new() }
    }

    /// Sends `line` (a newline appended) and returns the reply: `n` bytes, or up to a newline.
    fn ask(&mut self, line: &str) -> String {
        self.s.write_all(format!("{line}\n").as_bytes()).unwrap();
        self.reply()
    }

    fn reply(&mut self) -> String {
        wait_for(
            "a reply from the gripper socket",
            Duration::from_secs(5),
            || {
                if self.buf.starts_with(b"ack") {
                    self.buf.drain(..3);
                    return Some("ack".to_string());
                }
                if let Some(i) = self.buf.iter().position(|b| *b == b'\n') {
                    let l: Vec<u8> = self.buf.drain(..=i).collect();
                    return Some(String::from_utf8(l).unwrap());
                }
                let mut chunk = [0u8; 4096];
                if let Ok(n) = self.s.read(&mut chunk) {
                    self.buf.extend_from_slice(&chunk[..n]);
                }
                None
            },
        )
    }
}

fn step_until(shared: &Shared, max: usize, mut done: impl FnMut() -> bool) -> usize {
    for n in 0..max {
        if done() {
            return n;
        }
        shared.step(1);
    }
    panic!("not done within {max} controller cycles");
}

#[test]
fn activation_goes_from_sta_0_through_1_to_3_and_ack_has_no_newline() {
    let (h, addr) = manual();
    let mut r = Raw::connect(addr);
    assert_eq!(r.ask("GET STA"), "STA 0\n");
    assert_eq!(r.ask("GET ACT"), "ACT 0\n");
    r.s.write_all(b"SET ACT 1\n").unwrap();
    // exactly three bytes, then the next reply
    r.s.write_all(b"GET STA\n").unwrap();
    let mut got = Vec::new();
    wait_until("two replies", Duration::from_secs(5), || {
        let mut c = [0u8; 64];
        if let Ok(n) = r.s.read(&mut c) {
            got.extend_from_slice(&c[..n]);
        }
        got.len() >= "ackSTA 1\n".len()
    });
    assert_eq!(String::from_utf8_lossy(&got), "ackSTA 1\n");
    let n = step_until(&h.shared, 1000, || r.ask("GET STA") == "STA 3\n");
    // 0.5 s of simulated time at 500 Hz
    assert!((249..=251).contains(&n), "{n} cycles");
    assert_eq!(r.ask("GET POS"), "POS 0\n", "activated open");
    assert_eq!(r.ask("GET FLT"), "FLT 0\n");
    assert_eq!(r.ask("SET ACT 0"), "ack");
    assert_eq!(r.ask("GET STA"), "STA 0\n");
}

#[test]
fn every_variable_is_set_and_read_back_and_read_only_ones_refuse_a_set() {
    let (h, addr) = manual();
    let mut r = Raw::connect(addr);
    for (v, x) in [
        ("FOR", 77),
        ("SPE", 12),
        ("MOD", 1),
        ("ARD", 1),
        ("GTO", 0),
        ("ATR", 0),
    ] {
        assert_eq!(r.ask(&format!("SET {v} {x}")), "ack", "{v}");
        assert_eq!(r.ask(&format!("GET {v}")), format!("{v} {x}\n"));
    }
    assert_eq!(r.ask("SET ADR 0"), "ack", "ADR is ARD");
    assert_eq!(r.ask("GET ARD"), "ARD 0\n");
    for v in ["STA", "PRE", "OBJ", "FLT"] {
        assert_eq!(r.ask(&format!("SET {v} 1")), "?\n", "{v} is read-only");
    }
    // SET POS is the request, GET POS the fingers: they only move after GTO on an active gripper
    assert_eq!(r.ask("SET POS 200"), "ack");
    assert_eq!(r.ask("GET POS"), "POS 0\n");
    assert_eq!(r.ask("GET PRE"), "PRE 0\n");
    assert_eq!(r.ask("SET GTO 1"), "ack");
    assert_eq!(r.ask("GET FLT"), format!("FLT {}\n", fault::ACTIVATION_BIT));
    assert_eq!(r.ask("SET ACT 1"), "ack");
    h.shared.step(260);
    assert_eq!(r.ask("SET POS 200 SPE 255 FOR 10 GTO 1"), "ack");
    assert_eq!(r.ask("GET PRE"), "PRE 200\n");
    assert_eq!(r.ask("GET OBJ"), "OBJ 0\n");
    h.shared.step(500);
    assert_eq!(r.ask("GET POS"), "POS 200\n");
    assert_eq!(r.ask("GET OBJ"), "OBJ 3\n");
    assert_eq!(r.ask("GET FOR"), "FOR 10\n");
    assert_eq!(r.ask("GET ACT"), "ACT 1\n");
    assert_eq!(r.ask("GET GTO"), "GTO 1\n");
}

#[test]
fn a_full_stroke_takes_the_time_spe_maps_to_on_simulated_time() {
    let (h, addr) = manual();
    let mut r = Raw::connect(addr);
    r.ask("SET ACT 1");
    h.shared.step(260);
    for (spe, seconds) in [
        (255u8, 0.050 / 0.150),
        (0, 0.050 / 0.020),
        (128, 0.050 / (0.02 + 0.13 * 128.0 / 255.0)),
    ] {
        let (from, to) = if r.ask("GET POS") == "POS 0\n" {
            (0, 255)
        } else {
            (255, 0)
        };
        assert_eq!(r.ask(&format!("SET POS {to} SPE {spe} GTO 1")), "ack");
        let n = step_until(&h.shared, 5000, || r.ask("GET OBJ") == "OBJ 3\n");
        assert_eq!(r.ask("GET POS"), format!("POS {to}\n"), "from {from}");
        let t = n as f64 * 0.002;
        assert!(
            (t - seconds).abs() <= 0.004,
            "SPE {spe}: {t:.3} s, expected {seconds:.3} s"
        );
        eprintln!("SPE {spe}: a full stroke in {t:.3} s of simulated time");
    }
}

#[test]
fn junk_unknown_variables_huge_lines_and_floods_get_question_marks_and_the_connection_survives() {
    let (h, addr) = manual();
    let mut r = Raw::connect(addr);
    for junk in [
        "FOO",
        "GET XYZ",
        "GET",
        "SET",
        "SET POS",
        "SET POS 256",
        "SET POS -3",
        "SET POS abc",
        "get pos",
        "\u{7f}\u{1}",
    ] {
        assert_eq!(r.ask(junk), "?\n", "{junk:?}");
    }
    // an empty line is not answered: the next reply is the GET's
    assert_eq!(r.ask("\nGET STA"), "STA 0\n");
    // a line of 1 MB: one `?` when it ends, nothing buffered in between
    let huge = vec![b'A'; 1 << 20];
    r.s.write_all(&huge).unwrap();
    assert_eq!(r.ask(""), "?\n");
    assert_eq!(r.ask("GET STA"), "STA 0\n");
    // a flood of 5000 lines in one go: 5000 answers, in order
    let flood = "FOO\n".repeat(2500) + &"GET ACT\n".repeat(2500);
    r.s.write_all(flood.as_bytes()).unwrap();
    for i in 0..5000 {
        let want = if i < 2500 { "?\n" } else { "ACT 0\n" };
        assert_eq!(r.reply(), want, "reply {i}");
    }
    assert_eq!(r.ask("GET STA"), "STA 0\n");
    drop(h);
}

#[test]
fn more_than_max_connections_are_closed_and_the_first_ones_keep_working() {
    let (_h, addr) = manual();
    let mut open: Vec<Raw> = (0..gripper::MAX_CONNECTIONS)
        .map(|_| Raw::connect(addr))
        .collect();
    for r in &mut open {
        assert_eq!(r.ask("GET STA"), "STA 0\n");
    }
    let mut extra = TcpStream::connect(addr).unwrap();
    extra
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let _ = extra.write_all(b"GET STA\n");
    wait_until(
        "the extra connection closed",
        Duration::from_secs(5),
        || {
            let mut c = [0u8; 16];
            match extra.read(&mut c) {
                Ok(0) => true,
                Ok(_) => panic!("the connection beyond the limit was answered"),
                Err(e) => e.kind() == std::io::ErrorKind::ConnectionReset,
            }
        },
    );
    assert_eq!(open[0].ask("GET STA"), "STA 0\n");
}

fn pick_place() -> Scene {
    Scene::load(&repo().join("config/scenes/pick_place.toml")).unwrap()
}

const DOWN: DQuat = DQuat::from_xyzw(1.0, 0.0, 0.0, 0.0);

fn ik(scene: &Scene, seed: &[f64; 6], p: DVec3) -> [f64; 6] {
    let world = WorldModel::new(scene);
    let lim = scene.robot.position_limits();
    let q_min: [f64; 6] = std::array::from_fn(|j| lim[j][0]);
    let q_max: [f64; 6] = std::array::from_fn(|j| lim[j][1]);
    reach::reach_pose(&world, &q_min, &q_max, seed, p, DOWN)
        .unwrap_or_else(|e| panic!("{p:?}: {e}"))
        .q
}

#[test]
fn closing_on_a_part_at_its_grasp_pose_grips_it_it_moves_with_the_tcp_and_lands_in_tray_b_when_opened()
 {
    let scene = pick_place();
    let g = GripperSim::for_scene(&scene);
    let model = SceneModel::new(scene.clone()).unwrap();
    let (h, addr) = with_gripper(
        server::start_with_model(cfg(Pacing::Manual), Box::new(model)).unwrap(),
        g,
    );
    let start: [f64; 6] = scene.start_q.clone().try_into().unwrap();
    let grasp = DVec3::new(-0.28, -0.45, -0.041);
    let q_grasp = ik(&scene, &start, grasp);
    let q_lift = ik(&scene, &q_grasp, grasp + DVec3::new(0.0, 0.0, 0.141));
    let place = DVec3::new(0.22, -0.45, -0.041);
    let q_place = ik(&scene, &q_lift, place);
    let mut r = Raw::connect(addr);
    r.ask("SET ACT 1");
    h.shared.step(260);

    // closing in the air: no object, all the way
    h.shared.ctrl().teleport(q_lift);
    r.ask("SET POS 255 SPE 255 GTO 1");
    step_until(&h.shared, 1000, || r.ask("GET OBJ") == "OBJ 3\n");
    assert_eq!(r.ask("GET POS"), "POS 255\n");
    r.ask("SET POS 0 GTO 1");
    step_until(&h.shared, 1000, || r.ask("GET OBJ") == "OBJ 3\n");

    // at the grasp pose: the fingers stop at the part's 30 mm, OBJ 2, the part held in the truth
    h.shared.ctrl().teleport(q_grasp);
    h.shared.step(1);
    r.ask("SET POS 255 SPE 255 GTO 1");
    let n = step_until(&h.shared, 1000, || r.ask("GET OBJ") != "OBJ 0\n");
    assert_eq!(r.ask("GET OBJ"), "OBJ 2\n");
    assert_eq!(r.ask("GET POS"), format!("POS {}\n", pos_of(0.030)));
    eprintln!(
        "closed on part_0 in {:.3} s of simulated time",
        n as f64 * 0.002
    );
    let snap = h.shared.latest();
    let t = snap.gripper.as_ref().unwrap();
    assert_eq!(t.held, Some(0));
    assert!((t.opening_m - 0.030).abs() < 1e-9);
    let f = sim_backend::standin::truthpub::frame(&snap);
    f.validate().unwrap();
    assert_eq!(f.gripper_present, 1);
    assert_eq!(f.gripper_obj, Obj::ObjectClosing as u32);
    let held = f.held_body;
    assert!(held != NO_BODY);
    let b = f.bodies()[held as usize];
    assert_eq!(b.kind, TruthBodyKind::Part as u32);
    assert_eq!(b.name_str(), "part_0");
    let z0 = b.pos[2];

    // lifted: the part moves with the TCP
    h.shared.ctrl().teleport(q_lift);
    h.shared.step(1);
    let f = sim_backend::standin::truthpub::frame(&h.shared.latest());
    let b = f.bodies()[held as usize];
    assert!(
        (b.pos[2] - z0 - 0.141).abs() < 1e-3,
        "part at z {} after a 141 mm lift from {z0}",
        b.pos[2]
    );

    // placed in tray B and opened: released where it is, standing on tray B's floor
    h.shared.ctrl().teleport(q_place);
    h.shared.step(1);
    r.ask("SET POS 0 GTO 1");
    step_until(&h.shared, 1000, || r.ask("GET OBJ") == "OBJ 3\n");
    h.shared.step(1);
    let f = sim_backend::standin::truthpub::frame(&h.shared.latest());
    assert_eq!(f.held_body, NO_BODY);
    let b = f.bodies()[held as usize];
    let want = [0.22, -0.45, -0.076];
    for k in 0..3 {
        assert!(
            (b.pos[k] - want[k]).abs() < 2e-3,
            "part_0 at {:?}, expected {want:?}",
            b.pos
        );
    }
    // and stays there when the arm leaves
    h.shared.ctrl().teleport(q_lift);
    h.shared.step(5);
    let f = sim_backend::standin::truthpub::frame(&h.shared.latest());
    assert!((f.bodies()[held as usize].pos[2] - want[2]).abs() < 2e-3);
}

#[test]
fn the_client_activates_moves_and_waits_against_the_sim_in_real_time() {
    let (_h, addr) = with_gripper(
        server::start(cfg(Pacing::Realtime { speed: 1.0 })).unwrap(),
        GripperSim::default(),
    );
    let mut g = RobotiqClient::connect(addr, Duration::from_secs(2)).unwrap();
    assert!(matches!(
        g.move_to(255, 255, 0),
        Err(RobotiqError::NotActive { sta: 0, .. })
    ));
    g.activate(Duration::from_secs(5)).unwrap();
    assert_eq!(g.get(Var::Sta).unwrap(), status::ACTIVE);
    g.move_to(255, 255, 128).unwrap();
    let end = g.wait_motion(Duration::from_secs(5)).unwrap();
    assert_eq!((end.pos, end.obj), (255, Obj::AtPosition));
    eprintln!("client: closed in {:.3} s wall", end.waited.as_secs_f64());
    g.move_to(100, 0, 0).unwrap();
    let e = g.wait_motion(Duration::from_millis(50)).unwrap_err();
    assert!(matches!(e, RobotiqError::Deadline { .. }), "{e}");
    assert!(
        e.to_string().contains("did not end its motion within"),
        "{e}"
    );
    let end = g.wait_motion(Duration::from_secs(5)).unwrap();
    assert_eq!((end.pos, end.obj), (100, Obj::AtPosition));
    let s = g.state().unwrap();
    assert_eq!((s.sta, s.pos, s.pre, s.flt), (3, 100, 100, 0));
}

#[test]
fn client_errors_name_the_address_and_what_went_wrong() {
    // nothing listening
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let dead = l.local_addr().unwrap();
    drop(l);
    let e = RobotiqClient::connect(dead, Duration::from_secs(1)).unwrap_err();
    assert!(e.to_string().contains(&dead.to_string()), "{e}");
    // a server that answers nothing, and one that answers `?` to everything
    let silent = TcpListener::bind("127.0.0.1:0").unwrap();
    let refusing = TcpListener::bind("127.0.0.1:0").unwrap();
    let (sa, ra) = (silent.local_addr().unwrap(), refusing.local_addr().unwrap());
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let st = stop.clone();
    let t = std::thread::spawn(move || {
        let (_keep, _) = silent.accept().unwrap();
        let (mut c, _) = refusing.accept().unwrap();
        c.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        while !st.load(std::sync::atomic::Ordering::Relaxed) {
            let mut b = [0u8; 64];
            if let Ok(n) = c.read(&mut b)
                && n > 0
            {
                let _ = c.write_all(b"?\n");
            }
        }
    });
    let mut g = RobotiqClient::connect(sa, Duration::from_millis(200)).unwrap();
    let e = g.get(Var::Pos).unwrap_err();
    assert!(matches!(e, RobotiqError::Timeout { .. }), "{e}");
    assert!(
        e.to_string().contains("GET POS") && e.to_string().contains(&sa.to_string()),
        "{e}"
    );
    let mut g = RobotiqClient::connect(ra, Duration::from_secs(2)).unwrap();
    let e = g.set(&[(Var::Act, 1)]).unwrap_err();
    assert!(matches!(e, RobotiqError::NotAcked { .. }), "{e}");
    assert!(
        e.to_string().contains("SET ACT 1") && e.to_string().contains("`?`"),
        "{e}"
    );
    let e = g.get(Var::Sta).unwrap_err();
    assert!(e.to_string().contains("answered `?` to `GET STA`"), "{e}");
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    t.join().unwrap();
}
