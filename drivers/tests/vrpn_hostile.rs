//! The VRPN client against a hostile server: sender descriptions of 1 MB (552 of them), names just under the
//! message size limit, 200 000 sensor ids. Each bad peer is dropped and reconnected, the client's memory stays
//! flat (a counting allocator on the client's thread), and once the server behaves, poses flow at once.
//!
//! Its own test binary: the counting global allocator must not count other tests.

use std::io::Write;
use std::net::{TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use drivers::vrpn::client::{Client, ClientConfig, Target};
use drivers::vrpn::{self, Header, PosQuat, names, sys};
use test_support::alloc::{Counting, count_on_this_thread};

#[global_allocator]
static GLOBAL: Counting = Counting::new();

const S_TRACKER: i32 = 3;
const T_POS_QUAT: i32 = 7;

fn msg(sender: i32, kind: i32, payload: &[u8], out: &mut Vec<u8>) {
    vrpn::encode_message(
        Header {
            sec: 1_700_000_000,
            sender,
            kind,
            ..Header::default()
        },
        payload,
        out,
    );
}

fn greeting(out: &mut Vec<u8>) {
    vrpn::encode_cookie(38, out);
    vrpn::encode_description(sys::SENDER_DESCRIPTION, S_TRACKER, "Tracker0", 0, 0, out);
    vrpn::encode_description(
        sys::TYPE_DESCRIPTION,
        T_POS_QUAT,
        names::POS_QUAT,
        0,
        0,
        out,
    );
}

fn pose(sensor: i32, out: &mut Vec<u8>) {
    let mut p = Vec::new();
    vrpn::encode_pos_quat(
        &PosQuat {
            sensor,
            pos: [0.1, 0.2, 0.3],
            quat: [0.0, 0.0, 0.0, 1.0],
        },
        &mut p,
    );
    msg(S_TRACKER, T_POS_QUAT, &p, out);
}

/// A description of sender `id` with a name of `len` bytes.
fn big_description(id: i32, len: usize) -> Vec<u8> {
    let mut p = Vec::with_capacity(len + 5);
    p.extend_from_slice(&((len + 1) as u32).to_be_bytes());
    p.resize(4 + len, b'x');
    p.push(0);
    let mut out = Vec::new();
    msg(id, sys::SENDER_DESCRIPTION, &p, &mut out);
    out
}

/// Serves connection k in mode k % 3 (0: 552 descriptions of 1 MB, 1: 552 of 60 kB, 2: 200 000 sensor ids) for the
/// first 6 connections (two rounds), then good ones (mode 3). Returns (port, stop flag, connections).
fn hostile_server() -> (u16, Arc<AtomicBool>, Arc<AtomicU64>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    listener.set_nonblocking(true).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let conns = Arc::new(AtomicU64::new(0));
    let (s2, c2) = (stop.clone(), conns.clone());
    std::thread::spawn(move || {
        let one_mb = big_description(100, 1 << 20);
        while !s2.load(Ordering::Relaxed) {
            let Ok((s, _)) = listener.accept() else {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            };
            let k = c2.fetch_add(1, Ordering::Relaxed);
            let mode = if k < 6 { k % 3 } else { 3 };
            let one_mb = one_mb.clone();
            let s3 = s2.clone();
            std::thread::spawn(move || serve(s, mode, &one_mb, &s3));
        }
    });
    (port, stop, conns)
}

fn serve(mut s: TcpStream, mode: u64, one_mb: &[u8], stop: &AtomicBool) {
    s.set_write_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut out = Vec::new();
    greeting(&mut out);
    if s.write_all(&out).is_err() {
        return;
    }
    match mode {
        0 => {
            for _ in 0..552 {
                if s.write_all(one_mb).is_err() {
                    return;
                }
            }
        }
        1 => {
            for id in 0..552 {
                if s.write_all(&big_description(200 + id, 60_000)).is_err() {
                    return;
                }
            }
        }
        2 => {
            let mut out = Vec::new();
            for sensor in 0..200_000 {
                pose(sensor, &mut out);
                if out.len() > 60_000 {
                    if s.write_all(&out).is_err() {
                        return;
                    }
                    out.clear();
                }
            }
            let _ = s.write_all(&out);
        }
        _ => {
            while !stop.load(Ordering::Relaxed) {
                let mut out = Vec::new();
                pose(0, &mut out);
                if s.write_all(&out).is_err() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            return;
        }
    }
    // Hold the connection open until the client drops it.
    let _ = s.set_read_timeout(Some(Duration::from_millis(100)));
    let mut sink = [0u8; 4096];
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(10) && !stop.load(Ordering::Relaxed) {
        match std::io::Read::read(&mut s, &mut sink) {
            Ok(0) => return,
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(_) => return,
        }
    }
}

#[test]
fn a_hostile_vrpn_server_is_dropped_and_reconnected_and_memory_stays_flat() {
    let (port, stop, conns) = hostile_server();
    let target: Target = format!("Tracker0@tcp://127.0.0.1:{port}").parse().unwrap();
    let mut cfg = ClientConfig::new(target);
    cfg.reconnect_interval = Duration::from_millis(50);
    let mut client = Client::new(cfg);
    let t0 = Instant::now();
    let mut good_since: Option<Instant> = None;
    let mut first_pose_after_good: Option<Duration> = None;
    let mut peak_after_first_round = 0;
    count_on_this_thread(true);
    let mut poses_seen = 0u64;
    while t0.elapsed() < Duration::from_secs(60) {
        let got = client
            .poll(Duration::from_millis(20))
            .unwrap()
            .map(|u| u.updated.len());
        let n = conns.load(Ordering::Relaxed);
        if n == 4 && peak_after_first_round == 0 {
            peak_after_first_round = GLOBAL.peak_bytes();
        }
        if n >= 7 {
            let since = *good_since.get_or_insert_with(Instant::now);
            if got.is_some() {
                poses_seen += 1;
                first_pose_after_good.get_or_insert_with(|| since.elapsed());
            }
            if poses_seen >= 20 {
                break;
            }
        }
    }
    count_on_this_thread(false);
    stop.store(true, Ordering::Relaxed);
    let stats = client.stats();
    let peak = GLOBAL.peak_bytes();
    eprintln!(
        "hostile VRPN: {} connections, {} dropped over a limit, {} stream errors, {} sensors; client heap peak \
         {:.2} MB (after the first round {:.2} MB), first good pose {:?} after the good connection",
        stats.connections,
        stats.limit_drops,
        stats.stream_errors,
        client.session().sensors().len(),
        peak as f64 / 1e6,
        peak_after_first_round as f64 / 1e6,
        first_pose_after_good
    );
    assert!(poses_seen >= 20, "poses from the good server: {stats:?}");
    assert!(
        first_pose_after_good.unwrap() < Duration::from_secs(2),
        "output froze"
    );
    // 1 MB descriptions break the stream (message over 64 KiB); 60 kB names and 200 000 sensors exceed a limit.
    assert!(stats.stream_errors >= 2, "{stats:?}");
    assert!(stats.limit_drops >= 4, "{stats:?}");
    assert!(stats.connections >= 7, "{stats:?}");
    assert!(
        client.session().sensors().len() <= vrpn::MAX_SENSORS,
        "sensors capped"
    );
    // Flat: a few MB at most (the 64 KiB read buffer, the stream buffer, capped maps), and the second round of
    // hostile peers did not grow it.
    assert!(peak < 4_000_000, "client heap peak {peak} bytes");
    assert!(
        peak <= peak_after_first_round + 256 * 1024,
        "grew from {peak_after_first_round} to {peak}"
    );
}
