//! The script ports run urcem's control program: upload it on 30002, drive it over RTDE input registers exactly as
//! urcem-servo does (mode, qd, a, watchdog counter), read its acknowledgements from the output registers, and see
//! the controller's RTDE watchdog stop it when the counter stops. One-line `speedj` / `stopj` on 30003 move the arm.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use drivers::urscript::{ProgramConfig, RegisterBase, speedj_line};
use sim_backend::standin::arm::{ArmConfig, runtime_state};
use sim_backend::standin::clock::Pacing;
use sim_backend::standin::controller::{ControllerConfig, Event, ack};
use sim_backend::standin::server::{self, SimConfig, SimHandle};
use test_support::wait_until;

fn sim() -> SimHandle {
    server::start(SimConfig {
        dashboard_port: 0,
        rtde_port: 0,
        script_ports: [0, 0, 0],
        pacing: Pacing::Manual,
        controller: ControllerConfig {
            arm: ArmConfig {
                start_running: true,
                ..ArmConfig::ideal()
            },
            ..Default::default()
        },
        ..SimConfig::default()
    })
    .unwrap()
}

fn pkg(t: u8, p: &[u8]) -> Vec<u8> {
    let mut b = ((p.len() + 3) as u16).to_be_bytes().to_vec();
    b.push(t);
    b.extend_from_slice(p);
    b
}

fn recv(s: &mut TcpStream) -> (u8, Vec<u8>) {
    let mut h = [0u8; 3];
    s.read_exact(&mut h).unwrap();
    let mut p = vec![0u8; u16::from_be_bytes([h[0], h[1]]) as usize - 3];
    s.read_exact(&mut p).unwrap();
    (h[2], p)
}

fn rtde_inputs(addr: SocketAddr, names: &str) -> TcpStream {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s.write_all(&pkg(b'V', &[0, 2])).unwrap();
    assert_eq!(recv(&mut s), (b'V', vec![1]));
    s.write_all(&pkg(b'I', names.as_bytes())).unwrap();
    let (t, r) = recv(&mut s);
    assert_eq!(t, b'I');
    assert_eq!(r[0], 1, "{}", String::from_utf8_lossy(&r[1..]));
    s.write_all(&pkg(b'S', &[])).unwrap();
    assert_eq!(recv(&mut s), (b'S', vec![1]));
    s
}

#[test]
fn control_program_upload_follows_registers_and_watchdog_stops_it() {
    let h = sim();
    let cfg = ProgramConfig {
        base: RegisterBase::High,
        ..ProgramConfig::default()
    };
    let regs = cfg.registers();
    let program = cfg.render().unwrap();
    let mut script = TcpStream::connect(h.addrs.script[1]).unwrap();
    script.write_all(program.as_bytes()).unwrap();
    wait_until("the program to start", Duration::from_secs(5), || {
        h.shared.ctrl().runtime_state() == runtime_state::PLAYING
    });
    assert_eq!(h.shared.ctrl().program_name(), Some("urcem_control"));
    assert_eq!(
        h.shared.ctrl().registers().output_int[regs.version as usize],
        1
    );

    let names = regs.input_names().join(",");
    let mut rtde = rtde_inputs(h.addrs.rtde, &names);
    // The order of input_names(): qd[0..6], acceleration, mode, watchdog (see drivers::urscript::RegisterMap).
    let send = |s: &mut TcpStream, qd: [f64; 6], a: f64, mode: i32, counter: i32| {
        let mut p = vec![1u8];
        for v in qd {
            p.extend_from_slice(&v.to_be_bytes());
        }
        p.extend_from_slice(&a.to_be_bytes());
        p.extend_from_slice(&mode.to_be_bytes());
        p.extend_from_slice(&counter.to_be_bytes());
        s.write_all(&pkg(b'U', &p)).unwrap();
    };
    let qd = [0.1, -0.1, 0.0, 0.0, 0.05, 0.0];
    for counter in 1..=100 {
        send(&mut rtde, qd, 2.0, 1, counter);
        wait_until("the input to arrive", Duration::from_secs(5), || {
            h.shared.ctrl().registers().input_int[regs.watchdog as usize] == counter
        });
        h.shared.step(4); // one 8 ms servo period
    }
    {
        let c = h.shared.ctrl();
        assert_eq!(
            c.registers().output_int[regs.mode_ack as usize],
            ack::FOLLOWING
        );
        assert_eq!(c.registers().output_int[regs.watchdog_echo as usize], 100);
        for (j, (got, want)) in c.arm().qd_target().iter().zip(qd).enumerate() {
            assert!((got - want).abs() < 1e-9, "joint {j} follows");
        }
    }
    // The servo dies: no more updates. The program first reports stale, then the 10 Hz watchdog stops it.
    let mut watchdog = false;
    for _ in 0..200 {
        h.shared.step(1);
        watchdog |= h
            .shared
            .ctrl()
            .take_events()
            .iter()
            .any(|e| matches!(e, Event::WatchdogStop { .. }));
    }
    assert!(watchdog, "RTDE watchdog stopped the program");
    assert_eq!(h.shared.ctrl().runtime_state(), runtime_state::STOPPED);
    h.shared.step(200);
    assert!(h.shared.ctrl().arm().at_rest());
}

#[test]
fn one_line_speedj_and_stopj_on_the_real_time_port() {
    let h = sim();
    let mut s = TcpStream::connect(h.addrs.script[2]).unwrap();
    s.write_all(speedj_line(&[0.2, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, 0.0).as_bytes())
        .unwrap();
    wait_until("speedj to run", Duration::from_secs(5), || {
        h.shared.ctrl().runtime_state() == runtime_state::PLAYING
    });
    h.shared.step(250);
    assert!((h.shared.ctrl().arm().qd_target()[0] - 0.2).abs() < 1e-9);
    // Unsupported URScript is ignored without effect; garbage does not close anything.
    s.write_all(b"movel(p[0,0,0,0,0,0])\n\xff\xfe not script\n")
        .unwrap();
    s.write_all(b"stopj(2.0)\n").unwrap();
    wait_until("stopj", Duration::from_secs(5), || {
        h.shared.step(1);
        h.shared.ctrl().arm().qd_target()[0] < 0.2
    });
    h.shared.step(100);
    assert!(h.shared.ctrl().arm().at_rest());
}
