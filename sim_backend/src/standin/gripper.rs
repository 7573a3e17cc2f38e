//! The Robotiq URCap's gripper socket (TCP 63352) in front of the emulated Hand-E: [`serve`] runs the socket
//! protocol ([`GripperSim::handle_line`]) per connection, under the controller lock, for at most [`MAX_CONNECTIONS`]
//! clients. The gripper itself, its model and the parts it picks are [`GripperSim`] (`hand_e.rs`, re-exported here).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use drivers::log_limit::{Clipped, LogLimit, Suppressed};
use drivers::robotiq::protocol::{MAX_LINE, NOT_UNDERSTOOD};
use tracing::{info, warn};

pub use super::hand_e::{
    ACTIVATION_S, GripperSim, GripperTruth, PartState, SPEED_MAX, SPEED_MIN, STROKE_M, opening_of,
    pos_of, speed_of,
};
use super::sim::Shared;

/// Most simultaneous socket connections; more are closed at once.
pub const MAX_CONNECTIONS: usize = 8;

/// Lines about clients let through per second; the rest are counted in a summary.
const LOG_BURST: u32 = 5;
/// Most bytes of a client's line in a log line.
const LOG_TEXT_MAX: usize = 80;

fn summarise(s: &Suppressed) {
    warn!(
        suppressed = s.count,
        total_suppressed = s.total,
        "gripper socket: suppressed {} log lines about a client in the last {:.1} s (more than {} per s)",
        s.count,
        s.over.as_secs_f64(),
        s.burst
    );
}

/// Accepts gripper-socket clients on `listener` until shutdown; one thread per connection, at most
/// [`MAX_CONNECTIONS`].
pub fn serve(listener: TcpListener, shared: Arc<Shared>) {
    let _ = listener.set_nonblocking(true);
    let open = Arc::new(AtomicUsize::new(0));
    let mut refused = LogLimit::new(LOG_BURST, Duration::from_secs(1));
    while !shared.is_shutdown() {
        match listener.accept() {
            Ok((stream, peer)) => {
                if open.load(Ordering::SeqCst) >= MAX_CONNECTIONS {
                    if refused.admit(Instant::now(), summarise) {
                        warn!(%peer, max = MAX_CONNECTIONS, "gripper socket: too many connections, closing this one");
                    }
                    drop(stream);
                    continue;
                }
                open.fetch_add(1, Ordering::SeqCst);
                info!(%peer, "gripper client connected");
                let shared = shared.clone();
                let mine = open.clone();
                let spawned = std::thread::Builder::new()
                    .name("gripper-conn".into())
                    .spawn(move || {
                        match connection(stream, &shared) {
                            Ok(()) => info!(%peer, "gripper client disconnected"),
                            Err(e) => warn!(%peer, error = %e, "gripper connection closed"),
                        }
                        mine.fetch_sub(1, Ordering::SeqCst);
                    });
                if spawned.is_err() {
                    open.fetch_sub(1, Ordering::SeqCst);
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => {
                warn!(error = %e, "gripper socket accept failed");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
}

fn connection(stream: TcpStream, shared: &Shared) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_nodelay(true)?;
    stream.set_read_timeout(Some(Duration::from_millis(200)))?;
    // A client that does not read its replies is dropped instead of blocking this thread forever.
    stream.set_write_timeout(Some(Duration::from_secs(2)))?;
    let mut out = stream.try_clone()?;
    let mut reader = BufReader::new(stream);
    let mut buf = Vec::with_capacity(64);
    let mut too_long = false;
    let mut log = LogLimit::new(LOG_BURST, Duration::from_secs(1));
    loop {
        if shared.is_shutdown() {
            return Ok(());
        }
        if log.pending() {
            log.roll(Instant::now(), summarise);
        }
        let room = (MAX_LINE + 1).saturating_sub(buf.len()) as u64;
        match reader.by_ref().take(room).read_until(b'\n', &mut buf) {
            Ok(0) if room == 0 => {}
            Ok(0) => return Ok(()),
            Ok(_) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue;
            }
            Err(e) => return Err(e),
        }
        if buf.last() != Some(&b'\n') {
            if buf.len() > MAX_LINE {
                // a line too long: drop what came, keep dropping until its end, then answer it once
                buf.clear();
                too_long = true;
            }
            continue;
        }
        let reply = if too_long {
            too_long = false;
            if log.admit(Instant::now(), summarise) {
                warn!(
                    max = MAX_LINE,
                    "gripper socket: a command line longer than {MAX_LINE} bytes"
                );
            }
            Some(format!("{NOT_UNDERSTOOD}\n"))
        } else {
            let line = String::from_utf8_lossy(&buf);
            let line = line.trim_end_matches(['\r', '\n']);
            let reply = shared
                .ctrl()
                .gripper_mut()
                .and_then(|g| g.handle_line(line));
            if reply.as_deref() == Some("?\n") && log.admit(Instant::now(), summarise) {
                warn!(line = %Clipped(line, LOG_TEXT_MAX), "gripper socket: command not understood");
            }
            reply
        };
        buf.clear();
        if let Some(r) = reply {
            out.write_all(r.as_bytes())?;
        }
    }
}
