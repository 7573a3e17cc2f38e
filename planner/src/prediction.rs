//! Obstacle motion from mocap samples: an exponentially weighted least-squares line fit of the positions (the
//! velocity is its slope), a soft deadband for measurement noise and a jump rule, used by urcem-planner to predict
//! obstacles over the horizon and by `urcem demo`'s monitor to judge when an obstacle enters a plan (the same
//! estimate, so both agree on what is moving).
//!
//! Why a line fit and not a filtered finite difference: for a constant velocity the fit's slope is unbiased and it
//! settles within about two time constants of a change, where a first-order filter of finite differences needs
//! about three of its (longer) time constants for the same noise; and the deadband no longer takes its width off
//! every speed (it did: 0.03 m/s off a 0.2 m/s obstacle made the planner predict it 2.4 cm short over a 0.8 s
//! horizon, so plans tuned to that prediction ran into the real one). Samples are timed on the mocap system's
//! own clock when it has one (the camera exposure time), so the receive jitter of a loaded machine (two frames
//! read together after a stall) does not turn into velocity noise or a false jump.

use glam::DVec3;

/// How obstacle velocities are estimated from mocap and used for prediction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Predict obstacle motion at all (else every obstacle is static at its last measured pose).
    pub enabled: bool,
    /// Time constant of the exponential weights of the line fit, s (a sample `τ` old weighs 1/e). The estimate is
    /// reported once the fit spans two time constants.
    pub tau_s: f64,
    /// Speeds at or below this are measurement noise and predict nothing, m/s; between it and twice it the speed
    /// is scaled up linearly from zero to twice it (continuous); faster ones are used as estimated.
    pub deadband: f64,
    /// Apparent speeds (finite difference from the previous sample) above this are tracking jumps, not motion (the
    /// estimate restarts), m/s; estimated speeds are clamped to it.
    pub max_speed: f64,
}

impl Default for Prediction {
    /// urcem-planner's defaults: on, τ = 20 ms, deadband 0.03 m/s, jumps above 2 m/s.
    fn default() -> Self {
        Self {
            enabled: true,
            tau_s: 0.02,
            deadband: 0.03,
            max_speed: 2.0,
        }
    }
}

/// Weighted sums of an exponentially weighted least-squares line fit p(t) = a + v·t, with t measured from the newest
/// sample (s) so the sums stay small.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Fit {
    /// Σw, Σw·t, Σw·t²
    s0: f64,
    st: f64,
    stt: f64,
    /// Σw·p, Σw·t·p
    sp: DVec3,
    stp: DVec3,
    /// Time from the oldest sample folded in since the last restart to the newest, s.
    span: f64,
}

impl Fit {
    /// Moves the time origin `dt` (s) later, decays the weights by exp(−dt/τ) and adds a sample at the new origin.
    fn add(&mut self, dt: f64, p: DVec3, tau: f64) {
        let k = (-dt / tau).exp();
        self.stt = (self.stt - 2.0 * dt * self.st + dt * dt * self.s0) * k;
        self.st = (self.st - dt * self.s0) * k;
        self.s0 *= k;
        self.stp = (self.stp - self.sp * dt) * k;
        self.sp *= k;
        self.s0 += 1.0;
        self.sp += p;
        self.span += dt;
    }

    /// The fit's slope, m/s (zero while the samples cannot determine it).
    fn slope(&self) -> DVec3 {
        let den = self.s0 * self.stt - self.st * self.st;
        if !den.is_finite() || den <= 1e-18 {
            return DVec3::ZERO;
        }
        let v = (self.stp * self.s0 - self.sp * self.st) / den;
        if v.is_finite() { v } else { DVec3::ZERO }
    }
}

/// The motion estimate of one tracked obstacle: its last sample and the line fit of its recent positions.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Track {
    /// Measurement time (CLOCK_MONOTONIC ns) and position (m) of the last sample folded in.
    last: Option<(u64, DVec3)>,
    /// The last sample's time on the clock the velocity is measured on (the mocap system's, ns).
    clock_ns: u64,
    /// The line fit since the last restart.
    fit: Fit,
}

impl Track {
    /// Folds in a sample measured at `t` (CLOCK_MONOTONIC ns) at `p` (m), its velocity timed on the same clock. A
    /// sample not newer than the last one changes nothing and returns false.
    pub fn update(&mut self, t: u64, p: DVec3, cfg: &Prediction) -> bool {
        self.update_timed(t, t, p, cfg)
    }

    /// Folds in a sample measured at `t` (CLOCK_MONOTONIC ns, for its age and the prediction) and at `clock_ns` on
    /// the mocap system's own clock (for its spacing from the previous sample, and so the velocity) at `p` (m). A
    /// step of that clock that is not forward or longer than a second (a restarted source, another clock) is
    /// replaced by the monotonic step. A sample not newer than the last one (on `t`) changes nothing and returns
    /// false.
    pub fn update_timed(&mut self, t: u64, clock_ns: u64, p: DVec3, cfg: &Prediction) -> bool {
        let Some((t0, p0)) = self.last else {
            self.restart(t, clock_ns, p);
            return true;
        };
        if t <= t0 {
            return false;
        }
        let mono = (t - t0) as f64 * 1e-9;
        let dt = match clock_ns.checked_sub(self.clock_ns) {
            Some(d) if d > 0 && d < 1_000_000_000 => d as f64 * 1e-9,
            _ => mono,
        };
        // A step under a millisecond is a repeated sample of a body the frame did not update, or jitter: judge
        // its apparent speed over a millisecond so it cannot look like a jump.
        let raw = (p - p0).length() / dt.max(1e-3);
        if !p.is_finite() || dt > 5.0 * cfg.tau_s || !raw.is_finite() || raw > cfg.max_speed {
            // A gap in tracking (the old fit says nothing about now), a tracking jump, or the obstacle put down
            // somewhere else: not a motion to extrapolate.
            self.restart(t, clock_ns, p);
            return true;
        }
        self.fit.add(dt, p, cfg.tau_s);
        self.last = Some((t, p));
        self.clock_ns = clock_ns;
        true
    }

    fn restart(&mut self, t: u64, clock_ns: u64, p: DVec3) {
        let mut fit = Fit::default();
        if p.is_finite() {
            fit.add(0.0, p, 1.0);
        }
        *self = Self {
            last: Some((t, p)),
            clock_ns,
            fit,
        };
    }

    /// Forgets the estimate (the body was lost: its motion from here is unknown).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Measurement time (ns) and position (m) of the last sample.
    pub fn last(&self) -> Option<(u64, DVec3)> {
        self.last
    }

    /// The estimated velocity before the deadband and the clamp, m/s: the fit's slope once the fit spans two time
    /// constants (fewer samples are too noisy to call motion), else zero.
    pub fn velocity(&self, cfg: &Prediction) -> DVec3 {
        if self.last.is_some() && self.fit.span >= 2.0 * cfg.tau_s {
            self.fit.slope()
        } else {
            DVec3::ZERO
        }
    }

    /// The velocity to predict with, m/s: zero with prediction off or before any sample, else the estimated
    /// velocity through the soft deadband and the clamp.
    pub fn predicted(&self, cfg: &Prediction) -> DVec3 {
        if cfg.enabled {
            effective_velocity(self.velocity(cfg), cfg)
        } else {
            DVec3::ZERO
        }
    }
}

/// The velocity used for prediction, m/s: zero at or below the deadband d, scaled from 0 at d to 2d at 2d (so the
/// speed is continuous in the estimate), unchanged above 2d, clamped to the maximum speed.
fn effective_velocity(v: DVec3, cfg: &Prediction) -> DVec3 {
    let speed = v.length();
    if !speed.is_finite() || speed <= cfg.deadband {
        return DVec3::ZERO;
    }
    let s = if speed < 2.0 * cfg.deadband {
        2.0 * (speed - cfg.deadband)
    } else {
        speed
    }
    .min(cfg.max_speed);
    v * (s / speed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand_distr::{Distribution, Normal};

    const CFG: Prediction = Prediction {
        enabled: true,
        tau_s: 0.02,
        deadband: 0.03,
        max_speed: 2.0,
    };

    /// Feeds samples every 1/120 s of p(t) and returns the effective velocity.
    fn track(p: impl Fn(f64) -> DVec3, n: usize) -> DVec3 {
        let mut track = Track::default();
        for k in 0..n {
            let t = 1_000_000_000 + (k as f64 / 120.0 * 1e9) as u64;
            assert!(track.update(t, p(k as f64 / 120.0), &CFG));
        }
        track.predicted(&CFG)
    }

    /// Samples of `p(t)` at `rate_hz` for `secs` with Gaussian noise of `sigma` m per axis (seeded): (t ns, p).
    fn noisy(
        p: impl Fn(f64) -> DVec3,
        rate_hz: f64,
        secs: f64,
        sigma: f64,
        seed: u64,
    ) -> Vec<(u64, DVec3)> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let n = Normal::new(0.0, sigma).unwrap();
        (0..(secs * rate_hz) as usize)
            .map(|k| {
                let t = k as f64 / rate_hz;
                let e = DVec3::new(n.sample(&mut rng), n.sample(&mut rng), n.sample(&mut rng));
                (1_000_000_000 + (t * 1e9) as u64, p(t) + e)
            })
            .collect()
    }

    /// Real-world noise of the simulated mocap (urcem-sim's NatNet default; real Motive 0.1–0.2 mm), m per axis.
    const SIGMA: f64 = 0.0002;

    #[test]
    fn a_steady_motion_is_estimated() {
        let v = track(|t| DVec3::new(0.4 - 0.2 * t, -0.586, 0.339), 60);
        assert!((v - DVec3::new(-0.2, 0.0, 0.0)).length() < 1e-9, "{v}");
    }

    #[test]
    fn noise_and_standing_still_predict_nothing() {
        // ±0.2 mm of alternating noise at 120 Hz is 5 cm/s raw; the fit's slope stays under the deadband.
        let v = track(
            |t| {
                DVec3::new(
                    if (t * 120.0).round() as i64 % 2 == 0 {
                        2e-4
                    } else {
                        -2e-4
                    },
                    0.0,
                    0.0,
                )
            },
            120,
        );
        assert_eq!(v, DVec3::ZERO);
    }

    #[test]
    fn a_jump_is_not_a_motion() {
        let v = track(
            |t| {
                if t < 0.25 {
                    DVec3::ZERO
                } else {
                    DVec3::new(0.5, 0.0, 0.0)
                }
            },
            31,
        );
        assert_eq!(v, DVec3::ZERO, "a 0.5 m jump in one frame");
    }

    #[test]
    fn a_gap_restarts_the_estimate() {
        let mut track = Track::default();
        for k in 0..30u64 {
            track.update(
                k * 8_333_333,
                DVec3::new(0.3 * k as f64 / 120.0, 0.0, 0.0),
                &CFG,
            );
        }
        assert!(track.predicted(&CFG).x > 0.29, "{}", track.predicted(&CFG));
        // 0.2 s later (10 τ) a sample: the fit restarts and predicts nothing until it spans 2 τ again.
        assert!(track.update(
            29 * 8_333_333 + 200_000_000,
            DVec3::new(0.2, 0.0, 0.0),
            &CFG
        ));
        assert_eq!(track.predicted(&CFG), DVec3::ZERO);
    }

    #[test]
    fn a_constant_velocity_obstacle_is_estimated_within_15_mm_s_from_100_ms_after_it_starts() {
        // Still for 1 s, then 0.2 m/s along x (as moving_obstacle's sphere): 240 Hz, 0.2 mm noise, 5 seeds.
        let start = |t: f64| DVec3::new(0.4 - 0.2 * (t - 1.0).max(0.0), -0.586, 0.339);
        for seed in 1..=5 {
            let mut track = Track::default();
            let mut worst: f64 = 0.0;
            for (t, p) in noisy(start, 240.0, 3.0, SIGMA, seed) {
                track.update(t, p, &CFG);
                let since = t as f64 * 1e-9 - 2.0;
                if since >= 0.1 {
                    let v = track.predicted(&CFG);
                    worst = worst.max((v - DVec3::new(-0.2, 0.0, 0.0)).length());
                }
            }
            assert!(worst < 0.015, "seed {seed}: off by up to {worst} m/s");
        }
    }

    #[test]
    fn a_constant_velocity_obstacle_is_estimated_at_half_speed_within_40_ms() {
        // The response to a start: at least half the speed 40 ms after it (2 τ), without noise.
        let mut track = Track::default();
        for k in 0..(1.04 * 240.0) as u64 {
            let t = k as f64 / 240.0;
            track.update(
                1_000_000_000 + (t * 1e9) as u64,
                DVec3::new(0.2 * (t - 1.0).max(0.0), 0.0, 0.0),
                &CFG,
            );
        }
        let v = track.predicted(&CFG);
        assert!(v.x > 0.1, "{v}");
    }

    #[test]
    fn a_still_noisy_obstacle_stays_below_20_mm_s_and_predicts_nothing() {
        // 0.2 mm per axis (urcem-sim's NatNet noise) at 120 and 240 Hz for 60 s: the estimate stays below 20 mm/s
        // (the deadband is 30 mm/s) and the prediction is exactly zero.
        for (rate, seed) in [(240.0, 1), (240.0, 2), (120.0, 3)] {
            let mut track = Track::default();
            let mut max: f64 = 0.0;
            for (t, p) in noisy(|_| DVec3::new(0.1, -0.5, 0.3), rate, 60.0, SIGMA, seed) {
                track.update(t, p, &CFG);
                max = max.max(track.velocity(&CFG).length());
                assert_eq!(track.predicted(&CFG), DVec3::ZERO, "{rate} Hz at {t} ns");
            }
            assert!(max < 0.02, "{rate} Hz: {max} m/s");
        }
    }

    #[test]
    fn the_deadband_is_soft_and_takes_nothing_off_a_real_speed() {
        let at = |s: f64| effective_velocity(DVec3::new(s, 0.0, 0.0), &CFG).x;
        assert_eq!(at(0.2), 0.2);
        assert_eq!(at(0.06), 0.06);
        assert!((at(0.045) - 0.03).abs() < 1e-12, "{}", at(0.045));
        assert_eq!(at(0.03), 0.0);
        assert_eq!(at(0.01), 0.0);
        assert_eq!(at(5.0), 2.0, "clamped");
        // continuous and monotonic across the band
        let mut prev = 0.0;
        for k in 0..=100 {
            let s = at(0.02 + 0.0005 * k as f64);
            assert!(s >= prev);
            prev = s;
        }
    }

    #[test]
    fn receive_stalls_are_timed_out_by_the_mocap_clock() {
        // 0.2 m/s sampled at 240 Hz on the mocap clock, but received in bursts (a loaded machine): every 0.1 s
        // five frames arrive together, 0.05 ms apart. On the mocap clock the estimate stays exact; on the receive
        // clock alone it is thrown off.
        let mut timed = Track::default();
        let mut received = Track::default();
        let mut worst_received: f64 = 0.0;
        for k in 0..480u64 {
            let clock = k * 4_166_667;
            let recv = match k % 24 {
                j @ 19..=23 => (k - j + 23) * 4_166_667 + (j - 19) * 50_000,
                _ => clock,
            } + 2_000_000;
            let p = DVec3::new(0.2 * clock as f64 * 1e-9, 0.0, 0.0);
            assert!(timed.update_timed(recv, clock, p, &CFG));
            assert!(received.update(recv, p, &CFG));
            if k > 24 {
                let v = timed.predicted(&CFG);
                assert!((v.x - 0.2).abs() < 1e-6, "{k}: {v}");
                worst_received = worst_received.max((received.predicted(&CFG).x - 0.2).abs());
            }
        }
        assert!(
            worst_received > 0.03,
            "receive clock: off by {worst_received} m/s at worst"
        );
    }

    #[test]
    fn an_older_or_repeated_sample_changes_nothing() {
        let mut track = Track::default();
        assert!(track.update(10, DVec3::ZERO, &CFG));
        let before = track;
        assert!(!track.update(10, DVec3::X, &CFG));
        assert!(!track.update(5, DVec3::X, &CFG));
        assert_eq!(track, before);
    }

    #[test]
    fn the_prediction_is_off_when_disabled() {
        let cfg = Prediction {
            enabled: false,
            ..CFG
        };
        let mut track = Track::default();
        for k in 0..60u64 {
            track.update(
                k * 8_333_333,
                DVec3::new(0.3 * k as f64 / 120.0, 0.0, 0.0),
                &cfg,
            );
        }
        assert_eq!(track.predicted(&cfg), DVec3::ZERO);
        assert!(track.velocity(&cfg).x > 0.29);
    }
}
