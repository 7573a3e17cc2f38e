//! `urcem-servo`'s configuration: typed TOML, unknown keys refused, validated once at start-up.
//!
//! Errors name the file, the key and the allowed range. See `config/servo.toml` for a commented example.

use std::path::Path;

use serde::Deserialize;
use shm_types::DOF;

use crate::filter::Limits;
use crate::tick::TickConfig;

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoConfig {
    /// The robot (or urcem-sim) and how to talk to it.
    pub robot: RobotConfig,
    /// The tick's parameters.
    #[serde(default)]
    pub servo: ServoParams,
    /// The safety filter's limits.
    pub limits: LimitsConfig,
    /// Shared memory.
    #[serde(default)]
    pub ipc: IpcConfig,
    /// Scheduling of the loop thread.
    #[serde(default)]
    pub realtime: RealtimeConfig,
    /// Plausibility checks of the robot state.
    #[serde(default)]
    pub plausibility: PlausibilityParams,
    /// Faults, acknowledgements, operator commands.
    #[serde(default)]
    pub safety: SafetyParams,
}

/// `[robot]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Host name or IP address of the controller.
    pub host: String,
    /// RTDE port.
    #[serde(default = "d_rtde_port")]
    pub rtde_port: u16,
    /// Secondary-interface port the control program is uploaded to.
    #[serde(default = "d_script_port")]
    pub script_port: u16,
    /// Dashboard server port.
    #[serde(default = "d_dashboard_port")]
    pub dashboard_port: u16,
    /// First RTDE register of the control program's protocol: 0 or 24.
    #[serde(default = "d_register_base")]
    pub register_base: u32,
    /// RTDE output frequency requested, Hz (125 for CB3, up to 500 for e-Series).
    #[serde(default = "d_rtde_hz")]
    pub rtde_frequency_hz: f64,
    /// Timeout for connecting and each handshake step, ms.
    #[serde(default = "d_connect_timeout_ms")]
    pub connect_timeout_ms: u64,
    /// Robot state older than this counts as a lost connection, ms.
    #[serde(default = "d_state_timeout_ms")]
    pub state_timeout_ms: u64,
    /// Pause between reconnection attempts, ms.
    #[serde(default = "d_reconnect_ms")]
    pub reconnect_interval_ms: u64,
    /// Waiting for runtime_state PLAYING after the upload, ms.
    #[serde(default = "d_playing_timeout_ms")]
    pub playing_timeout_ms: u64,
    /// Unlock a protective stop through the dashboard on our own (after `protective_stop_unlock_delay_ms`), instead
    /// of waiting for the operator. Off by default. Resuming motion still needs an acknowledgement (or
    /// `safety.auto_resume`).
    #[serde(default)]
    pub auto_unlock_protective_stop: bool,
    /// The controller refuses to unlock a protective stop earlier than 5 s after it began; the servo asks this long
    /// after, ms.
    #[serde(default = "d_unlock_delay_ms")]
    pub protective_stop_unlock_delay_ms: u64,
}

fn d_rtde_port() -> u16 {
    30004
}
fn d_script_port() -> u16 {
    30002
}
fn d_dashboard_port() -> u16 {
    29999
}
fn d_register_base() -> u32 {
    24
}
fn d_rtde_hz() -> f64 {
    500.0
}
fn d_connect_timeout_ms() -> u64 {
    2000
}
fn d_state_timeout_ms() -> u64 {
    50
}
fn d_reconnect_ms() -> u64 {
    500
}
fn d_playing_timeout_ms() -> u64 {
    5000
}
fn d_unlock_delay_ms() -> u64 {
    5500
}

/// `[servo]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoParams {
    /// Loop rate, Hz.
    #[serde(default = "d_rate")]
    pub rate_hz: f64,
    /// A segment planned from a state older than this when it arrives is rejected, ms.
    #[serde(default = "d_stale_ms")]
    pub stale_ms: f64,
    /// The arm is off the plan beyond this position error on any joint, rad.
    #[serde(default = "d_off_plan")]
    pub off_plan_tol_rad: f64,
    /// Largest jump between the current command and a new segment, in ticks' worth of a_max.
    #[serde(default = "d_continuity")]
    pub continuity_ticks: f64,
    /// A segment's last velocity must be within this of zero, rad/s.
    #[serde(default = "d_end_rest")]
    pub end_rest_tol: f64,
    /// Relative slack on a segment's own limit checks.
    #[serde(default = "d_slack")]
    pub limit_slack: f64,
    /// Acceleration sent with each command (speedj `a`), rad/s²; default the largest a_max.
    #[serde(default)]
    pub command_acceleration: Option<f64>,
}

fn d_rate() -> f64 {
    125.0
}
fn d_stale_ms() -> f64 {
    50.0
}
fn d_off_plan() -> f64 {
    0.05
}
fn d_continuity() -> f64 {
    2.0
}
fn d_end_rest() -> f64 {
    1e-3
}
fn d_slack() -> f64 {
    0.02
}

impl Default for ServoParams {
    fn default() -> Self {
        Self {
            rate_hz: d_rate(),
            stale_ms: d_stale_ms(),
            off_plan_tol_rad: d_off_plan(),
            continuity_ticks: d_continuity(),
            end_rest_tol: d_end_rest(),
            limit_slack: d_slack(),
            command_acceleration: None,
        }
    }
}

/// `[limits]`, per joint: each exactly 6 numbers.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    /// rad/s.
    #[serde(deserialize_with = "shm_types::exact::array")]
    pub v_max: [f64; DOF],
    /// rad/s².
    #[serde(deserialize_with = "shm_types::exact::array")]
    pub a_max: [f64; DOF],
    /// rad/s³.
    #[serde(deserialize_with = "shm_types::exact::array")]
    pub j_max: [f64; DOF],
    /// rad.
    #[serde(deserialize_with = "shm_types::exact::array")]
    pub q_min: [f64; DOF],
    /// rad.
    #[serde(deserialize_with = "shm_types::exact::array")]
    pub q_max: [f64; DOF],
}

/// `[plausibility]`: when the robot's state is not believable (see [`crate::plausibility`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlausibilityParams {
    /// Consistency window, ms (a whole number of servo periods, at most 64 of them).
    pub window_ms: f64,
    /// Largest |Δq − ∫ measured qd| over the window, rad.
    pub velocity_tol_rad: f64,
    /// Largest |Δq − ∫ commanded qd| over the window while commanding, rad.
    pub command_tol_rad: f64,
    /// Largest plausible joint speed between two packages, rad/s.
    pub max_joint_speed: f64,
    /// Added to the jump bound, rad.
    pub jump_tol_rad: f64,
    /// New packages with an unchanged controller timestamp before it counts as stalled.
    pub timestamp_stall_ticks: u32,
    /// Measured q may lie this far outside `[limits]`, rad.
    pub limit_margin_rad: f64,
    /// Largest |actual_q − target_q|, rad.
    pub target_tol_rad: f64,
}

impl Default for PlausibilityParams {
    fn default() -> Self {
        let d = crate::plausibility::PlausibilityConfig::default();
        Self {
            window_ms: 200.0,
            velocity_tol_rad: d.velocity_tol_rad,
            command_tol_rad: d.command_tol_rad,
            max_joint_speed: d.max_joint_speed,
            jump_tol_rad: d.jump_tol_rad,
            timestamp_stall_ticks: d.timestamp_stall_ticks,
            limit_margin_rad: d.limit_margin_rad,
            target_tol_rad: d.target_tol_rad,
        }
    }
}

/// `[safety]`: latched faults and operator commands.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyParams {
    /// Resume by itself once a fault's cause is gone. Simulators only; off on a real arm.
    pub auto_resume: bool,
    /// On `urcem ack` during a protective stop, unlock it over the dashboard once the controller allows it.
    pub unlock_on_ack: bool,
    /// An acknowledgement that waits for the unlock or the control program gives up after this, ms.
    pub ack_timeout_ms: u64,
    /// Operator commands older than this on arrival are ignored, ms.
    pub operator_command_max_age_ms: u64,
    /// Every start of the process waits for `urcem ack` before the arm moves (on in servo.toml: a servo that
    /// systemd restarts after a crash does not resume by itself).
    pub ack_at_start: bool,
}

impl Default for SafetyParams {
    fn default() -> Self {
        Self {
            auto_resume: false,
            unlock_on_ack: true,
            ack_timeout_ms: 15_000,
            operator_command_max_age_ms: 2_000,
            ack_at_start: false,
        }
    }
}

/// `[ipc]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IpcConfig {
    /// iceoryx2 domain (service-name prefix).
    #[serde(default = "d_domain")]
    pub domain: String,
}

fn d_domain() -> String {
    shm_types::ipc::Domain::DEFAULT.to_string()
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self { domain: d_domain() }
    }
}

/// `[realtime]`.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority of the loop thread, 1–99; 0 keeps the default scheduler.
    #[serde(default)]
    pub fifo_priority: i32,
    /// CPU to pin the loop thread to.
    #[serde(default)]
    pub cpu: Option<usize>,
    /// Lock all memory (mlockall) so page faults cannot stall the loop.
    #[serde(default)]
    pub mlockall: bool,
}

/// A config that cannot be used: the one config error of every loader (file, key, found, allowed).
pub use shm_types::{ConfigError, ConfigErrorKind};

impl ServoConfig {
    /// Reads, parses and validates `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = shm_types::config_error::read(path)?;
        Self::from_toml(&text, path)
    }

    /// Parses and validates TOML text; `file` names it in errors.
    pub fn from_toml(text: &str, file: &Path) -> Result<Self, ConfigError> {
        let cfg: Self = shm_types::config_error::parse_toml(Some(file), text)?;
        cfg.validate(file)?;
        Ok(cfg)
    }

    /// Checks every value's range.
    pub fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        let range = |key: String, value: String, allowed: &'static str| {
            ConfigError::value(key, value, allowed).in_file(file)
        };
        let r = &self.robot;
        if r.host.trim().is_empty() {
            return Err(range(
                "robot.host".into(),
                format!("{:?}", r.host),
                "a host name or IP address",
            ));
        }
        if r.register_base != 0 && r.register_base != 24 {
            return Err(range(
                "robot.register_base".into(),
                r.register_base.to_string(),
                "0 or 24",
            ));
        }
        if !(1.0..=500.0).contains(&r.rtde_frequency_hz) {
            return Err(range(
                "robot.rtde_frequency_hz".into(),
                r.rtde_frequency_hz.to_string(),
                "1 to 500 Hz",
            ));
        }
        for (key, v, lo, hi, allowed) in [
            (
                "robot.connect_timeout_ms",
                r.connect_timeout_ms,
                1,
                60_000,
                "1 to 60000 ms",
            ),
            (
                "robot.state_timeout_ms",
                r.state_timeout_ms,
                1,
                1000,
                "1 to 1000 ms",
            ),
            (
                "robot.reconnect_interval_ms",
                r.reconnect_interval_ms,
                1,
                60_000,
                "1 to 60000 ms",
            ),
            (
                "robot.playing_timeout_ms",
                r.playing_timeout_ms,
                1,
                120_000,
                "1 to 120000 ms",
            ),
        ] {
            if !(lo..=hi).contains(&v) {
                return Err(range(key.into(), v.to_string(), allowed));
            }
        }
        let s = &self.servo;
        for (key, v, lo, hi, allowed) in [
            ("servo.rate_hz", s.rate_hz, 1.0, 1000.0, "1 to 1000 Hz"),
            ("servo.stale_ms", s.stale_ms, 1.0, 1000.0, "1 to 1000 ms"),
            (
                "servo.off_plan_tol_rad",
                s.off_plan_tol_rad,
                1e-4,
                1.0,
                "1e-4 to 1 rad",
            ),
            (
                "servo.continuity_ticks",
                s.continuity_ticks,
                1.0,
                100.0,
                "1 to 100",
            ),
            (
                "servo.end_rest_tol",
                s.end_rest_tol,
                0.0,
                0.1,
                "0 to 0.1 rad/s",
            ),
            ("servo.limit_slack", s.limit_slack, 0.0, 0.5, "0 to 0.5"),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(range(key.into(), v.to_string(), allowed));
            }
        }
        if let Some(a) = s.command_acceleration
            && !(a.is_finite() && a > 0.0 && a <= 40.0)
        {
            return Err(range(
                "servo.command_acceleration".into(),
                a.to_string(),
                "0 < a ≤ 40 rad/s²",
            ));
        }
        let l = &self.limits;
        for j in 0..DOF {
            for (name, v, lo, hi, allowed) in [
                ("v_max", l.v_max[j], 1e-3, 4.0, "0.001 to 4 rad/s"),
                ("a_max", l.a_max[j], 1e-3, 40.0, "0.001 to 40 rad/s²"),
                ("j_max", l.j_max[j], 1e-2, 10_000.0, "0.01 to 10000 rad/s³"),
                (
                    "q_min",
                    l.q_min[j],
                    -7.0,
                    7.0,
                    "-7 to 7 rad (±2π and a bit)",
                ),
                (
                    "q_max",
                    l.q_max[j],
                    -7.0,
                    7.0,
                    "-7 to 7 rad (±2π and a bit)",
                ),
            ] {
                if !(v.is_finite() && (lo..=hi).contains(&v)) {
                    return Err(range(format!("limits.{name}[{j}]"), v.to_string(), allowed));
                }
            }
            if l.q_min[j] >= l.q_max[j] {
                return Err(range(
                    format!("limits.q_max[{j}]"),
                    format!("{} (q_min {})", l.q_max[j], l.q_min[j]),
                    "greater than limits.q_min of the same joint",
                ));
            }
        }
        let p = &self.plausibility;
        for (key, v, lo, hi, allowed) in [
            (
                "plausibility.window_ms",
                p.window_ms,
                1.0,
                1000.0,
                "1 to 1000 ms (at most 64 servo periods)",
            ),
            (
                "plausibility.velocity_tol_rad",
                p.velocity_tol_rad,
                1e-4,
                0.5,
                "1e-4 to 0.5 rad",
            ),
            (
                "plausibility.command_tol_rad",
                p.command_tol_rad,
                1e-3,
                1.0,
                "1e-3 to 1 rad",
            ),
            (
                "plausibility.max_joint_speed",
                p.max_joint_speed,
                0.1,
                10.0,
                "0.1 to 10 rad/s",
            ),
            (
                "plausibility.jump_tol_rad",
                p.jump_tol_rad,
                0.0,
                0.5,
                "0 to 0.5 rad",
            ),
            (
                "plausibility.limit_margin_rad",
                p.limit_margin_rad,
                0.0,
                0.5,
                "0 to 0.5 rad",
            ),
            (
                "plausibility.target_tol_rad",
                p.target_tol_rad,
                1e-3,
                1.0,
                "1e-3 to 1 rad",
            ),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(range(key.into(), v.to_string(), allowed));
            }
        }
        let window_ticks = (p.window_ms * 1e6 / self.period_ns() as f64).round();
        if !(1.0..=crate::plausibility::MAX_WINDOW as f64).contains(&window_ticks) {
            return Err(range(
                "plausibility.window_ms".into(),
                p.window_ms.to_string(),
                "1 to 64 servo periods (at 125 Hz: 8 to 512 ms)",
            ));
        }
        if !(1..=1000).contains(&p.timestamp_stall_ticks) {
            return Err(range(
                "plausibility.timestamp_stall_ticks".into(),
                p.timestamp_stall_ticks.to_string(),
                "1 to 1000",
            ));
        }
        let sf = &self.safety;
        for (key, v, lo, hi, allowed) in [
            (
                "safety.ack_timeout_ms",
                sf.ack_timeout_ms,
                100,
                600_000,
                "100 to 600000 ms",
            ),
            (
                "safety.operator_command_max_age_ms",
                sf.operator_command_max_age_ms,
                10,
                60_000,
                "10 to 60000 ms",
            ),
            (
                "robot.protective_stop_unlock_delay_ms",
                self.robot.protective_stop_unlock_delay_ms,
                0,
                60_000,
                "0 to 60000 ms (UR controllers refuse an unlock within 5000 ms of the stop)",
            ),
        ] {
            if !(lo..=hi).contains(&v) {
                return Err(range(key.into(), v.to_string(), allowed));
            }
        }
        if let Err(e) = shm_types::ipc::Domain::new(&self.ipc.domain) {
            let _ = e;
            return Err(range(
                "ipc.domain".into(),
                format!("{:?}", self.ipc.domain),
                shm_types::ipc::Domain::ALLOWED,
            ));
        }
        let rt = &self.realtime;
        if !(0..=99).contains(&rt.fifo_priority) {
            return Err(range(
                "realtime.fifo_priority".into(),
                rt.fifo_priority.to_string(),
                "0 (off) or 1 to 99",
            ));
        }
        if let Some(cpu) = rt.cpu
            && cpu >= libc::CPU_SETSIZE as usize
        {
            return Err(range(
                "realtime.cpu".into(),
                cpu.to_string(),
                "a CPU index below CPU_SETSIZE",
            ));
        }
        Ok(())
    }

    /// Servo period, ns.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.servo.rate_hz).round() as u64
    }

    /// The filter limits.
    pub fn limits(&self) -> Limits {
        let l = &self.limits;
        Limits {
            v_max: l.v_max,
            a_max: l.a_max,
            j_max: l.j_max,
            q_min: l.q_min,
            q_max: l.q_max,
        }
    }

    /// The tick's parameters.
    pub fn tick_config(&self) -> TickConfig {
        let a_lead = self.limits.a_max.iter().cloned().fold(0.0, f64::max);
        TickConfig {
            period_ns: self.period_ns(),
            limits: self.limits(),
            stale_ns: (self.servo.stale_ms * 1e6) as u64,
            off_plan_tol_rad: self.servo.off_plan_tol_rad,
            continuity_ticks: self.servo.continuity_ticks,
            end_rest_tol: self.servo.end_rest_tol,
            limit_slack: self.servo.limit_slack,
            state_timeout_ns: self.robot.state_timeout_ms * 1_000_000,
            command_acceleration: self.servo.command_acceleration.unwrap_or(a_lead),
            plausibility: self.plausibility_config(),
            safety: crate::tick::SafetyConfig {
                auto_resume: self.safety.auto_resume,
                unlock_on_ack: self.safety.unlock_on_ack,
                unlock_delay_ns: self.robot.protective_stop_unlock_delay_ms * 1_000_000,
                ack_timeout_ns: self.safety.ack_timeout_ms * 1_000_000,
                operator_max_age_ns: self.safety.operator_command_max_age_ms * 1_000_000,
                ack_at_start: self.safety.ack_at_start,
            },
        }
    }

    /// The plausibility thresholds for the tick.
    pub fn plausibility_config(&self) -> crate::plausibility::PlausibilityConfig {
        let p = &self.plausibility;
        crate::plausibility::PlausibilityConfig {
            window_ticks: ((p.window_ms * 1e6 / self.period_ns() as f64).round() as usize)
                .clamp(1, crate::plausibility::MAX_WINDOW),
            velocity_tol_rad: p.velocity_tol_rad,
            command_tol_rad: p.command_tol_rad,
            max_joint_speed: p.max_joint_speed,
            jump_tol_rad: p.jump_tol_rad,
            timestamp_stall_ticks: p.timestamp_stall_ticks,
            limit_margin_rad: p.limit_margin_rad,
            target_tol_rad: p.target_tol_rad,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[robot]
host = "127.0.0.1"
register_base = 24

[limits]
v_max = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
a_max = [2.0, 2.0, 2.0, 2.0, 2.0, 2.0]
j_max = [40.0, 40.0, 40.0, 40.0, 40.0, 40.0]
q_min = [-6.2, -6.2, -3.1, -6.2, -6.2, -6.2]
q_max = [6.2, 6.2, 3.1, 6.2, 6.2, 6.2]
"#;

    fn parse(text: &str) -> Result<ServoConfig, ConfigError> {
        ServoConfig::from_toml(text, Path::new("servo.toml"))
    }

    #[test]
    fn minimal_config_gets_defaults() {
        let c = parse(GOOD).unwrap();
        assert_eq!(c.period_ns(), 8_000_000);
        let t = c.tick_config();
        assert_eq!(t.stale_ns, 50_000_000);
        assert_eq!(t.command_acceleration, 2.0);
        assert_eq!(c.ipc.domain, "urcem");
        assert_eq!(c.realtime.fifo_priority, 0);
    }

    #[test]
    fn unknown_key_is_refused_naming_it() {
        let text = GOOD.replace(
            "register_base = 24",
            "register_base = 24\nregister_bsae = 0",
        );
        let e = parse(&text).unwrap_err().to_string();
        assert!(
            e.contains("servo.toml") && e.contains("register_bsae"),
            "{e}"
        );
    }

    #[test]
    fn out_of_range_names_file_key_and_range() {
        let text = GOOD.replace("register_base = 24", "register_base = 12");
        let e = parse(&text).unwrap_err().to_string();
        assert!(e.contains("servo.toml"), "{e}");
        assert!(e.contains("robot.register_base"), "{e}");
        assert!(e.contains("0 or 24"), "{e}");

        let text = GOOD.replace("a_max = [2.0, 2.0, 2.0", "a_max = [2.0, 2.0, -2.0");
        let e = parse(&text).unwrap_err().to_string();
        assert!(e.contains("limits.a_max[2]") && e.contains("rad/s²"), "{e}");

        let text = GOOD.replace("q_max = [6.2, 6.2, 3.1", "q_max = [6.2, 6.2, -3.5");
        let e = parse(&text).unwrap_err().to_string();
        assert!(e.contains("limits.q_max[2]"), "{e}");

        let text = format!("{GOOD}\n[realtime]\nfifo_priority = 120\n");
        let e = parse(&text).unwrap_err().to_string();
        assert!(
            e.contains("realtime.fifo_priority") && e.contains("1 to 99"),
            "{e}"
        );

        let text = format!("{GOOD}\n[ipc]\ndomain = \"has space\"\n");
        let e = parse(&text).unwrap_err().to_string();
        assert!(e.contains("ipc.domain"), "{e}");
    }

    #[test]
    fn errors_carry_file_key_found_and_allowed_as_fields() {
        let text = GOOD.replace("a_max = [2.0, 2.0, 2.0", "a_max = [2.0, 2.0, 99.0");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.kind, ConfigErrorKind::Value);
        assert_eq!(e.file.as_deref(), Some(Path::new("servo.toml")));
        assert_eq!(e.key.as_deref(), Some("limits.a_max[2]"));
        assert_eq!(e.found.as_deref(), Some("99"));
        assert_eq!(e.allowed.as_deref(), Some("0.001 to 40 rad/s²"));

        let text = GOOD.replace(
            "register_base = 24",
            "register_base = 24
register_bsae = 0",
        );
        let e = parse(&text).unwrap_err();
        assert_eq!(e.kind, ConfigErrorKind::UnknownKey);
        assert_eq!(e.file.as_deref(), Some(Path::new("servo.toml")));
        assert_eq!(e.key.as_deref(), Some("robot.register_bsae"));
        assert!(
            e.allowed.as_deref().unwrap().contains("`register_base`"),
            "{e:?}"
        );
        assert_eq!(e.line, Some(5));

        let e = ServoConfig::load(Path::new("/nonexistent/servo.toml")).unwrap_err();
        assert_eq!(e.kind, ConfigErrorKind::Read);
        assert_eq!(
            e.file.as_deref(),
            Some(Path::new("/nonexistent/servo.toml"))
        );
    }

    #[test]
    fn per_joint_arrays_of_seven_or_a_hundred_thousand_values_are_refused() {
        let text = GOOD.replace(
            "q_max = [6.2, 6.2, 3.1, 6.2, 6.2, 6.2]",
            "q_max = [6.2, 6.2, 3.1, 6.2, 6.2, 6.2, 7.0]",
        );
        let e = parse(&text).unwrap_err().to_string();
        assert!(
            e.contains("servo.toml") && e.contains("q_max") && e.contains("invalid length 7"),
            "{e}"
        );
        let huge = vec!["1.0"; 100_000].join(", ");
        let text = GOOD.replace(
            "v_max = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]",
            &format!("v_max = [{huge}]"),
        );
        let e = parse(&text).unwrap_err().to_string();
        assert!(
            e.contains("v_max") && e.contains("invalid length 100000") && e.contains("exactly 6"),
            "{}",
            &e[..e.len().min(400)]
        );
        let text = GOOD.replace("a_max = [2.0, 2.0, 2.0, 2.0, 2.0, 2.0]", "a_max = [2.0]");
        let e = parse(&text).unwrap_err().to_string();
        assert!(e.contains("a_max") && e.contains("invalid length 1"), "{e}");
    }

    #[test]
    fn plausibility_and_safety_keys_are_validated_with_their_ranges() {
        let c = parse(GOOD).unwrap();
        let t = c.tick_config();
        assert_eq!(t.plausibility.window_ticks, 25);
        assert!(!t.safety.auto_resume && t.safety.unlock_on_ack);
        assert_eq!(t.safety.unlock_delay_ns, 5_500_000_000);
        let text = format!("{GOOD}\n[plausibility]\nwindow_ms = 2000.0\n");
        let e = parse(&text).unwrap_err().to_string();
        assert!(
            e.contains("plausibility.window_ms") && e.contains("1 to 1000"),
            "{e}"
        );
        let text = format!("{GOOD}\n[plausibility]\nvelocity_tol_rad = -1.0\n");
        let e = parse(&text).unwrap_err().to_string();
        assert!(e.contains("plausibility.velocity_tol_rad"), "{e}");
        let text = format!("{GOOD}\n[safety]\nack_timeout_ms = 5\n");
        let e = parse(&text).unwrap_err().to_string();
        assert!(
            e.contains("safety.ack_timeout_ms") && e.contains("100 to 600000"),
            "{e}"
        );
        let text = GOOD.replace(
            "register_base = 24",
            "register_base = 24\nprotective_stop_unlock_delay_ms = 99999",
        );
        let e = parse(&text).unwrap_err().to_string();
        assert!(e.contains("robot.protective_stop_unlock_delay_ms"), "{e}");
        let text = format!("{GOOD}\n[safety]\nauto_resume = true\n");
        assert!(parse(&text).unwrap().tick_config().safety.auto_resume);
    }

    #[test]
    fn missing_section_is_reported() {
        let e = parse("[robot]\nhost = \"x\"\n").unwrap_err().to_string();
        assert!(e.contains("limits"), "{e}");
    }

    #[test]
    fn shipped_configs_are_valid() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        for name in ["servo.toml", "servo-sim.toml"] {
            let path = root.join(name);
            let c = ServoConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            // Neither resumes by itself: every fault waits for `urcem ack`.
            assert!(!c.safety.auto_resume, "{name}: auto_resume must be off");
            assert!(!c.robot.auto_unlock_protective_stop, "{name}");
            // On the real arm a (re)started servo waits for the operator too.
            assert_eq!(c.safety.ack_at_start, name == "servo.toml", "{name}");
        }
    }
}
