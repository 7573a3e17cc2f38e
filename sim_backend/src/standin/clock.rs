//! Time for the stand-in: the controller's 500 Hz tick, CLOCK_MONOTONIC, and an absolute-deadline timer.
//!
//! The simulated controller never reads a clock itself: [`super::controller::Controller::step`] advances its own
//! simulated time by one [`CONTROLLER_PERIOD_NS`]. Who calls `step` decides the pacing: a test calls it directly
//! (no real time at all), the realtime runner calls it on absolute deadlines from [`DeadlineTimer`], optionally
//! faster or slower than real time (`--speed`).

use std::time::Duration;

/// The controller's cycle: a UR e-Series controller runs at 500 Hz, 2 ms per cycle (ns).
pub const CONTROLLER_PERIOD_NS: u64 = 2_000_000;

/// The controller's cycle in seconds.
pub(crate) const CONTROLLER_PERIOD_S: f64 = CONTROLLER_PERIOD_NS as f64 * 1e-9;

pub use shm_types::clock::monotonic_ns;
pub(crate) use shm_types::clock::sleep_until as sleep_until_ns;

/// A periodic timer on absolute deadlines (`clock_nanosleep(TIMER_ABSTIME)`): period errors never accumulate, and a
/// late wake-up is followed by an earlier one rather than shifting every later deadline.
#[derive(Debug, Clone)]
pub struct DeadlineTimer {
    next_ns: u64,
    period_ns: u64,
    overruns: u64,
}

impl DeadlineTimer {
    /// A timer whose first deadline is one `period` from now.
    ///
    /// # Panics
    /// Never; a zero period is raised to 1 ns.
    pub fn new(period: Duration) -> Self {
        let period_ns = (period.as_nanos() as u64).max(1);
        Self {
            next_ns: monotonic_ns() + period_ns,
            period_ns,
            overruns: 0,
        }
    }

    /// Period (ns).
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Deadlines missed by more than a whole period so far (skipped, not made up for).
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Block until the next deadline, then schedule the one after. Returns the deadline that was waited for (ns).
    /// If the caller is more than a whole period late, the missed deadlines are skipped (counted as overruns), so a
    /// stall does not cause a burst of catch-up cycles.
    pub fn wait(&mut self) -> u64 {
        let deadline = self.next_ns;
        sleep_until_ns(deadline);
        let now = monotonic_ns();
        self.next_ns += self.period_ns;
        if now > self.next_ns {
            let missed = (now - self.next_ns) / self.period_ns + 1;
            self.overruns += missed;
            self.next_ns += missed * self.period_ns;
        }
        deadline
    }
}

/// How the controller's tick is driven.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// Simulated time runs `speed` times as fast as CLOCK_MONOTONIC (1.0 = real time). Must be > 0.
    Realtime {
        /// Simulated seconds per wall-clock second.
        speed: f64,
    },
    /// Nobody drives the tick automatically; the owner calls `step` (tests).
    Manual,
}

impl Pacing {
    /// Wall-clock period of one controller tick (ns) at this pacing, `None` for manual pacing.
    pub(crate) fn tick_period_ns(&self) -> Option<u64> {
        match *self {
            Pacing::Realtime { speed } if speed > 0.0 => {
                Some(((CONTROLLER_PERIOD_NS as f64 / speed).round() as u64).max(1))
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadline_timer_advances_by_whole_periods() {
        let mut t = DeadlineTimer::new(Duration::from_micros(200));
        let first = t.wait();
        let second = t.wait();
        let third = t.wait();
        assert_eq!((second - first) % t.period_ns(), 0);
        assert_eq!((third - second) % t.period_ns(), 0);
        assert!(monotonic_ns() >= third);
    }

    #[test]
    fn pacing_period_scales_with_speed() {
        assert_eq!(
            Pacing::Realtime { speed: 1.0 }.tick_period_ns(),
            Some(2_000_000)
        );
        assert_eq!(
            Pacing::Realtime { speed: 4.0 }.tick_period_ns(),
            Some(500_000)
        );
        assert_eq!(Pacing::Realtime { speed: 0.0 }.tick_period_ns(), None);
        assert_eq!(Pacing::Manual.tick_period_ns(), None);
    }
}
