//! systemd readiness and watchdog notification (`sd_notify(3)`): std only, non-blocking, allocation-free after
//! [`Notifier::from_env`].
//!
//! A service with `Type=notify` sends `READY=1` once its set-up is done, and with `WatchdogSec=` it must send
//! `WATCHDOG=1` more often than that period (systemd passes it as `WATCHDOG_USEC`); [`Notifier::watchdog_interval`]
//! is half of it. Outside systemd (`NOTIFY_SOCKET` unset) every call is a no-op, so binaries call it
//! unconditionally.
//!
//! The socket is connected once, at construction, and non-blocking: [`Notifier::ready`], [`Notifier::watchdog`] and
//! [`Notifier::stopping`] are one `send(2)` of a constant message each, no allocation and no lock in user space, so
//! the servo loop may call them from its real-time tick. A notification that does not fit into the receiver's queue
//! is dropped, never waited for (the `sd-notify` crate's socket can block).

use std::ffi::OsStr;
use std::io;
use std::os::unix::net::UnixDatagram;
use std::time::Duration;

/// Watchdog ping period when systemd sets no `WATCHDOG_USEC`, and the longest one used: about 1 Hz, well inside the
/// units' `WatchdogSec=2`.
pub const DEFAULT_WATCHDOG_INTERVAL: Duration = Duration::from_secs(1);

/// A connected notification socket, or nothing when not run by systemd.
#[derive(Debug)]
pub struct Notifier {
    socket: Option<UnixDatagram>,
    watchdog: Option<Duration>,
}

impl Notifier {
    /// A notifier that does nothing (not run by systemd).
    pub fn disabled() -> Self {
        Self {
            socket: None,
            watchdog: None,
        }
    }

    /// Reads `NOTIFY_SOCKET` (a path, or `@name` for an abstract socket) and `WATCHDOG_USEC`/`WATCHDOG_PID`, and
    /// connects once. An unset `NOTIFY_SOCKET` gives a notifier that does nothing.
    pub fn from_env() -> io::Result<Self> {
        let usec = std::env::var("WATCHDOG_USEC").ok();
        let pid = std::env::var("WATCHDOG_PID").ok();
        Self::from_values(
            std::env::var_os("NOTIFY_SOCKET").as_deref(),
            usec.as_deref(),
            pid.as_deref(),
        )
    }

    /// As [`Self::from_env`], from the values of `NOTIFY_SOCKET`, `WATCHDOG_USEC` (µs) and `WATCHDOG_PID`. A
    /// watchdog meant for another process (`WATCHDOG_PID` not ours) is ignored.
    pub fn from_values(
        notify_socket: Option<&OsStr>,
        watchdog_usec: Option<&str>,
        watchdog_pid: Option<&str>,
    ) -> io::Result<Self> {
        let for_us = watchdog_pid
            .and_then(|p| p.parse::<u32>().ok())
            .is_none_or(|pid| pid == std::process::id());
        let watchdog = watchdog_usec
            .and_then(|s| s.parse::<u64>().ok())
            .filter(|&us| us > 0 && for_us)
            .map(Duration::from_micros);
        let Some(path) = notify_socket.filter(|p| !p.is_empty()) else {
            return Ok(Self {
                socket: None,
                watchdog,
            });
        };
        let socket = UnixDatagram::unbound()?;
        socket.set_nonblocking(true)?;
        let bytes = std::os::unix::ffi::OsStrExt::as_bytes(path);
        if let Some(name) = bytes.strip_prefix(b"@") {
            use std::os::linux::net::SocketAddrExt;
            let addr = std::os::unix::net::SocketAddr::from_abstract_name(name)?;
            socket.connect_addr(&addr)?;
        } else {
            socket.connect(path)?;
        }
        Ok(Self {
            socket: Some(socket),
            watchdog,
        })
    }

    /// Whether a notification socket is connected (run by systemd with `Type=notify`, or by a test).
    pub fn is_active(&self) -> bool {
        self.socket.is_some()
    }

    /// How often to call [`Self::watchdog`]: half of systemd's `WatchdogSec`, or `None` when no watchdog is set.
    pub fn watchdog_interval(&self) -> Option<Duration> {
        self.watchdog.map(|d| d / 2)
    }

    /// The ping period a main loop should use: [`Self::watchdog_interval`], at most (and without a watchdog set)
    /// [`DEFAULT_WATCHDOG_INTERVAL`].
    pub fn ping_interval(&self) -> Duration {
        self.watchdog_interval()
            .map_or(DEFAULT_WATCHDOG_INTERVAL, |d| {
                d.min(DEFAULT_WATCHDOG_INTERVAL)
            })
    }

    fn send(&self, msg: &[u8]) -> io::Result<()> {
        match &self.socket {
            Some(s) => match s.send(msg) {
                Ok(_) => Ok(()),
                // The receiver's queue is full (systemd busy, or a test not reading): drop, never block.
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(()),
                Err(e) => Err(e),
            },
            None => Ok(()),
        }
    }

    /// `READY=1`: set-up is done (ports open, peers connected); systemd starts the units ordered after this.
    pub fn ready(&self) -> io::Result<()> {
        self.send(b"READY=1\n")
    }

    /// `WATCHDOG=1`: the main loop is alive. One non-blocking `send(2)`, no allocation.
    pub fn watchdog(&self) -> io::Result<()> {
        self.send(b"WATCHDOG=1\n")
    }

    /// `STOPPING=1`: shutting down on purpose.
    pub fn stopping(&self) -> io::Result<()> {
        self.send(b"STOPPING=1\n")
    }

    /// `STATUS=...`: a one-line status shown by `systemctl status` (allocates; not for hot loops).
    pub fn status(&self, text: &str) -> io::Result<()> {
        self.send(format!("STATUS={}\n", text.replace('\n', " ")).as_bytes())
    }
}

/// Calls [`Notifier::watchdog`] at most once per [`Notifier::ping_interval`] of a caller-supplied clock, so a loop
/// can call [`Self::tick`] every iteration. Allocation-free.
#[derive(Debug)]
pub struct WatchdogPinger {
    interval_ns: u64,
    last_ns: Option<u64>,
}

impl WatchdogPinger {
    /// A pinger at `notifier`'s [`Notifier::ping_interval`].
    pub fn new(notifier: &Notifier) -> Self {
        Self {
            interval_ns: notifier.ping_interval().as_nanos() as u64,
            last_ns: None,
        }
    }

    /// Sends `WATCHDOG=1` if `now_ns` (CLOCK_MONOTONIC) is an interval past the last ping (or on the first call).
    /// Returns whether it sent one. Send errors are ignored: a lost ping is what the watchdog is there to notice.
    pub fn tick(&mut self, notifier: &Notifier, now_ns: u64) -> bool {
        if self
            .last_ns
            .is_some_and(|t| now_ns.saturating_sub(t) < self.interval_ns)
        {
            return false;
        }
        self.last_ns = Some(now_ns);
        let _ = notifier.watchdog();
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bound() -> (std::path::PathBuf, UnixDatagram) {
        let dir = std::env::temp_dir().join(format!(
            "urcem-sdnotify-{}-{}",
            std::process::id(),
            crate::clock::monotonic_ns()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let sock = UnixDatagram::bind(&path).unwrap();
        sock.set_read_timeout(Some(Duration::from_secs(1))).unwrap();
        (path, sock)
    }

    fn recv(sock: &UnixDatagram) -> String {
        let mut buf = [0u8; 256];
        let n = sock.recv(&mut buf).unwrap();
        String::from_utf8_lossy(&buf[..n]).into_owned()
    }

    #[test]
    fn sends_ready_watchdog_and_stopping_to_the_socket() {
        let (path, sock) = bound();
        let n = Notifier::from_values(Some(path.as_os_str()), Some("2000000"), None).unwrap();
        assert!(n.is_active());
        assert_eq!(n.watchdog_interval(), Some(Duration::from_secs(1)));
        n.ready().unwrap();
        n.watchdog().unwrap();
        n.stopping().unwrap();
        n.status("a\nb").unwrap();
        assert_eq!(recv(&sock), "READY=1\n");
        assert_eq!(recv(&sock), "WATCHDOG=1\n");
        assert_eq!(recv(&sock), "STOPPING=1\n");
        assert_eq!(recv(&sock), "STATUS=a b\n");
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
    }

    #[test]
    fn unset_socket_is_a_no_op_and_foreign_watchdog_is_ignored() {
        let n = Notifier::from_values(None, Some("500000"), Some("1")).unwrap();
        assert!(!n.is_active());
        assert_eq!(n.watchdog_interval(), None, "WATCHDOG_PID is not ours");
        assert_eq!(n.ping_interval(), DEFAULT_WATCHDOG_INTERVAL);
        n.ready().unwrap();
        n.watchdog().unwrap();
        let n = Notifier::from_values(None, Some("500000"), None).unwrap();
        assert_eq!(n.ping_interval(), Duration::from_millis(250));
        let n = Notifier::from_values(None, Some("60000000"), None).unwrap();
        assert_eq!(
            n.ping_interval(),
            DEFAULT_WATCHDOG_INTERVAL,
            "capped at ~1 Hz"
        );
    }

    #[test]
    fn a_full_receiver_queue_drops_instead_of_blocking() {
        let (path, sock) = bound();
        let n = Notifier::from_values(Some(path.as_os_str()), None, None).unwrap();
        // Nobody reads: the queue fills up; every send still returns at once without error.
        for _ in 0..10_000 {
            n.watchdog().unwrap();
        }
        assert_eq!(recv(&sock), "WATCHDOG=1\n");
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
    }

    #[test]
    fn pinger_pings_once_per_interval() {
        let n = Notifier::from_values(None, Some("200000"), None).unwrap();
        let mut p = WatchdogPinger::new(&n);
        assert!(p.tick(&n, 1_000));
        assert!(!p.tick(&n, 1_000 + 99_999_999));
        assert!(p.tick(&n, 1_000 + 100_000_000));
        assert!(!p.tick(&n, 1_000 + 150_000_000));
    }

    #[test]
    fn missing_socket_path_is_an_error() {
        let e = Notifier::from_values(
            Some(OsStr::new("/nonexistent/urcem/notify.sock")),
            None,
            None,
        );
        assert!(e.is_err());
    }
}
