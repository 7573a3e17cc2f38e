//! The simulated NatNet stream decodes with `drivers::natnet`'s parser to the scene's poses: unicast on loopback
//! (CONNECT → SERVERINFO, REQUEST_MODELDEF → MODELDEF, frames), NatNet 3.0 and 4.1, Z-up and Motive's Y-up, and a
//! multicast stream inside a private network namespace (skipped with a message when not root).

use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::time::{Duration, Instant};

use drivers::natnet::{self, DataDescription, Message, Version};
use glam::DVec3;
use sim_backend::standin::arm::ArmConfig;
use sim_backend::standin::clock::Pacing;
use sim_backend::standin::controller::ControllerConfig;
use sim_backend::standin::mocap::MocapConfig;
use sim_backend::standin::server::{self, SimConfig, SimHandle};
use sim_backend::standin::worldmodel::SceneModel;
use sim_backend::world::Scene;

fn scene() -> Scene {
    Scene::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/scenes/moving_obstacle.toml"
    )))
    .unwrap()
}

fn sim(mocap: MocapConfig) -> SimHandle {
    let h = server::start_with_model(
        SimConfig {
            dashboard_port: 0,
            rtde_port: 0,
            script_ports: [0, 0, 0],
            pacing: Pacing::Manual,
            controller: ControllerConfig {
                arm: ArmConfig::ideal(),
                ..Default::default()
            },
            mocap: Some(MocapConfig {
                command_port: 0,
                ..mocap
            }),
            ..SimConfig::default()
        },
        Box::new(SceneModel::new(scene()).unwrap()),
    )
    .unwrap();
    h.shared.step(1);
    h
}

fn recv(sock: &UdpSocket, want: u16, version: Version) -> Message {
    let mut buf = vec![0u8; natnet::MAX_PACKET];
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline {
        let Ok((n, _)) = sock.recv_from(&mut buf) else {
            continue;
        };
        if natnet::peek_message_id(&buf[..n]) == Some(want) {
            return natnet::decode(&buf[..n], version).expect("decodes");
        }
    }
    panic!("no message {want} within 5 s");
}

fn connect(server: SocketAddr, version: Version) -> UdpSocket {
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut out = Vec::new();
    natnet::encode_connect("standin-test", version, &mut out);
    sock.send_to(&out, server).unwrap();
    sock
}

fn check_stream(version: Version, y_up: bool) {
    let h = sim(MocapConfig {
        version,
        y_up,
        position_noise_m: 0.0,
        rotation_noise_rad: 0.0,
        latency_s: 0.0,
        ..MocapConfig::default()
    });
    let server = h.addrs.natnet.unwrap();
    let sock = connect(server, version);
    match recv(&sock, natnet::msg::SERVERINFO, version) {
        Message::ServerInfo(info) => {
            assert_eq!(info.app_name, "urcem-sim");
            assert_eq!(info.natnet_version, version);
        }
        m => panic!("{m:?}"),
    }
    let mut out = Vec::new();
    natnet::encode_request_model_def(&mut out);
    sock.send_to(&out, server).unwrap();
    match recv(&sock, natnet::msg::MODELDEF, version) {
        Message::ModelDef(defs) => {
            let names: Vec<_> = defs
                .iter()
                .filter_map(|d| match d {
                    DataDescription::RigidBody(r) => Some((r.id, r.name.clone())),
                    _ => None,
                })
                .collect();
            assert_eq!(names, vec![(1, "obstacle".to_string())]);
        }
        m => panic!("{m:?}"),
    }
    let Message::FrameOfData(f) = recv(&sock, natnet::msg::FRAMEOFDATA, version) else {
        panic!()
    };
    assert_eq!(f.rigid_bodies.len(), 1);
    let rb = &f.rigid_bodies[0];
    assert_eq!(rb.id, 1);
    assert!(rb.tracking_valid());
    // The intruder's scene pose: (0.4, -0.586, 0.339) at t = 0.
    let p = DVec3::new(
        rb.position[0] as f64,
        rb.position[1] as f64,
        rb.position[2] as f64,
    );
    let want = if y_up {
        DVec3::new(0.4, 0.339, 0.586)
    } else {
        DVec3::new(0.4, -0.586, 0.339)
    };
    assert!((p - want).length() < 1e-6, "{p:?} vs {want:?}");
    let q = rb.orientation;
    assert!(
        (q[3].abs()
            - if y_up {
                std::f32::consts::FRAC_1_SQRT_2
            } else {
                1.0
            })
        .abs()
            < 1e-6,
        "{q:?}"
    );
    // Frames keep coming and the scripted motion shows up in them (sphere moves in between 5 s and 7 s).
    h.shared.step(3000); // t = 6 s
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut moved = false;
    while Instant::now() < deadline && !moved {
        let Message::FrameOfData(f) = recv(&sock, natnet::msg::FRAMEOFDATA, version) else {
            panic!()
        };
        moved = (f.rigid_bodies[0].position[0] - 0.2).abs() < 1e-3;
    }
    assert!(
        moved,
        "frames follow the scripted motion (x = 0.2 at t = 6 s)"
    );
}

#[test]
fn natnet_4_1_unicast_decodes_to_scene_poses() {
    check_stream(Version::V4_1, false);
}

#[test]
fn natnet_3_0_unicast_y_up_decodes_to_scene_poses() {
    check_stream(Version::V3_0, true);
}

#[test]
fn noise_and_dropouts_are_applied() {
    let h = sim(MocapConfig {
        position_noise_m: 0.001,
        dropout: 0.3,
        latency_s: 0.0,
        ..MocapConfig::default()
    });
    let sock = connect(h.addrs.natnet.unwrap(), Version::V4_1);
    let (mut invalid, mut off) = (0, 0);
    for _ in 0..60 {
        let Message::FrameOfData(f) = recv(&sock, natnet::msg::FRAMEOFDATA, Version::V4_1) else {
            panic!()
        };
        let rb = &f.rigid_bodies[0];
        if !rb.tracking_valid() {
            invalid += 1;
        } else if (rb.position[0] - 0.4).abs() > 1e-5 {
            off += 1;
        }
    }
    assert!(invalid > 3 && invalid < 40, "dropouts: {invalid} of 60");
    assert!(off > 10, "noisy positions: {off}");
}

/// Multicast only inside a network namespace this test creates (never on the host's interfaces).
#[test]
fn natnet_multicast_inside_a_private_network_namespace() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!(
            "SKIP natnet_multicast_inside_a_private_network_namespace: needs root for `ip netns`"
        );
        return;
    }
    let ns = format!("urcem-sim-mc-{}", std::process::id());
    let ip = |args: &[&str]| {
        std::process::Command::new("ip")
            .args(args)
            .status()
            .map(|s| s.success())
            .unwrap_or(false)
    };
    if !ip(&["netns", "add", &ns]) {
        eprintln!(
            "SKIP natnet_multicast_inside_a_private_network_namespace: `ip netns add` failed"
        );
        return;
    }
    struct Cleanup(String);
    impl Drop for Cleanup {
        fn drop(&mut self) {
            let _ = std::process::Command::new("ip")
                .args(["netns", "del", &self.0])
                .status();
        }
    }
    let _cleanup = Cleanup(ns.clone());
    assert!(ip(&["-n", &ns, "link", "set", "lo", "up"]));
    assert!(ip(&["-n", &ns, "link", "set", "lo", "multicast", "on"]));
    assert!(ip(&["-n", &ns, "route", "add", "239.0.0.0/8", "dev", "lo"]));
    // A receiver in the namespace: python joins the group and prints the first frame's first body.
    let py = format!(
        "import socket,struct\ns=socket.socket(socket.AF_INET,socket.SOCK_DGRAM)\ns.setsockopt(socket.SOL_SOCKET,socket.SO_REUSEADDR,1)\ns.bind(('',1511))\nmreq=struct.pack('4s4s',socket.inet_aton('239.255.42.99'),socket.inet_aton('127.0.0.1'))\ns.setsockopt(socket.IPPROTO_IP,socket.IP_ADD_MEMBERSHIP,mreq)\nprint('ready',flush=True)\ns.settimeout(10)\nd,_=s.recvfrom(65535)\nopen('{out}','wb').write(d)\n",
        out = std::env::temp_dir().join(format!("{ns}.bin")).display()
    );
    let mut recv = std::process::Command::new("ip")
        .args(["netns", "exec", &ns, "python3", "-c", &py])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("python3 receiver");
    // Start the sender once the receiver has joined the group.
    let mut ready = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(recv.stdout.take().unwrap()),
        &mut ready,
    )
    .expect("receiver stdout");
    assert_eq!(ready.trim(), "ready", "the receiver did not join the group");
    let sim_bin = env!("CARGO_BIN_EXE_urcem-sim");
    let mut sim = std::process::Command::new("ip")
        .args([
            "netns",
            "exec",
            &ns,
            sim_bin,
            "--natnet-multicast-if",
            "127.0.0.1",
            "--natnet-noise",
            "0",
        ])
        .args(["--natnet-rot-noise", "0", "--scene"])
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/scenes/moving_obstacle.toml"
        ))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("urcem-sim");
    let status = recv.wait().expect("receiver");
    let _ = sim.kill();
    let _ = sim.wait();
    assert!(
        status.success(),
        "no multicast frame received in the namespace"
    );
    let path = std::env::temp_dir().join(format!("{ns}.bin"));
    let bytes = std::fs::read(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    let Message::FrameOfData(f) = natnet::decode(&bytes, Version::V4_1).expect("decodes") else {
        panic!("not a frame")
    };
    let p = f.rigid_bodies[0].position;
    assert!(
        (p[0] - 0.4).abs() < 1e-5 && (p[1] + 0.586).abs() < 1e-5,
        "{p:?}"
    );
}
