//! urcem's control program (`drivers::urscript`, uploaded by urcem-servo), emulated from its register protocol: one
//! follow cycle is `speedj(qd, a, t)` with the registers' velocities, a stop cycle `stopj(a)` then `sync()`; the
//! program acknowledges each cycle (heartbeat, [`ModeAck`], version, the counter it acted on) in output int
//! registers BASE..BASE+3. The controller's RTDE input watchdog on the counter register stops the program when the
//! servo stops writing it.

use drivers::urscript::{self, ModeAck};
use tracing::{info, warn};

use super::arm::{DOF, MotionCommand};
use super::clock::{CONTROLLER_PERIOD_NS, CONTROLLER_PERIOD_S};
use super::program::{Action, Program, ProgramIo, ProgramKind};

/// Parameters of urcem's control program, read from the header line of an uploaded program.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ControlProgramParams {
    /// Program name (from `def NAME():`).
    pub name: String,
    /// Program version (`URCEM_VERSION`), reported in output int register BASE+2.
    pub version: i32,
    /// Register base (0 or 24).
    pub base: usize,
    /// Input variable the RTDE watchdog watches (e.g. `input_int_register_25`).
    pub watchdog_register: String,
    /// Minimum update frequency of the watchdog register (Hz); 0 disables the controller watchdog.
    pub watchdog_hz: f64,
    /// `t` of each `speedj` (s): one follow cycle lasts this long.
    pub speedj_t: f64,
    /// Program cycles without a new watchdog value before the program stops following.
    pub stale_cycles: u32,
    /// Largest accepted |qd| (rad/s).
    pub qd_max: f64,
    /// Largest accepted acceleration (rad/s²).
    pub a_max: f64,
    /// Acceleration used when the register holds ≤ 0 (rad/s²).
    pub a_default: f64,
}

/// Recognise urcem's control program by its header line: `None` when `text` is not it, else its parameters (or why
/// the header cannot be read).
pub(crate) fn recognise(name: &str, text: &str) -> Option<Result<ControlProgramParams, String>> {
    match urscript::parse_header(text) {
        Ok(Some(h)) => {
            let regs = h.config.registers();
            Some(Ok(ControlProgramParams {
                name: name.to_string(),
                version: h.version,
                base: h.config.base.offset() as usize,
                watchdog_register: regs.watchdog_name(),
                watchdog_hz: h.config.watchdog_min_hz,
                speedj_t: h.config.speedj_t_s,
                stale_cycles: h.config.stale_cycles,
                qd_max: h.config.qd_max,
                a_max: h.config.a_max,
                a_default: h.config.a_default,
            }))
        }
        Ok(None) => None,
        Err(e) => Some(Err(e.to_string())),
    }
}

/// The register an RTDE watchdog watches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum WatchedRegister {
    Int(usize),
    Double(usize),
}

fn watched_register(name: &str) -> Option<WatchedRegister> {
    if let Some(n) = name.strip_prefix("input_int_register_") {
        return n.parse().ok().map(WatchedRegister::Int);
    }
    if let Some(n) = name.strip_prefix("input_double_register_") {
        return n.parse().ok().map(WatchedRegister::Double);
    }
    None
}

/// The RTDE watchdog's period (ns) for `hz`; effectively never for 0 (disabled).
fn watchdog_period_ns(hz: f64) -> u64 {
    if hz > 0.0 {
        (1e9 / hz) as u64
    } else {
        u64::MAX / 4
    }
}

/// The emulated control program.
#[derive(Debug, Clone)]
pub(crate) struct UrcemControl {
    p: ControlProgramParams,
    heartbeat: i32,
    last_counter: i32,
    unchanged: u32,
    /// Simulated time at which the program reads its registers next (ns).
    next_cycle_ns: u64,
    /// Blocked in stopj until the arm is at rest.
    in_stopj: bool,
    /// Deadline of the RTDE watchdog (ns): the watched register must be updated before it.
    watchdog_deadline_ns: u64,
}

impl UrcemControl {
    /// The program starting at `io.now_ns`: it reports its version and a stopped mode at once.
    pub(crate) fn start(p: ControlProgramParams, io: &mut ProgramIo<'_>) -> Self {
        let now = io.now_ns;
        let base = p.base;
        io.regs.output_int[base + 2] = p.version;
        io.regs.output_int[base + 1] = ModeAck::Stopped as i32;
        let emu = Self {
            heartbeat: 0,
            last_counter: io.regs.input_int[base + 1],
            unchanged: 0,
            next_cycle_ns: now + CONTROLLER_PERIOD_NS,
            in_stopj: false,
            watchdog_deadline_ns: now.saturating_add(watchdog_period_ns(p.watchdog_hz)),
            p,
        };
        info!(program = %emu.p.name, version = emu.p.version, base, watchdog = %emu.p.watchdog_register,
              watchdog_hz = emu.p.watchdog_hz, "control program started");
        emu
    }
}

impl Program for UrcemControl {
    fn kind(&self) -> ProgramKind {
        ProgramKind::Urcem
    }

    fn brake_deceleration(&self, stop_decel: f64) -> f64 {
        self.p.a_max.min(stop_decel)
    }

    fn resume(&mut self, now_ns: u64) -> bool {
        // Resuming restarts the watchdog window, as the controller re-arms it.
        self.watchdog_deadline_ns = now_ns.saturating_add(watchdog_period_ns(self.p.watchdog_hz));
        self.next_cycle_ns = now_ns + CONTROLLER_PERIOD_NS;
        true
    }

    fn cycle(&mut self, io: &mut ProgramIo<'_>) -> Action {
        let now = io.now_ns;
        let p = &self.p;
        let base = p.base;
        // Controller-side RTDE watchdog (rtde_set_watchdog(..., "stop")).
        let watched = watched_register(&p.watchdog_register);
        if p.watchdog_hz > 0.0 {
            let last = match watched {
                Some(WatchedRegister::Int(n)) => io.int_updated_ns.get(n).copied().flatten(),
                Some(WatchedRegister::Double(n)) => io.double_updated_ns.get(n).copied().flatten(),
                None => None,
            };
            let period = (1e9 / p.watchdog_hz) as u64;
            if let Some(t) = last {
                self.watchdog_deadline_ns = self.watchdog_deadline_ns.max(t.saturating_add(period));
            }
            if now > self.watchdog_deadline_ns {
                let register = p.watchdog_register.clone();
                warn!(%register, min_hz = p.watchdog_hz, "RTDE input watchdog: register not updated in time, stopping program");
                return Action::WatchdogStop { register };
            }
        }
        if self.in_stopj {
            if !io.arm.at_rest() {
                return Action::None;
            }
            self.in_stopj = false;
            // sync() after stopj: one more cycle.
            self.next_cycle_ns = now + CONTROLLER_PERIOD_NS;
            return Action::None;
        }
        if now < self.next_cycle_ns {
            return Action::None;
        }
        let r = &*io.regs;
        let mode = r.input_int[base];
        let counter = r.input_int[base + 1];
        let mut a = r.input_double[base + 6];
        if a <= 0.0 {
            a = p.a_default;
        }
        let mut qd = [0.0; DOF];
        qd.copy_from_slice(&r.input_double[base..base + DOF]);
        if counter == self.last_counter {
            self.unchanged = self.unchanged.saturating_add(1);
        } else {
            self.unchanged = 0;
            self.last_counter = counter;
        }
        let mut ack = ModeAck::Stopped;
        if mode == 1 {
            ack = ModeAck::Following;
            if self.unchanged >= p.stale_cycles {
                ack = ModeAck::Stale;
            }
            if a > p.a_max
                || qd.iter().any(|v| v.abs() > p.qd_max || !v.is_finite())
                || !a.is_finite()
            {
                ack = ModeAck::BadCommand;
            }
        } else if mode != 0 {
            ack = ModeAck::BadCommand;
        }
        self.heartbeat = if self.heartbeat >= 2_147_483_646 {
            0
        } else {
            self.heartbeat + 1
        };
        io.regs.output_int[base] = self.heartbeat;
        io.regs.output_int[base + 1] = ack as i32;
        io.regs.output_int[base + 3] = counter;
        if ack == ModeAck::Following {
            io.arm.command(MotionCommand::SpeedJ {
                qd,
                a,
                t: p.speedj_t,
            });
            let cycles = ((p.speedj_t / CONTROLLER_PERIOD_S) - 1e-9).ceil().max(1.0) as u64;
            self.next_cycle_ns = now + cycles * CONTROLLER_PERIOD_NS;
        } else {
            let a = if a.is_finite() {
                a.min(p.a_max)
            } else {
                p.a_max
            };
            io.arm.command(MotionCommand::StopJ { a });
            self.in_stopj = true;
        }
        Action::None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::standin::arm::{ArmConfig, runtime_state};
    use crate::standin::controller::{Controller, ControllerConfig, Event, ack};

    fn params(base: usize) -> ControlProgramParams {
        ControlProgramParams {
            name: "urcem_control".into(),
            version: 1,
            base,
            watchdog_register: format!("input_int_register_{}", base + 1),
            watchdog_hz: 10.0,
            speedj_t: 0.008,
            stale_cycles: 3,
            qd_max: 3.0,
            a_max: 10.0,
            a_default: 2.0,
        }
    }

    /// Start the program as the script registry does; false when the controller refuses it.
    fn start_control_program(c: &mut Controller, p: ControlProgramParams) -> bool {
        let name = p.name.clone();
        c.start_program(&name, |io| UrcemControl::start(p, io))
            .is_some()
    }

    fn running() -> Controller {
        let cfg = ControllerConfig {
            arm: ArmConfig {
                start_running: true,
                ..ArmConfig::ideal()
            },
            ..ControllerConfig::default()
        };
        Controller::new(cfg)
    }

    #[test]
    fn acks_are_the_protocols_mode_acks() {
        assert_eq!(ack::STOPPED, ModeAck::Stopped as i32);
        assert_eq!(ack::FOLLOWING, ModeAck::Following as i32);
        assert_eq!(ack::STALE, ModeAck::Stale as i32);
        assert_eq!(ack::BAD_COMMAND, ModeAck::BadCommand as i32);
    }

    #[test]
    fn control_program_follows_registers_and_acks() {
        let mut c = running();
        assert!(start_control_program(&mut c, params(24)));
        assert_eq!(c.runtime_state(), runtime_state::PLAYING);
        assert_eq!(c.registers().output_int[26], 1, "version in BASE+2");
        for k in 0..6 {
            c.set_input_double(24 + k, 0.1);
        }
        c.set_input_double(30, 5.0);
        c.set_input_int(24, 1);
        let mut counter = 0;
        for i in 0..100 {
            if i % 4 == 0 {
                counter += 1;
                c.set_input_int(25, counter);
            }
            c.step();
        }
        assert_eq!(c.registers().output_int[25], ack::FOLLOWING);
        assert!((c.arm().qd_target()[0] - 0.1).abs() < 1e-9);
        assert!(
            c.registers().output_int[24] > 20,
            "heartbeat counts program cycles"
        );
        // Mode 0: stop.
        c.set_input_int(24, 0);
        for _ in 0..100 {
            counter += 1;
            c.set_input_int(25, counter);
            c.step();
        }
        assert!(c.arm().at_rest());
        assert_eq!(c.registers().output_int[25], ack::STOPPED);
    }

    #[test]
    fn stale_counter_stops_following_and_watchdog_stops_program() {
        let mut c = running();
        start_control_program(&mut c, params(0));
        for k in 0..6 {
            c.set_input_double(k, 0.2);
        }
        c.set_input_int(0, 1);
        for i in 0..20 {
            c.set_input_int(1, i);
            c.step();
        }
        assert_eq!(c.registers().output_int[1], ack::FOLLOWING);
        // The servo dies: register no longer updated.
        for _ in 0..20 {
            c.step();
        }
        assert_eq!(c.registers().output_int[1], ack::STALE);
        let mut stopped = false;
        for _ in 0..60 {
            c.step();
            stopped |= c
                .take_events()
                .iter()
                .any(|e| matches!(e, Event::WatchdogStop { .. }));
        }
        assert!(
            stopped,
            "10 Hz watchdog trips within 100 ms without updates"
        );
        assert_eq!(c.runtime_state(), runtime_state::STOPPED);
        for _ in 0..200 {
            c.step();
        }
        assert!(c.arm().at_rest());
    }

    #[test]
    fn bad_command_is_refused_not_clamped() {
        let mut c = running();
        start_control_program(&mut c, params(0));
        c.set_input_double(0, 5.0); // over qd_max 3.0
        c.set_input_int(0, 1);
        for i in 0..20 {
            c.set_input_int(1, i);
            c.step();
        }
        assert_eq!(c.registers().output_int[1], ack::BAD_COMMAND);
        assert!(c.arm().at_rest());
    }

    #[test]
    fn program_refused_when_not_running_and_one_liner_runs() {
        let mut c = Controller::new(ControllerConfig::default());
        assert!(!start_control_program(&mut c, params(0)));
        let mut c = running();
        assert!(c.one_liner(MotionCommand::SpeedJ {
            qd: [0.1; DOF],
            a: 1.0,
            t: 0.2
        }));
        assert_eq!(c.runtime_state(), runtime_state::PLAYING);
        for _ in 0..300 {
            c.step();
        }
        assert_eq!(c.runtime_state(), runtime_state::STOPPED);
        assert!(c.arm().q_true()[0] > 1.5 + 0.01);
    }
}
