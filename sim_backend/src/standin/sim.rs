//! The running stand-in: the controller behind a mutex, the tick that drives it (realtime on absolute deadlines, or
//! manual for tests), and the bus that hands every cycle's [`Snapshot`] to the RTDE writers.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use tracing::info;

use super::clock::{Pacing, monotonic_ns, sleep_until_ns};
use super::controller::{Controller, Snapshot};
use super::fault_state::Faults;

/// Controller cycles kept for late writers (128 ms at 500 Hz).
pub(crate) const RECENT: usize = 64;

/// State shared by the tick thread and every server connection.
#[derive(Debug)]
pub struct Shared {
    ctrl: Mutex<Controller>,
    /// The newest snapshots (oldest first), so a writer that woke late still sends every cycle.
    recent: Mutex<VecDeque<Arc<Snapshot>>>,
    tick_cv: Condvar,
    shutdown: AtomicBool,
    faults: Faults,
}

impl Shared {
    /// Wrap a controller.
    pub fn new(mut ctrl: Controller) -> Arc<Self> {
        let snap = Arc::new(ctrl.snapshot());
        Arc::new(Self {
            ctrl: Mutex::new(ctrl),
            recent: Mutex::new(VecDeque::from([snap])),
            tick_cv: Condvar::new(),
            shutdown: AtomicBool::new(false),
            faults: Faults::default(),
        })
    }

    /// Lock the controller (a poisoned lock is recovered: a panicking connection must not stop the robot).
    pub fn ctrl(&self) -> MutexGuard<'_, Controller> {
        self.ctrl.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The newest snapshot.
    pub fn latest(&self) -> Arc<Snapshot> {
        let r = self.recent.lock().unwrap_or_else(|e| e.into_inner());
        r.back().cloned().expect("never empty")
    }

    /// Run `n` controller cycles now and publish each snapshot (manual pacing, tests). Injected faults
    /// ([`Faults`]) change what is published, never the controller.
    pub fn step(&self, n: usize) {
        for _ in 0..n {
            let mut snap = self.ctrl().step();
            self.faults.apply(&mut snap);
            self.publish(Arc::new(snap));
        }
    }

    /// Fault injection (tests only; see [`super::faults`]).
    pub fn faults(&self) -> &Faults {
        &self.faults
    }

    fn publish(&self, snap: Arc<Snapshot>) {
        let mut r = self.recent.lock().unwrap_or_else(|e| e.into_inner());
        if r.len() >= RECENT {
            r.pop_front();
        }
        r.push_back(snap);
        drop(r);
        self.tick_cv.notify_all();
    }

    /// Wait until snapshots newer than `after_tick` exist (or `timeout` passes, or shutdown) and append them, oldest
    /// first, to `out` (at most the last `RECENT` (64) cycles: a writer stalled longer skips the rest).
    pub fn wait_newer(&self, after_tick: u64, timeout: Duration, out: &mut Vec<Arc<Snapshot>>) {
        let guard = self.recent.lock().unwrap_or_else(|e| e.into_inner());
        let (guard, _) = self
            .tick_cv
            .wait_timeout_while(guard, timeout, |r| {
                r.back().is_none_or(|s| s.tick <= after_tick) && !self.is_shutdown()
            })
            .unwrap_or_else(|e| e.into_inner());
        out.extend(guard.iter().filter(|s| s.tick > after_tick).cloned());
    }

    /// Ask every thread to stop.
    pub fn shutdown(&self) {
        self.shutdown.store(true, Ordering::SeqCst);
        self.tick_cv.notify_all();
    }

    /// True once [`Shared::shutdown`] was called.
    pub fn is_shutdown(&self) -> bool {
        self.shutdown.load(Ordering::SeqCst)
    }
}

/// Most missed cycles run back to back after a late wake-up (50 ms at 500 Hz).
pub(crate) const MAX_CATCH_UP: u64 = 25;

/// Start the tick thread for `pacing` (none for [`Pacing::Manual`]).
pub(crate) fn spawn_ticker(shared: Arc<Shared>, pacing: Pacing) -> Option<JoinHandle<()>> {
    let period_ns = pacing.tick_period_ns()?;
    Some(
        std::thread::Builder::new()
            .name("urcem-sim-tick".into())
            .spawn(move || {
                info!(
                    period_us = period_ns as f64 / 1e3,
                    "controller tick started"
                );
                // Simulated time tracks CLOCK_MONOTONIC: cycle k runs at start + k·period (absolute deadlines).
                // A late wake-up runs the missed cycles at once (up to MAX_CATCH_UP), so the average rate holds;
                // a longer stall is skipped and counted.
                let start = monotonic_ns();
                let mut done: u64 = 0;
                let mut skipped: u64 = 0;
                while !shared.is_shutdown() {
                    sleep_until_ns(start + (done + skipped + 1) * period_ns);
                    let due = (monotonic_ns() - start) / period_ns;
                    let mut behind = due.saturating_sub(done + skipped);
                    if behind > MAX_CATCH_UP {
                        skipped += behind - MAX_CATCH_UP;
                        behind = MAX_CATCH_UP;
                    }
                    for _ in 0..behind {
                        shared.step(1);
                        done += 1;
                    }
                }
                info!(cycles = done, skipped, "controller tick stopped");
            })
            .expect("spawning the tick thread"),
    )
}
