//! Protective stop on collision with the scene (the arm moving into an obstacle, and an obstacle scripted into the
//! arm), then recovery through the dashboard: unlock is refused before 5 s, accepted after, and the arm can back
//! out without stopping again. Manual pacing: simulated time only.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::time::Duration;

use sim_backend::standin::arm::{ArmConfig, MotionCommand, StopCause, runtime_state, safety_mode};
use sim_backend::standin::clock::Pacing;
use sim_backend::standin::controller::{ControllerConfig, Event};
use sim_backend::standin::model::{ArmModel, DhUr5e};
use sim_backend::standin::server::{self, SimConfig, SimHandle};
use sim_backend::standin::worldmodel::SceneModel;
use sim_backend::world::Scene;

use test_support::repo;

const START: [f64; 6] = [1.5, -1.8, 1.75, -1.25, -1.6, 0.0];

/// The moving-obstacle scene with the intruder's motion replaced by `motion` (TOML waypoints) and its start
/// position by `start`.
fn scene(start: [f64; 3], motion: &str) -> Scene {
    let path = repo().join("config/scenes/moving_obstacle.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let a = text.find("[obstacles.motion]").unwrap();
    let b = text.find("[[goals]]").unwrap();
    let mut t = format!(
        "{}[obstacles.motion]\nrepeat = false\nwaypoints = [{motion}]\n\n{}",
        &text[..a],
        &text[b..]
    );
    t = t.replace(
        "position = [0.4, -0.586, 0.339]   # start, clear of the arm",
        &format!("position = [{}, {}, {}]", start[0], start[1], start[2]),
    );
    Scene::from_toml_str(&t, &path).unwrap_or_else(|e| panic!("{e}"))
}

fn sim(scene: Scene) -> SimHandle {
    server::start_with_model(
        SimConfig {
            bind: "127.0.0.1".parse().unwrap(),
            dashboard_port: 0,
            rtde_port: 0,
            script_ports: [0, 0, 0],
            pacing: Pacing::Manual,
            mocap: None,
            controller: ControllerConfig {
                arm: ArmConfig {
                    start_running: true,
                    q_init: START,
                    ..ArmConfig::default()
                },
                ..Default::default()
            },
        },
        Box::new(SceneModel::new(scene).unwrap()),
    )
    .unwrap()
}

struct Dash {
    r: BufReader<TcpStream>,
    w: TcpStream,
}

impl Dash {
    fn connect(h: &SimHandle) -> Self {
        let s = TcpStream::connect(h.addrs.dashboard).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut d = Self {
            w: s.try_clone().unwrap(),
            r: BufReader::new(s),
        };
        assert_eq!(d.read(), "Connected: Universal Robots Dashboard Server");
        d
    }
    fn read(&mut self) -> String {
        let mut l = String::new();
        self.r.read_line(&mut l).unwrap();
        l.trim_end().to_string()
    }
    fn cmd(&mut self, c: &str) -> String {
        self.w.write_all(format!("{c}\n").as_bytes()).unwrap();
        self.read()
    }
}

/// Step until a protective stop event (or `max` cycles); returns its cause.
fn run_until_stop(h: &SimHandle, max: usize) -> Option<StopCause> {
    for _ in 0..max {
        h.shared.step(1);
        for e in h.shared.ctrl().take_events() {
            if let Event::ProtectiveStop(c) = e {
                return Some(c);
            }
        }
    }
    None
}

#[test]
fn arm_driving_into_an_obstacle_stops_and_recovers_through_the_dashboard() {
    // A sphere on the TCP's path when joint 0 turns by +0.5 rad.
    let mut q = START;
    q[0] += 0.5;
    let p = DhUr5e::default().tcp_pose(&q).pos;
    let h = sim(scene(
        [p.x, p.y, p.z],
        &format!("{{ t = 0.0, position = [{}, {}, {}] }}", p.x, p.y, p.z),
    ));
    h.shared.step(1);
    let clear = h.shared.latest().clearance.clone().unwrap();
    assert!(clear.distance > 0.0, "start is collision-free: {clear:?}");
    assert!(h.shared.ctrl().one_liner(MotionCommand::SpeedJ {
        qd: [0.3, 0.0, 0.0, 0.0, 0.0, 0.0],
        a: 2.0,
        t: 0.0
    }));
    let cause = run_until_stop(&h, 1000).expect("protective stop");
    match &cause {
        StopCause::Collision { pair, distance } => {
            assert!(pair.contains("intruder"), "{pair}");
            assert!(*distance < 0.0);
        }
        other => panic!("expected a collision, got {other:?}"),
    }
    let q_stop = h.shared.ctrl().arm().q_true()[0];
    assert!(
        q_stop < START[0] + 0.5,
        "stopped before the sphere's centre"
    );
    h.shared.step(200);
    assert!(
        h.shared.ctrl().arm().at_rest(),
        "protective stop brakes to rest"
    );
    assert_ne!(
        h.shared.ctrl().runtime_state(),
        runtime_state::PLAYING,
        "the program no longer runs"
    );

    let mut d = Dash::connect(&h);
    assert_eq!(d.cmd("safetystatus"), "Safetystatus: PROTECTIVE_STOP");
    assert!(
        d.cmd("unlock protective stop")
            .starts_with("Cannot unlock protective stop until 5s after occurrence")
    );
    // Motion commands are refused while stopped.
    assert!(!h.shared.ctrl().one_liner(MotionCommand::SpeedJ {
        qd: [-0.3, 0.0, 0.0, 0.0, 0.0, 0.0],
        a: 2.0,
        t: 0.0
    }));
    h.shared.step(2500); // 5 s of controller time
    assert_eq!(d.cmd("close safety popup"), "closing safety popup");
    assert_eq!(d.cmd("unlock protective stop"), "Protective stop releasing");
    assert_eq!(d.cmd("safetystatus"), "Safetystatus: NORMAL");
    assert_eq!(d.cmd("robotmode"), "Robotmode: RUNNING");
    // Back out: distance grows, no new stop.
    assert!(h.shared.ctrl().one_liner(MotionCommand::SpeedJ {
        qd: [-0.3, 0.0, 0.0, 0.0, 0.0, 0.0],
        a: 2.0,
        t: 0.5
    }));
    assert_eq!(run_until_stop(&h, 500), None);
    assert_eq!(h.shared.ctrl().arm().safety_mode(), safety_mode::NORMAL);
    assert!(h.shared.ctrl().arm().q_true()[0] < q_stop - 0.05);
    assert!(h.shared.latest().clearance.clone().unwrap().distance > 0.0);
}

#[test]
fn obstacle_scripted_into_the_arm_causes_a_protective_stop() {
    let tcp = DhUr5e::default().tcp_pose(&START).pos;
    // From 0.4 m away to the TCP between t = 0.5 s and 1.5 s.
    let motion = format!(
        "{{ t = 0.0, position = [{x}, {y}, {z}] }}, {{ t = 0.5, position = [{x}, {y}, {z}] }}, {{ t = 1.5, position = [{tx}, {ty}, {tz}] }}",
        x = tcp.x + 0.4,
        y = tcp.y,
        z = tcp.z,
        tx = tcp.x,
        ty = tcp.y,
        tz = tcp.z
    );
    let h = sim(scene([tcp.x + 0.4, tcp.y, tcp.z], &motion));
    let cause = run_until_stop(&h, 1000).expect("protective stop when the sphere reaches the arm");
    assert!(
        matches!(cause, StopCause::Collision { ref pair, .. } if pair.contains("intruder")),
        "{cause:?}"
    );
    let t = h.shared.ctrl().now_ns() as f64 * 1e-9;
    assert!(
        t > 0.5 && t < 1.5,
        "stopped while the sphere moved in (t = {t})"
    );
    // The mocap-tracked body follows its script.
    let bodies = h.shared.latest().bodies.clone();
    let b = bodies
        .iter()
        .find(|b| b.name == "obstacle")
        .expect("tracked intruder");
    assert!(b.pose.pos.x < tcp.x + 0.4 && b.pose.pos.x > tcp.x);
}
