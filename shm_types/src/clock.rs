//! The one clock every urcem process shares: CLOCK_MONOTONIC, in nanoseconds.

/// CLOCK_MONOTONIC now, ns. Allocation-free and lock-free (a vDSO call).
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC is always supported on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(rc, 0);
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute, `clock_nanosleep` with `TIMER_ABSTIME`).
/// Returns at once if the deadline has passed. Restarts after signals (EINTR) until the deadline.
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// A source of time, injected so ticks can be driven by a mock clock in tests.
pub trait Clock {
    /// Now, CLOCK_MONOTONIC ns (or the mock's idea of it).
    fn now_ns(&self) -> u64;
}

/// The real CLOCK_MONOTONIC.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
}

/// A clock that moves only when told to, for tests.
#[derive(Debug, Default)]
pub struct MockClock(core::sync::atomic::AtomicU64);

impl MockClock {
    /// A mock clock at `t_ns`.
    pub fn new(t_ns: u64) -> Self {
        Self(core::sync::atomic::AtomicU64::new(t_ns))
    }
    /// Sets the time, ns.
    pub fn set(&self, t_ns: u64) {
        self.0.store(t_ns, core::sync::atomic::Ordering::Relaxed);
    }
    /// Advances the time by `dt_ns`.
    pub fn advance(&self, dt_ns: u64) {
        self.0
            .fetch_add(dt_ns, core::sync::atomic::Ordering::Relaxed);
    }
}

impl Clock for MockClock {
    fn now_ns(&self) -> u64 {
        self.0.load(core::sync::atomic::Ordering::Relaxed)
    }
}
