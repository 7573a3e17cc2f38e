//! Byte-level tests of urcem-sim's RTDE server: every package type, both protocol versions, NOT_FOUND, IN_USE,
//! several recipes, repeated start/pause, trailing commas, and bad input that closes only its own connection.
//! The controller is stepped by hand (manual pacing), so every data package is predictable.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use sim_backend::standin::arm::{ArmConfig, MotionCommand};
use sim_backend::standin::clock::Pacing;
use sim_backend::standin::controller::{ControllerConfig, Persona};
use sim_backend::standin::server::{self, SimConfig, SimHandle};
use test_support::wait_until;

fn sim(persona: Persona) -> SimHandle {
    server::start(SimConfig {
        dashboard_port: 0,
        rtde_port: 0,
        script_ports: [0, 0, 0],
        pacing: Pacing::Manual,
        controller: ControllerConfig {
            persona,
            arm: ArmConfig {
                start_running: true,
                ..ArmConfig::ideal()
            },
        },
        ..SimConfig::default()
    })
    .expect("start sim")
}

struct Client {
    s: TcpStream,
}

impl Client {
    fn connect(addr: SocketAddr) -> Self {
        let s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        s.set_nodelay(true).unwrap();
        Self { s }
    }
    fn send(&mut self, ptype: u8, payload: &[u8]) {
        let mut b = ((payload.len() + 3) as u16).to_be_bytes().to_vec();
        b.push(ptype);
        b.extend_from_slice(payload);
        self.s.write_all(&b).unwrap();
    }
    /// One whole package: (type, payload).
    fn recv(&mut self) -> (u8, Vec<u8>) {
        let mut h = [0u8; 3];
        self.s.read_exact(&mut h).unwrap();
        let n = u16::from_be_bytes([h[0], h[1]]) as usize - 3;
        let mut p = vec![0u8; n];
        self.s.read_exact(&mut p).unwrap();
        (h[2], p)
    }
    fn request(&mut self, ptype: u8, payload: &[u8]) -> (u8, Vec<u8>) {
        self.send(ptype, payload);
        self.recv()
    }
    fn v2(&mut self) {
        assert_eq!(self.request(b'V', &[0, 2]), (b'V', vec![1]));
    }
    fn setup_outputs_v2(&mut self, freq: f64, names: &str) -> (u8, String) {
        let mut p = freq.to_be_bytes().to_vec();
        p.extend_from_slice(names.as_bytes());
        let (t, r) = self.request(b'O', &p);
        assert_eq!(t, b'O');
        (r[0], String::from_utf8(r[1..].to_vec()).unwrap())
    }
    fn setup_inputs(&mut self, names: &str) -> (u8, String) {
        let (t, r) = self.request(b'I', names.as_bytes());
        assert_eq!(t, b'I');
        (r[0], String::from_utf8(r[1..].to_vec()).unwrap())
    }
    /// True if the server closed the connection (EOF or reset) within the timeout.
    fn closed(&mut self) -> bool {
        let mut b = [0u8; 64];
        loop {
            match self.s.read(&mut b) {
                Ok(0) => return true,
                Ok(_) => continue,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return false,
                Err(_) => return true,
            }
        }
    }
}

fn f64_at(p: &[u8], off: usize) -> f64 {
    f64::from_be_bytes(p[off..off + 8].try_into().unwrap())
}

/// Step until `n` more data packages have been produced, then read them.
fn data(c: &mut Client, h: &SimHandle, n: usize) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    while out.len() < n {
        h.shared.step(1);
        let (t, p) = c.recv();
        assert_eq!(t, b'U');
        out.push(p);
    }
    out
}

#[test]
fn protocol_v2_version_outputs_start_data_pause() {
    let h = sim(Persona::ESeries);
    let mut c = Client::connect(h.addrs.rtde);
    c.v2();
    // v: four big-endian u32.
    let (t, p) = c.request(b'v', &[]);
    assert_eq!(t, b'v');
    assert_eq!(p.len(), 16);
    assert_eq!(u32::from_be_bytes(p[0..4].try_into().unwrap()), 5);
    // O with a trailing comma (as ur_rtde sends) and mixed types.
    let (id, types) = c.setup_outputs_v2(
        500.0,
        "timestamp,actual_q,robot_mode,runtime_state,output_int_register_25,",
    );
    assert_eq!(id, 1);
    assert_eq!(types, "DOUBLE,VECTOR6D,INT32,UINT32,INT32");
    // S
    assert_eq!(c.request(b'S', &[]), (b'S', vec![1]));
    let pk = data(&mut c, &h, 3);
    for (k, p) in pk.iter().enumerate() {
        assert_eq!(p.len(), 1 + 8 + 48 + 4 + 4 + 4);
        assert_eq!(p[0], 1, "recipe id");
        let ts = f64_at(p, 1);
        assert!(
            (ts - 0.002 * (k + 1) as f64).abs() < 1e-12,
            "one package per 2 ms cycle: {ts}"
        );
        assert!((f64_at(p, 9) - 1.5).abs() < 1e-12, "actual_q[0]");
        assert_eq!(
            i32::from_be_bytes(p[57..61].try_into().unwrap()),
            7,
            "RUNNING"
        );
        assert_eq!(
            u32::from_be_bytes(p[61..65].try_into().unwrap()),
            1,
            "STOPPED"
        );
    }
    // P, then nothing is sent; S again resumes.
    c.send(b'P', &[]);
    loop {
        let (t, p) = c.recv();
        if t == b'P' {
            assert_eq!(p, vec![1]);
            break;
        }
        assert_eq!(
            t, b'U',
            "only data packages already in flight may precede the pause reply"
        );
    }
    h.shared.step(5);
    c.s.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    assert!(!c.closed(), "no data while paused");
    c.s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    assert_eq!(c.request(b'S', &[]), (b'S', vec![1]));
    let p = &data(&mut c, &h, 1)[0];
    assert!(
        (f64_at(p, 1) - 0.018).abs() < 1e-12,
        "first package after resume is the next cycle"
    );
}

#[test]
fn frequency_divides_the_controller_rate_and_several_recipes_interleave() {
    let h = sim(Persona::ESeries);
    let mut c = Client::connect(h.addrs.rtde);
    c.v2();
    assert_eq!(c.setup_outputs_v2(500.0, "timestamp").0, 1);
    assert_eq!(c.setup_outputs_v2(125.0, "actual_TCP_pose,timestamp").0, 2);
    assert_eq!(c.request(b'S', &[]), (b'S', vec![1]));
    let mut count = [0usize; 3];
    for _ in 0..40 {
        h.shared.step(1);
    }
    // 40 cycles: 40 packages of recipe 1, 10 of recipe 2.
    for _ in 0..50 {
        let (t, p) = c.recv();
        assert_eq!(t, b'U');
        count[p[0] as usize] += 1;
        if p[0] == 2 {
            assert_eq!(p.len(), 1 + 48 + 8);
            // TCP pose of the thesis start configuration.
            assert!((f64_at(&p, 1) - 0.103).abs() < 0.01 && (f64_at(&p, 9) + 0.337).abs() < 0.01);
        }
    }
    assert_eq!(count, [0, 40, 10]);
}

#[test]
fn not_found_and_frequency_limits() {
    let h = sim(Persona::Cb3);
    let mut c = Client::connect(h.addrs.rtde);
    c.v2();
    let (id, types) = c.setup_outputs_v2(125.0, "timestamp,no_such_variable,actual_q");
    assert_eq!((id, types.as_str()), (0, "DOUBLE,NOT_FOUND,VECTOR6D"));
    // A CB3 streams at most 125 Hz.
    assert_eq!(c.setup_outputs_v2(500.0, "timestamp").0, 0);
    // e-Series-only variable on a CB3.
    let (id, types) = c.setup_outputs_v2(125.0, "ft_raw_wrench");
    assert_eq!((id, types.as_str()), (0, "NOT_FOUND"));
    assert_eq!(c.setup_outputs_v2(125.0, "timestamp").0, 1);
    // Outputs are not inputs.
    assert_eq!(c.setup_inputs("actual_q"), (0, "NOT_FOUND".into()));
}

#[test]
fn inputs_in_use_by_another_connection_and_released_on_close() {
    let h = sim(Persona::ESeries);
    let mut a = Client::connect(h.addrs.rtde);
    let mut b = Client::connect(h.addrs.rtde);
    a.v2();
    b.v2();
    let (id, types) = a.setup_inputs("input_int_register_24,input_double_register_24");
    assert_eq!((id, types.as_str()), (1, "INT32,DOUBLE"));
    let (id, types) = b.setup_inputs("input_double_register_25,input_int_register_24");
    assert_eq!((id, types.as_str()), (0, "DOUBLE,IN_USE"));
    // The same connection may use its own inputs in a second recipe.
    assert_eq!(a.setup_inputs("input_int_register_24").0, 2);
    // U with recipe id + fields; applied once started.
    assert_eq!(a.request(b'S', &[]), (b'S', vec![1]));
    let mut p = vec![1u8];
    p.extend_from_slice(&42i32.to_be_bytes());
    p.extend_from_slice(&0.5f64.to_be_bytes());
    a.send(b'U', &p);
    // The output side echoes inputs: read them back from connection b.
    assert_eq!(
        b.setup_outputs_v2(500.0, "input_int_register_24,input_double_register_24")
            .0,
        1
    );
    assert_eq!(b.request(b'S', &[]), (b'S', vec![1]));
    let mut seen = false;
    for _ in 0..50 {
        h.shared.step(1);
        let (t, p) = b.recv();
        assert_eq!(t, b'U');
        if i32::from_be_bytes(p[1..5].try_into().unwrap()) == 42 {
            assert_eq!(f64_at(&p, 5), 0.5);
            seen = true;
            break;
        }
    }
    assert!(seen, "input written by a reached the controller");
    drop(a);
    // The controller notices the closed connection on its next read; until then the register stays a's.
    let mut c = Client::connect(h.addrs.rtde);
    c.v2();
    wait_until(
        "ownership released when a disconnected",
        Duration::from_secs(5),
        || c.setup_inputs("input_int_register_24").0 == 1,
    );
}

#[test]
fn protocol_v1_has_no_recipe_ids_and_fixed_rate() {
    let h = sim(Persona::ESeries);
    let mut c = Client::connect(h.addrs.rtde);
    assert_eq!(c.request(b'V', &[0, 1]), (b'V', vec![1]));
    // v1 O: names only, reply: types only.
    let (t, p) = c.request(b'O', b"timestamp,actual_qd");
    assert_eq!(t, b'O');
    assert_eq!(String::from_utf8(p).unwrap(), "DOUBLE,VECTOR6D");
    assert_eq!(c.request(b'S', &[]), (b'S', vec![1]));
    for _ in 0..8 {
        h.shared.step(1);
    }
    // 125 Hz: 2 packages in 16 ms, no recipe id byte.
    for k in 0..2 {
        let (t, p) = c.recv();
        assert_eq!(t, b'U');
        assert_eq!(p.len(), 8 + 48);
        assert!((f64_at(&p, 0) - 0.002 - 0.008 * k as f64).abs() < 1e-12);
    }
    // Version 3 does not exist.
    let mut d = Client::connect(h.addrs.rtde);
    assert_eq!(d.request(b'V', &[0, 3]), (b'V', vec![0]));
}

#[test]
fn text_message_and_v2_text_layout() {
    let h = sim(Persona::ESeries);
    let mut c = Client::connect(h.addrs.rtde);
    c.v2();
    // M from the client (v2: len, text, len, source, level) is accepted silently.
    let mut m = vec![5u8];
    m.extend_from_slice(b"hello");
    m.push(4);
    m.extend_from_slice(b"test");
    m.push(2);
    c.send(b'M', &m);
    // Input data for an unknown recipe: the server answers with a text message and keeps the connection.
    c.send(b'U', &[9, 0, 0, 0, 0]);
    let (t, p) = c.recv();
    assert_eq!(t, b'M');
    let len = p[0] as usize;
    assert!(String::from_utf8_lossy(&p[1..1 + len]).contains("unknown input recipe"));
    assert_eq!(c.request(b'v', &[]).0, b'v');
    drop(h);
}

#[test]
fn bad_packages_close_only_their_connection() {
    let h = sim(Persona::ESeries);
    let mut good = Client::connect(h.addrs.rtde);
    good.v2();
    // Size below the header length.
    let mut bad = Client::connect(h.addrs.rtde);
    bad.s.write_all(&[0, 1, b'V']).unwrap();
    assert!(bad.closed());
    // Oversized.
    let mut bad = Client::connect(h.addrs.rtde);
    bad.s.write_all(&[0xff, 0xff, b'O', 1, 2, 3]).unwrap();
    assert!(bad.closed());
    // Malformed payload (V needs exactly 2 bytes).
    let mut bad = Client::connect(h.addrs.rtde);
    bad.send(b'V', &[2]);
    assert!(bad.closed());
    // Input data of the wrong length for its recipe.
    let mut bad = Client::connect(h.addrs.rtde);
    bad.v2();
    assert_eq!(bad.setup_inputs("input_int_register_30").0, 1);
    assert_eq!(bad.request(b'S', &[]), (b'S', vec![1]));
    bad.send(b'U', &[1, 0, 0]);
    assert!(bad.closed());
    // Vanishing mid-package.
    let mut bad = Client::connect(h.addrs.rtde);
    bad.s.write_all(&[0, 50, b'O', 0x40]).unwrap();
    drop(bad);
    // The good connection still works and the arm was never commanded.
    assert_eq!(good.request(b'v', &[]).0, b'v');
    assert!(h.shared.ctrl().arm().at_rest());
}

#[test]
fn data_follow_the_arm() {
    let h = sim(Persona::ESeries);
    let mut c = Client::connect(h.addrs.rtde);
    c.v2();
    assert_eq!(
        c.setup_outputs_v2(500.0, "actual_qd,target_qd,timestamp").0,
        1
    );
    assert_eq!(c.request(b'S', &[]), (b'S', vec![1]));
    h.shared.ctrl().one_liner(MotionCommand::SpeedJ {
        qd: [0.2, 0.0, 0.0, 0.0, 0.0, 0.0],
        a: 1.0,
        t: 0.0,
    });
    let pk = data(&mut c, &h, 300);
    let last = pk.last().unwrap();
    assert!(
        (f64_at(last, 49) - 0.2).abs() < 1e-9,
        "target_qd reached 0.2 after 0.6 s at 1 rad/s²"
    );
    assert!(
        (f64_at(last, 1) - 0.2).abs() < 1e-9,
        "actual_qd too (ideal arm)"
    );
}
