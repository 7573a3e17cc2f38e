//! The robot-side faults in effect (see [`super::faults`] for the control socket that sets them): shared by the
//! controller tick, which applies them to every cycle's [`Snapshot`] before it is published, the RTDE server (dropped
//! links, hidden outputs, text floods) and the control socket.

use std::io::Write;
use std::net::TcpStream;
use std::sync::{Arc, Mutex, Weak};
use std::time::{Duration, Instant};

use drivers::rtde::wire::{self, ProtocolVersion, ServerMessage, TextMessage};
use tracing::info;

use super::arm::Joints;
use super::controller::Snapshot;

#[derive(Debug, Default)]
struct State {
    /// Freeze `actual_q` until this controller time (ns, unshifted); the frozen value once captured.
    freeze_until_ns: Option<u64>,
    freeze_for_ns: u64,
    frozen_q: Option<Joints>,
    nan_until_ns: Option<u64>,
    nan_for_ns: u64,
    /// Subtracted from the reported controller time (a restart makes it start again near 0).
    time_offset_ns: u64,
    restart_pending: bool,
    rtde_blocked_until: Option<Instant>,
    rtde: Vec<Weak<Mutex<TcpStream>>>,
    last_time_ns: u64,
    /// RTDE output names answered `NOT_FOUND` in new recipes.
    hidden: Vec<String>,
}

/// Most outputs `hide_output` hides at once.
pub(crate) const MAX_HIDDEN: usize = 16;

/// The faults in effect, shared by the controller tick, the RTDE server and the control socket.
#[derive(Debug, Default)]
pub struct Faults {
    s: Mutex<State>,
}

impl Faults {
    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.s.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Applies the faults in effect to one cycle's snapshot (called before it is published to the RTDE writers).
    pub(crate) fn apply(&self, snap: &mut Snapshot) {
        let mut s = self.lock();
        let t = snap.time_ns;
        s.last_time_ns = t;
        if s.freeze_for_ns > 0 {
            s.freeze_until_ns = Some(t + s.freeze_for_ns);
            s.freeze_for_ns = 0;
            s.frozen_q = Some(snap.actual_q);
        }
        match (s.freeze_until_ns, s.frozen_q) {
            (Some(until), Some(q)) if t < until => snap.actual_q = q,
            (Some(_), _) => {
                s.freeze_until_ns = None;
                s.frozen_q = None;
                info!("fault injection: actual_q live again");
            }
            _ => {}
        }
        if s.nan_for_ns > 0 {
            s.nan_until_ns = Some(t + s.nan_for_ns);
            s.nan_for_ns = 0;
        }
        match s.nan_until_ns {
            Some(until) if t < until => snap.actual_q[1] = f64::NAN,
            Some(_) => s.nan_until_ns = None,
            None => {}
        }
        if s.restart_pending {
            s.restart_pending = false;
            // The first cycle after the restart reports one controller period.
            s.time_offset_ns = t.saturating_sub(super::clock::CONTROLLER_PERIOD_NS);
        }
        snap.time_ns = t.saturating_sub(s.time_offset_ns);
    }

    /// Called by the RTDE server for each new connection with the connection's writer. Returns `false` while the
    /// link is blocked (`drop_rtde`): the server closes the connection at once.
    pub(crate) fn register_rtde(&self, writer: &Arc<Mutex<TcpStream>>) -> bool {
        let mut s = self.lock();
        if s.rtde_blocked_until.is_some_and(|u| Instant::now() < u) {
            return false;
        }
        s.rtde.retain(|w| w.strong_count() > 0);
        s.rtde.push(Arc::downgrade(writer));
        true
    }

    fn connections(&self) -> Vec<Arc<Mutex<TcpStream>>> {
        let mut s = self.lock();
        s.rtde.retain(|w| w.strong_count() > 0);
        s.rtde.iter().filter_map(Weak::upgrade).collect()
    }

    /// Freezes the reported `actual_q` for `secs` of controller time from the next cycle.
    pub fn freeze_q(&self, secs: f64) {
        self.lock().freeze_for_ns = (secs * 1e9) as u64;
    }

    /// Reports `actual_q[1]` as NaN for `secs` of controller time from the next cycle.
    pub fn nan_q(&self, secs: f64) {
        self.lock().nan_for_ns = (secs * 1e9) as u64;
    }

    /// Restarts the controller's clock from the next cycle (the caller stops its program, as a restart does).
    pub fn restart(&self) {
        self.lock().restart_pending = true;
    }

    /// Closes every RTDE connection and refuses new ones for `secs`. Returns how many were closed.
    pub fn drop_rtde(&self, secs: f64) -> usize {
        self.lock().rtde_blocked_until =
            Some(Instant::now() + Duration::from_secs_f64(secs.max(0.0)));
        let conns = self.connections();
        for c in &conns {
            let _ = c
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .shutdown(std::net::Shutdown::Both);
        }
        conns.len()
    }

    /// Sends `count` text messages to every RTDE connection (on a thread of its own). Returns the connections.
    pub(crate) fn flood_text(&self, count: u64) -> usize {
        let conns = self.connections();
        let n = conns.len();
        let _ = std::thread::Builder::new()
            .name("fault-flood".into())
            .spawn(move || flood(&conns, count));
        n
    }

    /// Whether RTDE output `name` is hidden (`hide_output`): the RTDE server answers `NOT_FOUND` for it.
    pub(crate) fn hides_output(&self, name: &str) -> bool {
        self.lock().hidden.iter().any(|h| h == name)
    }

    /// Hides RTDE output `name` from recipes set up from now on.
    pub fn hide_output(&self, name: &str) -> Result<(), String> {
        let mut s = self.lock();
        if !s.hidden.iter().any(|h| h == name) {
            if s.hidden.len() >= MAX_HIDDEN {
                return Err(format!("error: at most {MAX_HIDDEN} hidden outputs"));
            }
            s.hidden.push(name.to_string());
        }
        Ok(())
    }

    /// Ends freeze, NaN, the RTDE block and hidden outputs.
    pub fn clear(&self) {
        let mut s = self.lock();
        s.hidden.clear();
        s.freeze_until_ns = None;
        s.freeze_for_ns = 0;
        s.frozen_q = None;
        s.nan_until_ns = None;
        s.nan_for_ns = 0;
        s.rtde_blocked_until = None;
    }

    /// The `status` reply: what is in effect.
    pub(crate) fn status(&self) -> String {
        let s = self.lock();
        let left = |u: Option<u64>| u.map(|u| u.saturating_sub(s.last_time_ns) as f64 * 1e-9);
        format!(
            "ok freeze_q {:?} s, nan_q {:?} s, time offset {:.3} s, rtde blocked {:?} s, rtde connections {}",
            left(s.freeze_until_ns),
            left(s.nan_until_ns),
            s.time_offset_ns as f64 * 1e-9,
            s.rtde_blocked_until
                .map(|u| u.saturating_duration_since(Instant::now()).as_secs_f64()),
            s.rtde.iter().filter(|w| w.strong_count() > 0).count(),
        )
    }
}

fn flood(conns: &[Arc<Mutex<TcpStream>>], count: u64) {
    let mut buf = Vec::with_capacity(64 * 1024);
    let mut sent = 0u64;
    while sent < count {
        buf.clear();
        let batch = (count - sent).min(500);
        for k in 0..batch {
            let text = format!("urcem-sim fault injection: text message {}", sent + k + 1);
            let msg = ServerMessage::TextMessage(TextMessage {
                message: &text,
                source: "urcem-sim",
                level: wire::MessageLevel::Warning as u8,
            });
            if msg.encode(ProtocolVersion::V2, &mut buf).is_err() {
                return;
            }
        }
        let mut alive = 0;
        for c in conns {
            // The writer's lock keeps the flood's packages whole between the data packages.
            if c.lock()
                .unwrap_or_else(|e| e.into_inner())
                .write_all(&buf)
                .is_ok()
            {
                alive += 1;
            }
        }
        if alive == 0 {
            break;
        }
        sent += batch;
    }
    info!(sent, "fault injection: text flood done");
}
