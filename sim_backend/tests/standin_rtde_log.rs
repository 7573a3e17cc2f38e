//! urcem-sim's RTDE server under a flood of junk recipes: the log stays small (issue 28: 50 MB of log in a 10 s
//! flood, every junk recipe logged in full). One test in its own binary: it installs the process's global log
//! subscriber, as the server logs from its connection threads.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sim_backend::standin::clock::Pacing;
use sim_backend::standin::controller::ControllerConfig;
use sim_backend::standin::rtde_limits::{LOG_BURST, LOG_TEXT_MAX, MAX_CLIENT_PACKAGE};
use sim_backend::standin::server::{self, SimConfig};
use test_support::wait_until;

#[derive(Clone, Default)]
struct Buf(Arc<Mutex<Vec<u8>>>);

impl Write for Buf {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Buf {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.0.lock().unwrap()).into_owned()
    }
}

/// One package: (type, payload) after a request.
fn request(s: &mut TcpStream, ptype: u8, payload: &[u8]) -> (u8, Vec<u8>) {
    let mut b = ((payload.len() + 3) as u16).to_be_bytes().to_vec();
    b.push(ptype);
    b.extend_from_slice(payload);
    s.write_all(&b).unwrap();
    let mut h = [0u8; 3];
    s.read_exact(&mut h).unwrap();
    let mut p = vec![0u8; u16::from_be_bytes([h[0], h[1]]) as usize - 3];
    s.read_exact(&mut p).unwrap();
    (h[2], p)
}

fn connect(addr: SocketAddr) -> TcpStream {
    let s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s
}

#[test]
fn a_flood_of_junk_recipes_gives_a_bounded_log_with_recipes_cut_short() {
    let buf = Buf::default();
    let w = buf.clone();
    tracing::subscriber::set_global_default(
        tracing_subscriber::fmt()
            .with_max_level(tracing::Level::INFO)
            .with_ansi(false)
            .with_writer(move || w.clone())
            .finish(),
    )
    .unwrap();
    let h = server::start(SimConfig {
        dashboard_port: 0,
        rtde_port: 0,
        script_ports: [0, 0, 0],
        pacing: Pacing::Manual,
        controller: ControllerConfig::default(),
        ..SimConfig::default()
    })
    .expect("start sim");
    // A recipe of unknown names as large as a package may be (~16 kB), answered NOT_FOUND for each.
    let mut names = String::new();
    let mut k = 0;
    while names.len() < MAX_CLIENT_PACKAGE - 64 {
        names.push_str(&format!("junk_{k:05},"));
        k += 1;
    }
    let mut payload = 125.0f64.to_be_bytes().to_vec();
    payload.extend_from_slice(names.as_bytes());
    let started = Instant::now();
    // 1000 from one connection, then 100 connections with one each (a limit per connection would not do).
    let (mut sent, mut sent_bytes) = (0u64, 0usize);
    let mut c = connect(h.addrs.rtde);
    assert_eq!(request(&mut c, b'V', &[0, 2]), (b'V', vec![1]));
    for _ in 0..1000 {
        let (t, r) = request(&mut c, b'O', &payload);
        assert_eq!((t, r[0]), (b'O', 0), "junk refused");
        sent += 1;
        sent_bytes += payload.len();
    }
    for _ in 0..100 {
        let mut c = connect(h.addrs.rtde);
        assert_eq!(request(&mut c, b'O', &payload).0, b'O');
        sent += 1;
        sent_bytes += payload.len();
    }
    // Every recipe is logged or counted in a summary; the last window is summarised once the flood has stopped.
    let accounted = |log: &str| {
        let summed: u64 = log
            .lines()
            .filter_map(|l| {
                l.split("RTDE server: suppressed ")
                    .nth(1)?
                    .split(' ')
                    .next()?
                    .parse::<u64>()
                    .ok()
            })
            .sum();
        summed + log.matches("RTDE output recipe").count() as u64
    };
    wait_until(
        "every junk recipe logged or counted in a summary",
        Duration::from_secs(5),
        || accounted(&buf.text()) >= sent,
    );
    let secs = started.elapsed().as_secs_f64();
    let log = buf.text();
    let lines: Vec<&str> = log.lines().collect();
    let longest = lines.iter().map(|l| l.len()).max().unwrap_or(0);
    eprintln!(
        "{sent} junk recipes ({sent_bytes} bytes) in {secs:.2} s: {} log lines, {} bytes, longest {longest}",
        lines.len(),
        log.len()
    );
    // Each line carries at most two cut texts (names and types) of LOG_TEXT_MAX bytes.
    assert!(
        longest < 2 * LOG_TEXT_MAX + 400,
        "a line of {longest} bytes"
    );
    let windows = secs.ceil() as usize + 2;
    assert!(
        lines.len() <= windows * (LOG_BURST as usize + 1),
        "{} lines in {secs:.2} s",
        lines.len()
    );
    assert!(log.len() < 200_000, "{} bytes of log", log.len());
    // What was cut says how long it was.
    assert!(
        log.contains(&format!("… ({} bytes)", names.len())),
        "{}",
        lines[0]
    );
}
