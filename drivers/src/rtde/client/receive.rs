//! The receive side: an output recipe streamed into a preallocated [`RobotState`].

use std::time::{Duration, Instant};

use crate::rtde::codes::{RobotModeCode, RuntimeState, SafetyModeCode};
use crate::rtde::wire::{FieldType, Value};
use crate::urscript::{RegisterBase, RegisterMap};

use super::{ConnectConfig, Connection, Recipe, RtdeError};

/// One field of [`RobotState`], with its RTDE name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum StateField {
    /// `timestamp`: controller time since start-up (s).
    Timestamp,
    /// `actual_q` (rad).
    ActualQ,
    /// `actual_qd` (rad/s).
    ActualQd,
    /// `target_q` (rad).
    TargetQ,
    /// `target_qd` (rad/s).
    TargetQd,
    /// `target_qdd` (rad/s²).
    TargetQdd,
    /// `actual_current` (A).
    ActualCurrent,
    /// `actual_TCP_pose` (m, axis-angle rad).
    ActualTcpPose,
    /// `actual_TCP_speed` (m/s, rad/s).
    ActualTcpSpeed,
    /// `robot_mode`.
    RobotMode,
    /// `joint_mode`.
    JointMode,
    /// `safety_mode`.
    SafetyMode,
    /// `runtime_state`.
    RuntimeState,
    /// `robot_status_bits`.
    RobotStatusBits,
    /// `safety_status_bits`.
    SafetyStatusBits,
    /// `speed_scaling` (0..1).
    SpeedScaling,
    /// `target_speed_fraction` (0..1).
    TargetSpeedFraction,
    /// Control program heartbeat (`output_int_register_{B+0}`).
    ProgramHeartbeat,
    /// Control program mode acknowledgement (`output_int_register_{B+1}`).
    ProgramModeAck,
    /// Control program version (`output_int_register_{B+2}`).
    ProgramVersion,
    /// Control program watchdog echo (`output_int_register_{B+3}`).
    ProgramWatchdogEcho,
}

impl StateField {
    /// The standard fields (everything except the program registers), in recipe order: the first 17 of
    /// [`Self::ALL`].
    pub const STANDARD: [StateField; 17] = {
        let mut out = [StateField::Timestamp; 17];
        let mut i = 0;
        while i < out.len() {
            out[i] = Self::ALL[i];
            i += 1;
        }
        out
    };

    /// RTDE name of a standard field (`None` for the program registers, whose names depend on the base).
    pub const fn rtde_name(self) -> Option<&'static str> {
        Some(match self {
            StateField::Timestamp => "timestamp",
            StateField::ActualQ => "actual_q",
            StateField::ActualQd => "actual_qd",
            StateField::TargetQ => "target_q",
            StateField::TargetQd => "target_qd",
            StateField::TargetQdd => "target_qdd",
            StateField::ActualCurrent => "actual_current",
            StateField::ActualTcpPose => "actual_TCP_pose",
            StateField::ActualTcpSpeed => "actual_TCP_speed",
            StateField::RobotMode => "robot_mode",
            StateField::JointMode => "joint_mode",
            StateField::SafetyMode => "safety_mode",
            StateField::RuntimeState => "runtime_state",
            StateField::RobotStatusBits => "robot_status_bits",
            StateField::SafetyStatusBits => "safety_status_bits",
            StateField::SpeedScaling => "speed_scaling",
            StateField::TargetSpeedFraction => "target_speed_fraction",
            _ => return None,
        })
    }

    /// The RTDE name of this field; program registers need the register map (`None`: "program register").
    pub fn name_for(self, registers: Option<&RegisterMap>) -> String {
        if let Some(n) = self.rtde_name() {
            return n.to_owned();
        }
        let k = match self {
            StateField::ProgramHeartbeat => 0,
            StateField::ProgramModeAck => 1,
            StateField::ProgramVersion => 2,
            _ => 3,
        };
        match registers {
            Some(m) => m.output_names()[k].clone(),
            None => format!("program output register B+{k}"),
        }
    }

    /// Every field, in discriminant order (`ALL[f as usize] == f`).
    pub const ALL: [StateField; 21] = [
        StateField::Timestamp,
        StateField::ActualQ,
        StateField::ActualQd,
        StateField::TargetQ,
        StateField::TargetQd,
        StateField::TargetQdd,
        StateField::ActualCurrent,
        StateField::ActualTcpPose,
        StateField::ActualTcpSpeed,
        StateField::RobotMode,
        StateField::JointMode,
        StateField::SafetyMode,
        StateField::RuntimeState,
        StateField::RobotStatusBits,
        StateField::SafetyStatusBits,
        StateField::SpeedScaling,
        StateField::TargetSpeedFraction,
        StateField::ProgramHeartbeat,
        StateField::ProgramModeAck,
        StateField::ProgramVersion,
        StateField::ProgramWatchdogEcho,
    ];

    const fn ty(self) -> FieldType {
        match self {
            StateField::Timestamp | StateField::SpeedScaling | StateField::TargetSpeedFraction => {
                FieldType::Double
            }
            StateField::RobotMode
            | StateField::SafetyMode
            | StateField::ProgramHeartbeat
            | StateField::ProgramModeAck
            | StateField::ProgramVersion
            | StateField::ProgramWatchdogEcho => FieldType::Int32,
            StateField::JointMode => FieldType::Vector6Int32,
            StateField::RuntimeState
            | StateField::RobotStatusBits
            | StateField::SafetyStatusBits => FieldType::Uint32,
            _ => FieldType::Vector6d,
        }
    }

    const fn bit(self) -> u32 {
        1 << (self as u8)
    }
}

/// The control program's output registers (see [`crate::urscript`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ProgramOutputs {
    /// Heartbeat, +1 per program cycle.
    pub heartbeat: i32,
    /// Mode acknowledgement ([`crate::urscript::ModeAck`] code).
    pub mode_ack: i32,
    /// Program version.
    pub version: i32,
    /// Watchdog counter value the program last acted on.
    pub watchdog_echo: i32,
}

/// The robot state as streamed by RTDE: a fixed-size value the receive path writes in place (no allocation).
///
/// Fields the controller did not provide (dropped with `NOT_FOUND`) keep their previous value (zero initially) and
/// are absent from [`RobotState::valid`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotState {
    /// Controller time since its start-up (s).
    pub timestamp_s: f64,
    /// Measured joint positions (rad).
    pub actual_q: [f64; 6],
    /// Measured joint velocities (rad/s).
    pub actual_qd: [f64; 6],
    /// Target joint positions (rad).
    pub target_q: [f64; 6],
    /// Target joint velocities (rad/s).
    pub target_qd: [f64; 6],
    /// Target joint accelerations (rad/s²).
    pub target_qdd: [f64; 6],
    /// Measured joint currents (A).
    pub actual_current: [f64; 6],
    /// TCP pose in the base frame: x, y, z (m), axis-angle rx, ry, rz (rad).
    pub actual_tcp_pose: [f64; 6],
    /// TCP speed: linear (m/s), angular (rad/s).
    pub actual_tcp_speed: [f64; 6],
    /// `robot_mode` code (7 RUNNING, 5 IDLE, 3 POWER_OFF; see [`RobotModeCode`]).
    pub robot_mode: i32,
    /// `joint_mode` codes per joint.
    pub joint_mode: [i32; 6],
    /// `safety_mode` code (1 NORMAL, 3 PROTECTIVE_STOP; see [`SafetyModeCode`]).
    pub safety_mode: i32,
    /// `runtime_state` code (2 PLAYING, 1 STOPPED; see [`RuntimeState`]).
    pub runtime_state: u32,
    /// `robot_status_bits`.
    pub robot_status_bits: u32,
    /// `safety_status_bits`.
    pub safety_status_bits: u32,
    /// Speed scaling applied by the controller (0..1).
    pub speed_scaling: f64,
    /// Speed slider fraction (0..1).
    pub target_speed_fraction: f64,
    /// Control program registers (when the recipe includes them).
    pub program: ProgramOutputs,
    /// Bitmask of [`StateField`]s the recipe provides (`1 << field as u8`).
    pub valid: u32,
    /// Data packages decoded on this client since it was created (across reconnects).
    pub seq: u64,
}

impl RobotState {
    /// Whether the controller provides `field`.
    pub fn has(&self, field: StateField) -> bool {
        self.valid & field.bit() != 0
    }

    /// Robot mode, decoded.
    pub fn robot_mode_code(&self) -> Option<RobotModeCode> {
        RobotModeCode::from_i32(self.robot_mode)
    }

    /// Safety mode, decoded.
    pub fn safety_mode_code(&self) -> Option<SafetyModeCode> {
        SafetyModeCode::from_i32(self.safety_mode)
    }

    /// Runtime state, decoded.
    pub fn runtime_state_code(&self) -> Option<RuntimeState> {
        RuntimeState::from_u32(self.runtime_state)
    }

    /// RUNNING, NORMAL and PLAYING: the only state in which the servo may command motion (ARCHITECTURE.md, "The servo's
    /// faults").
    pub fn is_commandable(&self) -> bool {
        self.robot_mode_code() == Some(RobotModeCode::Running)
            && self.safety_mode_code() == Some(SafetyModeCode::Normal)
            && self.runtime_state_code() == Some(RuntimeState::Playing)
    }

    fn apply(&mut self, field: StateField, v: Value) {
        match (field, v) {
            (StateField::Timestamp, Value::Double(x)) => self.timestamp_s = x,
            (StateField::ActualQ, Value::Vector6d(x)) => self.actual_q = x,
            (StateField::ActualQd, Value::Vector6d(x)) => self.actual_qd = x,
            (StateField::TargetQ, Value::Vector6d(x)) => self.target_q = x,
            (StateField::TargetQd, Value::Vector6d(x)) => self.target_qd = x,
            (StateField::TargetQdd, Value::Vector6d(x)) => self.target_qdd = x,
            (StateField::ActualCurrent, Value::Vector6d(x)) => self.actual_current = x,
            (StateField::ActualTcpPose, Value::Vector6d(x)) => self.actual_tcp_pose = x,
            (StateField::ActualTcpSpeed, Value::Vector6d(x)) => self.actual_tcp_speed = x,
            (StateField::RobotMode, Value::Int32(x)) => self.robot_mode = x,
            (StateField::JointMode, Value::Vector6Int32(x)) => self.joint_mode = x,
            (StateField::SafetyMode, Value::Int32(x)) => self.safety_mode = x,
            (StateField::RuntimeState, Value::Uint32(x)) => self.runtime_state = x,
            (StateField::RobotStatusBits, Value::Uint32(x)) => self.robot_status_bits = x,
            (StateField::SafetyStatusBits, Value::Uint32(x)) => self.safety_status_bits = x,
            (StateField::SpeedScaling, Value::Double(x)) => self.speed_scaling = x,
            (StateField::TargetSpeedFraction, Value::Double(x)) => self.target_speed_fraction = x,
            (StateField::ProgramHeartbeat, Value::Int32(x)) => self.program.heartbeat = x,
            (StateField::ProgramModeAck, Value::Int32(x)) => self.program.mode_ack = x,
            (StateField::ProgramVersion, Value::Int32(x)) => self.program.version = x,
            (StateField::ProgramWatchdogEcho, Value::Int32(x)) => self.program.watchdog_echo = x,
            // Types are checked at setup; a mismatch cannot reach here.
            _ => {}
        }
    }
}

/// Receive statistics since the client was created.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReceiveStats {
    /// Data packages decoded.
    pub packages: u64,
    /// Packages passed over by [`RtdeReceive::poll_latest_into`] because a newer one was there.
    pub skipped: u64,
    /// Timestamp steps larger than 1.5 output periods (controller skipped or we lost packages).
    pub gaps: u64,
    /// Estimated packages missing in those gaps.
    pub missed: u64,
    /// Packages whose local arrival interval exceeded their timestamp interval by more than one output period.
    pub late: u64,
    /// Data packages with a recipe id other than ours (ignored).
    pub foreign: u64,
    /// Largest timestamp step between consecutive decoded packages (s).
    pub max_timestamp_step_s: f64,
    /// Largest local interval between consecutive decoded packages.
    pub max_arrival_interval: Duration,
    /// Successful reconnects.
    pub reconnects: u64,
}

/// Configuration of a receive client.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceiveConfig {
    /// Where and how long to wait.
    pub connect: ConnectConfig,
    /// Output rate (Hz), clamped to the controller's maximum (125 CB3, 500 e-Series).
    pub frequency_hz: f64,
    /// Standard state fields to request (`timestamp` is always added).
    pub fields: Vec<StateField>,
    /// Also stream the control program's output registers at this base.
    pub program_registers: Option<RegisterBase>,
    /// Fields that must be in the recipe: if the controller answers NOT_FOUND for any, connecting fails with
    /// [`RtdeError::MissingOutputs`] naming them (default: `timestamp` only). Program registers count when
    /// `program_registers` is set.
    pub required: Vec<StateField>,
    /// Further variables by name, decoded into [`RtdeReceive::extra_values`]. A name that is already part of the
    /// recipe (a standard field or program register) is not requested twice; its slot stays at its zero value, so
    /// read it from [`RobotState`] instead.
    pub extra_outputs: Vec<String>,
}

impl ReceiveConfig {
    /// Every standard field at 500 Hz, program registers at base 24.
    pub fn new(connect: ConnectConfig) -> ReceiveConfig {
        ReceiveConfig {
            connect,
            frequency_hz: 500.0,
            fields: StateField::STANDARD.to_vec(),
            program_registers: Some(RegisterBase::High),
            required: Vec::new(),
            extra_outputs: Vec::new(),
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Target {
    State(StateField),
    Extra(usize),
}

#[derive(Debug, Clone, Copy)]
struct Binding {
    offset: usize,
    ty: FieldType,
    target: Target,
}

/// Receives robot state over its own RTDE connection (the analogue of ur_rtde's `RTDEReceiveInterface`).
#[derive(Debug)]
pub struct RtdeReceive {
    config: ReceiveConfig,
    conn: Connection,
    decoder: Decoder,
    stats: ReceiveStats,
    period_s: f64,
    last_stamp: Option<(f64, Instant)>,
}

/// What turns a data package of our recipe into a [`RobotState`] (set up by the handshake), and the values of
/// [`ReceiveConfig::extra_outputs`] it last decoded.
#[derive(Debug)]
struct Decoder {
    recipe: Recipe,
    bindings: Vec<Binding>,
    valid: u32,
    extra: Vec<Value>,
}

struct Plan {
    names: Vec<String>,
    targets: Vec<Target>,
}

fn plan(config: &ReceiveConfig) -> Plan {
    let mut names = Vec::new();
    let mut targets = Vec::new();
    let mut push = |n: String, t: Target| {
        if !names.contains(&n) {
            names.push(n);
            targets.push(t);
        }
    };
    push("timestamp".to_owned(), Target::State(StateField::Timestamp));
    for f in &config.fields {
        if let Some(n) = f.rtde_name() {
            push(n.to_owned(), Target::State(*f));
        }
    }
    if let Some(base) = config.program_registers {
        let m = RegisterMap::new(base);
        let fields = [
            StateField::ProgramHeartbeat,
            StateField::ProgramModeAck,
            StateField::ProgramVersion,
            StateField::ProgramWatchdogEcho,
        ];
        for (n, f) in m.output_names().into_iter().zip(fields) {
            push(n, Target::State(f));
        }
    }
    for (i, n) in config.extra_outputs.iter().enumerate() {
        push(n.clone(), Target::Extra(i));
    }
    Plan { names, targets }
}

impl RtdeReceive {
    /// Connects, negotiates, sets up the output recipe and starts streaming.
    ///
    /// # Errors
    /// Connection and setup errors ([`RtdeError`]); a standard field whose type the controller reports differently
    /// is [`RtdeError::TypeMismatch`].
    pub fn connect(config: ReceiveConfig) -> Result<RtdeReceive, RtdeError> {
        let (conn, recipe, bindings, valid, period_s) = Self::handshake(&config)?;
        let extra = config
            .extra_outputs
            .iter()
            .map(|n| {
                recipe
                    .position(n)
                    .map_or(Value::Bool(false), |i| recipe.types[i].zero())
            })
            .collect();
        Ok(RtdeReceive {
            config,
            conn,
            decoder: Decoder {
                recipe,
                bindings,
                valid,
                extra,
            },
            stats: ReceiveStats::default(),
            period_s,
            last_stamp: None,
        })
    }

    #[allow(clippy::type_complexity)]
    fn handshake(
        config: &ReceiveConfig,
    ) -> Result<(Connection, Recipe, Vec<Binding>, u32, f64), RtdeError> {
        let mut conn = Connection::connect(&config.connect)?;
        let p = plan(config);
        let names: Vec<&str> = p.names.iter().map(String::as_str).collect();
        let recipe = conn.setup_outputs(&names, config.frequency_hz)?;
        if recipe.position("timestamp").is_none() {
            return Err(RtdeError::NoOutputs {
                dropped: recipe.dropped,
            });
        }
        let mut bindings = Vec::with_capacity(recipe.names.len());
        let mut valid = 0;
        let mut offset = 0;
        for (name, ty) in recipe.names.iter().zip(&recipe.types) {
            let i = p.names.iter().position(|n| n == name).unwrap_or(usize::MAX);
            let target = p
                .targets
                .get(i)
                .copied()
                .unwrap_or(Target::Extra(usize::MAX));
            if let Target::State(f) = target {
                if f.ty() != *ty {
                    return Err(RtdeError::TypeMismatch {
                        name: name.clone(),
                        expected: f.ty().name(),
                        got: ty.name(),
                    });
                }
                valid |= f.bit();
            }
            bindings.push(Binding {
                offset,
                ty: *ty,
                target,
            });
            offset += ty.size();
        }
        let missing: Vec<StateField> = config
            .required
            .iter()
            .copied()
            .filter(|f| valid & f.bit() == 0)
            .collect();
        if !missing.is_empty() {
            let base = config.program_registers.map(RegisterMap::new);
            let names = missing.iter().map(|f| f.name_for(base.as_ref())).collect();
            return Err(RtdeError::MissingOutputs {
                names,
                fields: missing,
                controller: conn.controller_version(),
            });
        }
        let max = conn.controller_version().max_frequency_hz();
        let freq = if conn.protocol() == crate::rtde::wire::ProtocolVersion::V1 {
            125.0
        } else {
            config.frequency_hz.clamp(1.0, max)
        };
        conn.start()?;
        Ok((conn, recipe, bindings, valid, 1.0 / freq))
    }

    /// Tears the connection down and does the whole handshake again (protocol, version, recipe, start).
    ///
    /// # Errors
    /// As [`connect`](Self::connect); the client stays usable for another attempt.
    pub fn reconnect(&mut self) -> Result<(), RtdeError> {
        self.conn.close();
        let (conn, recipe, bindings, valid, period_s) = Self::handshake(&self.config)?;
        self.conn = conn;
        self.decoder.recipe = recipe;
        self.decoder.bindings = bindings;
        self.decoder.valid = valid;
        self.period_s = period_s;
        self.last_stamp = None;
        self.stats.reconnects += 1;
        Ok(())
    }

    /// Blocks until the next data package (at most the configured io timeout) and decodes it into `state`.
    /// Does not allocate.
    ///
    /// # Errors
    /// [`RtdeError::Timeout`], [`RtdeError::Disconnected`] (then call [`reconnect`](Self::reconnect)), wire errors.
    pub fn recv_into(&mut self, state: &mut RobotState) -> Result<(), RtdeError> {
        loop {
            let ours = self.conn.recv_data(|id, payload| {
                self.decoder.decode(&mut self.stats, id, payload, state)
            })?;
            if ours {
                self.after_decode(state);
                return Ok(());
            }
            // A package of another recipe: wait for ours.
        }
    }

    /// Non-blocking: decodes the newest data package already received into `state` and returns `true`, or returns
    /// `false` if none arrived since the last call. Older packages are counted in [`ReceiveStats::skipped`].
    /// Does not allocate.
    ///
    /// # Errors
    /// [`RtdeError::Disconnected`], wire errors.
    pub fn poll_latest_into(&mut self, state: &mut RobotState) -> Result<bool, RtdeError> {
        let mut skipped = 0;
        let mut any = false;
        self.conn.poll_latest_data(&mut skipped, |id, payload| {
            any |= self.decoder.decode(&mut self.stats, id, payload, state)?;
            Ok(())
        })?;
        self.stats.skipped += skipped;
        if any {
            self.after_decode(state);
        }
        Ok(any)
    }

    fn after_decode(&mut self, state: &mut RobotState) {
        let now = Instant::now();
        self.stats.packages += 1;
        state.seq = self.stats.packages;
        if let Some((t0, i0)) = self.last_stamp {
            let dt = state.timestamp_s - t0;
            let local = now.duration_since(i0);
            if dt > self.stats.max_timestamp_step_s {
                self.stats.max_timestamp_step_s = dt;
            }
            if local > self.stats.max_arrival_interval {
                self.stats.max_arrival_interval = local;
            }
            if dt > 1.5 * self.period_s {
                self.stats.gaps += 1;
                self.stats.missed += ((dt / self.period_s).round() as u64).saturating_sub(1);
            }
            if local.as_secs_f64() > dt.max(0.0) + self.period_s {
                self.stats.late += 1;
            }
        }
        self.last_stamp = Some((state.timestamp_s, now));
    }

    /// Values of [`ReceiveConfig::extra_outputs`] from the last package, in config order (a name the controller
    /// dropped keeps `Bool(false)`).
    pub fn extra_values(&self) -> &[Value] {
        &self.decoder.extra
    }

    /// The negotiated recipe (accepted names, types, dropped names).
    pub fn recipe(&self) -> &Recipe {
        &self.decoder.recipe
    }

    /// Statistics.
    pub fn stats(&self) -> ReceiveStats {
        self.stats
    }

    /// The underlying connection (protocol and controller version).
    pub fn connection(&self) -> &Connection {
        &self.conn
    }

    /// Output period actually negotiated (s).
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// Pauses streaming (the controller stops sending data packages until [`resume`](Self::resume)).
    ///
    /// # Errors
    /// [`RtdeError::PauseRefused`], IO errors.
    pub fn pause(&mut self) -> Result<(), RtdeError> {
        self.conn.pause()
    }

    /// Starts streaming again after [`pause`](Self::pause).
    ///
    /// # Errors
    /// [`RtdeError::StartRefused`], IO errors.
    pub fn resume(&mut self) -> Result<(), RtdeError> {
        self.last_stamp = None;
        self.conn.start()
    }
}

impl Decoder {
    /// Decodes a data package into `state` if it is of our recipe (`false`: another recipe's, counted as foreign).
    fn decode(
        &mut self,
        stats: &mut ReceiveStats,
        id: Option<u8>,
        payload: &[u8],
        state: &mut RobotState,
    ) -> Result<bool, RtdeError> {
        if id.is_some() && id != self.recipe.id {
            stats.foreign += 1;
            return Ok(false);
        }
        let expected = self.recipe.payload_len();
        if payload.len() != expected {
            return Err(RtdeError::Wire(
                crate::rtde::wire::WireError::RecipeMismatch {
                    expected,
                    got: payload.len(),
                },
            ));
        }
        for b in &self.bindings {
            let v = Value::decode(b.ty, &payload[b.offset..])?;
            match b.target {
                Target::State(f) => state.apply(f, v),
                Target::Extra(i) => {
                    if let Some(slot) = self.extra.get_mut(i) {
                        *slot = v;
                    }
                }
            }
        }
        state.valid = self.valid;
        Ok(true)
    }
}
