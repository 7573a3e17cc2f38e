//! Obstacle motion from mocap samples: a filtered finite-difference velocity with a deadband for noise and a
//! jump rule, used by urcem-planner to predict obstacles over the horizon and by `urcem demo`'s monitor to judge
//! when an obstacle enters a plan (the same estimate, so both agree on what is moving).

use glam::DVec3;

/// How obstacle velocities are estimated from mocap and used for prediction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Predict obstacle motion at all (else every obstacle is static at its last measured pose).
    pub enabled: bool,
    /// Time constant of the velocity filter, s.
    pub tau_s: f64,
    /// Speeds below this are treated as standing still (measurement noise), m/s; faster ones are reduced by it.
    pub deadband: f64,
    /// Apparent speeds above this are tracking jumps, not motion (the estimate restarts), m/s.
    pub max_speed: f64,
}

impl Default for Prediction {
    /// urcem-planner's defaults: on, τ = 60 ms, deadband 0.03 m/s, jumps above 2 m/s.
    fn default() -> Self {
        Self {
            enabled: true,
            tau_s: 0.06,
            deadband: 0.03,
            max_speed: 2.0,
        }
    }
}

/// The motion estimate of one tracked obstacle: its last sample and its filtered velocity.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Track {
    /// Measurement time (CLOCK_MONOTONIC ns) and position (m) of the last sample folded in.
    last: Option<(u64, DVec3)>,
    /// Filtered velocity, m/s.
    velocity: DVec3,
}

impl Track {
    /// Folds in a sample measured at `t` (ns) at `p` (m). A sample not newer than the last one changes nothing and
    /// returns false.
    pub fn update(&mut self, t: u64, p: DVec3, cfg: &Prediction) -> bool {
        if self.last.is_some_and(|(t0, _)| t <= t0) {
            return false;
        }
        self.velocity = filter_velocity(self.last, self.velocity, t, p, cfg);
        self.last = Some((t, p));
        true
    }

    /// Forgets the estimate (the body was lost: its motion from here is unknown).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Measurement time (ns) and position (m) of the last sample.
    pub fn last(&self) -> Option<(u64, DVec3)> {
        self.last
    }

    /// The velocity to predict with, m/s: zero with prediction off or before any sample, else the filtered
    /// velocity with the deadband taken off and the clamp applied.
    pub fn predicted(&self, cfg: &Prediction) -> DVec3 {
        if cfg.enabled && self.last.is_some() {
            effective_velocity(self.velocity, cfg)
        } else {
            DVec3::ZERO
        }
    }
}

/// First-order filter of the finite-difference velocity, m/s.
fn filter_velocity(
    last: Option<(u64, DVec3)>,
    v: DVec3,
    t: u64,
    p: DVec3,
    cfg: &Prediction,
) -> DVec3 {
    let Some((t0, p0)) = last else {
        return DVec3::ZERO;
    };
    let dt = t.saturating_sub(t0) as f64 * 1e-9;
    if dt <= 0.0 {
        return v;
    }
    if dt > 5.0 * cfg.tau_s {
        // A gap in tracking: the old estimate says nothing about now.
        return DVec3::ZERO;
    }
    let raw = (p - p0) / dt;
    if !raw.is_finite() || raw.length() > cfg.max_speed {
        // A tracking jump, or the obstacle put down somewhere else: not a motion to extrapolate.
        return DVec3::ZERO;
    }
    let alpha = 1.0 - (-dt / cfg.tau_s).exp();
    let f = v + (raw - v) * alpha;
    if f.is_finite() { f } else { DVec3::ZERO }
}

/// The velocity used for prediction: the filtered one with the deadband taken off and the clamp applied, m/s.
fn effective_velocity(v: DVec3, cfg: &Prediction) -> DVec3 {
    let speed = v.length();
    if !speed.is_finite() || speed <= cfg.deadband {
        return DVec3::ZERO;
    }
    let s = (speed - cfg.deadband).min(cfg.max_speed);
    v * (s / speed)
}

#[cfg(test)]
mod tests {
    use super::*;

    const CFG: Prediction = Prediction {
        enabled: true,
        tau_s: 0.06,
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

    #[test]
    fn a_steady_motion_is_estimated() {
        let v = track(|t| DVec3::new(0.4 - 0.2 * t, -0.586, 0.339), 60);
        assert!(
            (v - DVec3::new(-0.2 + 0.03, 0.0, 0.0)).length() < 2e-3,
            "{v}"
        );
    }

    #[test]
    fn noise_and_standing_still_predict_nothing() {
        // ±0.2 mm of alternating noise at 120 Hz is 5 cm/s raw; filtered it stays under the deadband.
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
        let v = filter_velocity(
            Some((0, DVec3::ZERO)),
            DVec3::new(0.3, 0.0, 0.0),
            1_000_000_000,
            DVec3::new(0.01, 0.0, 0.0),
            &CFG,
        );
        assert_eq!(v, DVec3::ZERO);
    }
}
