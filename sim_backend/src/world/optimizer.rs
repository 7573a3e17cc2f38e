//! Which sampling optimizer the planner runs (`[planner] method`) and the parameters of the two alternatives to the
//! thesis' CEM (`[planner.icem]`, `[planner.mppi]`). The planner crate implements them (`planner::icem`,
//! `planner::mppi`); their defaults and allowed ranges live here, once, so the scene loader and the planner's own
//! configuration check agree. The equations are in ARCHITECTURE.md ("Optimizers").

use serde::Deserialize;

/// The sampling optimizer over the Bernstein free coefficients.
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq, Hash)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The thesis' cross-entropy method (elite-weighted mean and full covariance, smoothed).
    #[default]
    Cem,
    /// iCEM (Pinneri et al. 2020): colored noise, elites kept across iterations and ticks, decaying population.
    Icem,
    /// MPPI as in STORM (Bhardwaj et al. 2021): exponentiated-cost weights over all samples.
    Mppi,
}

impl Method {
    /// Every method, in the order the benchmarks list them.
    pub const ALL: [Method; 3] = [Method::Cem, Method::Icem, Method::Mppi];

    /// The name used in scenes and on command lines.
    pub fn name(self) -> &'static str {
        match self {
            Method::Cem => "cem",
            Method::Icem => "icem",
            Method::Mppi => "mppi",
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A method name that is not one of [`Method::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown planner method `{0}`: expected one of cem, icem, mppi")]
pub struct UnknownMethod(pub String);

impl std::str::FromStr for Method {
    type Err = UnknownMethod;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| UnknownMethod(s.to_string()))
    }
}

use shm_types::ConfigError;

/// `Ok` if `ok`, else the [`ConfigError`] naming the key inside its section (e.g. `beta`; the scene loader puts
/// the section and the file on it).
fn check(
    ok: bool,
    key: &'static str,
    value: f64,
    allowed: &'static str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::value(key, value, allowed))
    }
}

/// iCEM parameters (`[planner.icem]`, all optional). The population N is `[planner] batch`, the elite count
/// K = round(elite·N), the initial standard deviation √sigma_init of the planner; these are iCEM's own.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct IcemParams {
    /// Colored-noise exponent β: the noise along each joint's free coefficients has a power spectrum ∝ 1/f^β
    /// (0 = white). The authors' settings use 0.25–3.5 per environment; on position control points (already
    /// smooth) with one iteration per tick, β ≥ 1 stalled short of collision_avoidance's second goal (see
    /// ARCHITECTURE.md), so the default is their smallest, 0.25. Range [0, 5].
    pub beta: f64,
    /// Fraction ξ of the elites kept: the best ⌊ξK⌋ of an iteration's elites join the next iteration's selection,
    /// and those of a tick's last iteration are shifted to the next tick and evaluated again. Range [0, 1].
    pub keep_elites: f64,
    /// Population decay γ: iteration i evaluates N_i = max(⌊N_{i−1}/γ⌋, 2K) samples. Range [1, 10] (1 = none).
    pub decay: f64,
    /// Momentum α of the mean and standard deviation: μ ← α·μ + (1−α)·mean(elites). Range [0, 1).
    pub momentum: f64,
}

impl Default for IcemParams {
    fn default() -> Self {
        Self {
            beta: 0.25,
            keep_elites: 0.3,
            decay: 1.25,
            momentum: 0.1,
        }
    }
}

impl IcemParams {
    /// Checks every range (the error names the key inside `[planner.icem]`).
    pub fn check(&self) -> Result<(), ConfigError> {
        check(
            (0.0..=5.0).contains(&self.beta),
            "beta",
            self.beta,
            "[0, 5]",
        )?;
        check(
            (0.0..=1.0).contains(&self.keep_elites),
            "keep_elites",
            self.keep_elites,
            "[0, 1]",
        )?;
        check(
            (1.0..=10.0).contains(&self.decay),
            "decay",
            self.decay,
            "[1, 10]",
        )?;
        check(
            (0.0..1.0).contains(&self.momentum),
            "momentum",
            self.momentum,
            "[0, 1)",
        )
    }
}

/// How MPPI adapts its covariance.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum CovarianceUpdate {
    /// Never: Σ stays sigma_init·I.
    Fixed,
    /// One variance per free coefficient (STORM's default is diagonal, one variance per action dimension).
    Diagonal,
    /// The full 36×36 weighted covariance.
    Full,
}

/// MPPI parameters (`[planner.mppi]`, all optional). The samples per iteration are `[planner] batch`, the initial
/// covariance sigma_init·I of the planner. Defaults from STORM's Franka reacher configuration where the quantity
/// is the same (step sizes, keeping the best); the temperature and κ are in our cost and coefficient units.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct MppiParams {
    /// Temperature λ of the weights w_i ∝ exp(−(C_i − C_min)/λ), in cost units (0.2: an effective sample size
    /// of ~300 of 1000 at the start of collision_avoidance). Range (0, 1e6].
    pub lambda: f64,
    /// Step size α_μ of the mean. Range (0, 1].
    pub step_mean: f64,
    /// Step size α_Σ of the covariance (with `covariance` not `fixed`). Range [0, 1].
    pub step_cov: f64,
    /// Covariance adaptation.
    pub covariance: CovarianceUpdate,
    /// κ (rad²) added to Σ's diagonal at every warm start, so the covariance cannot collapse. Range [0, 1].
    pub kappa: f64,
    /// Evaluate the best sample so far again in every iteration (shifted to the new window on a new tick).
    pub keep_best: bool,
}

impl Default for MppiParams {
    fn default() -> Self {
        Self {
            lambda: 0.2,
            step_mean: 0.98,
            step_cov: 0.7,
            covariance: CovarianceUpdate::Diagonal,
            kappa: 0.005,
            keep_best: true,
        }
    }
}

impl MppiParams {
    /// Checks every range (the error names the key inside `[planner.mppi]`).
    pub fn check(&self) -> Result<(), ConfigError> {
        check(
            self.lambda > 0.0 && self.lambda <= 1e6,
            "lambda",
            self.lambda,
            "(0, 1e6]",
        )?;
        check(
            self.step_mean > 0.0 && self.step_mean <= 1.0,
            "step_mean",
            self.step_mean,
            "(0, 1]",
        )?;
        check(
            (0.0..=1.0).contains(&self.step_cov),
            "step_cov",
            self.step_cov,
            "[0, 1]",
        )?;
        check(
            (0.0..=1.0).contains(&self.kappa),
            "kappa",
            self.kappa,
            "[0, 1]",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn method_names_round_trip_and_unknown_names_list_the_allowed_ones() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>(), Ok(m));
        }
        let e = "cma".parse::<Method>().unwrap_err().to_string();
        assert!(e.contains("`cma`") && e.contains("cem, icem, mppi"), "{e}");
    }

    #[test]
    fn defaults_are_in_range_and_nan_is_not() {
        IcemParams::default().check().unwrap();
        MppiParams::default().check().unwrap();
        let p = IcemParams {
            beta: f64::NAN,
            ..Default::default()
        };
        assert_eq!(p.check().unwrap_err().key.as_deref(), Some("beta"));
        let p = IcemParams {
            momentum: 1.0,
            ..Default::default()
        };
        assert_eq!(p.check().unwrap_err().key.as_deref(), Some("momentum"));
        let p = MppiParams {
            lambda: 0.0,
            ..Default::default()
        };
        assert_eq!(p.check().unwrap_err().key.as_deref(), Some("lambda"));
    }
}
