//! The RTDE server (TCP 30004), on `drivers::rtde::wire` so the stand-in and urcem's client share one codec.
//!
//! Protocol v1 and v2; every package type; output recipes of any known variables in any order (several per
//! connection in v2), sent at their requested frequency on the controller's cycle (each package carries the
//! snapshot of one controller cycle); `NOT_FOUND` for unknown names; input recipes with `IN_USE` when another
//! connection owns a field; any number of clients. A malformed, truncated or oversized package closes only that
//! connection, with a log line. Every log line a client can cause goes through one rate limit per server
//! ([`LOG_BURST`] lines per [`LOG_WINDOW`], then a summary of what was suppressed: `drivers::log_limit`, as the RTDE
//! client's for controller text messages), and a client's text in it (recipe names, text messages) is cut at
//! [`LOG_TEXT_MAX`] bytes: a client sending junk recipes in a loop cannot fill the disk with the log.

use std::collections::HashMap;
use std::io::Write;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use drivers::log_limit::{Clipped, LogLimit, Suppressed};
use drivers::rtde::wire::{
    self, ClientMessage, ControllerVersion, FieldType, IN_USE, NOT_FOUND, PackageDecoder,
    PackageType, ProtocolVersion, ServerMessage, TextMessage, Value, WireError,
};
use tracing::{debug, info, warn};

use super::controller::{Controller, Persona, Snapshot};
use super::program::N_REGISTERS;
use super::sim::Shared;

/// Largest package a client may send (bytes). A name list of every known variable is ~6 kB.
pub const MAX_CLIENT_PACKAGE: usize = 16 * 1024;
/// Most recipes (output + input) one connection may set up.
pub const MAX_RECIPES: usize = 64;
/// Log lines about clients per [`LOG_WINDOW`] (all connections together) before the rest are counted and summarised.
pub const LOG_BURST: u32 = 20;
/// The window of [`LOG_BURST`], and how often a summary of suppressed lines is logged.
pub const LOG_WINDOW: Duration = Duration::from_secs(1);
/// Most bytes of a client's text (recipe names and types, a text message) in one log line.
pub const LOG_TEXT_MAX: usize = 256;

/// Logs (`info!(…)`, `warn!(…)`) through the server's rate limit ([`LOG_BURST`]): every line a client can cause.
macro_rules! limited {
    ($log_limit:expr, $log:ident!($($arg:tt)*)) => {
        if admit(&$log_limit) {
            $log!($($arg)*);
        }
    };
}

/// Whether a log line about a client may be logged now (see [`LOG_BURST`]); logs the summary of a window that ended.
fn admit(limit: &Mutex<LogLimit>) -> bool {
    limit
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .admit(Instant::now(), summarise)
}

/// Logs the summary of a window that ended with lines suppressed (the flood stopped: no line to carry it).
fn flush_log(limit: &Mutex<LogLimit>) {
    let mut l = limit.lock().unwrap_or_else(|e| e.into_inner());
    if l.pending() {
        l.roll(Instant::now(), summarise);
    }
}

fn summarise(s: &Suppressed) {
    warn!(
        suppressed = s.count,
        total_suppressed = s.total,
        "RTDE server: suppressed {} log lines about clients in the last {:.1} s (more than {} per {:.0} s)",
        s.count,
        s.over.as_secs_f64(),
        s.burst,
        LOG_WINDOW.as_secs_f64()
    );
}

/// An output variable resolved once at setup.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OutVar {
    /// Simulated time (s).
    Timestamp,
    /// One of the snapshot's 6-vectors.
    Vec6(Vec6),
    /// One of the snapshot's 3-vectors.
    Vec3(Vec3),
    /// robot_mode.
    RobotMode,
    /// safety_mode / safety_status.
    SafetyMode,
    /// runtime_state.
    RuntimeState,
    /// joint_mode.
    JointMode,
    /// robot_status_bits.
    RobotStatusBits,
    /// safety_status_bits.
    SafetyStatusBits,
    /// speed_scaling / target_speed_fraction.
    SpeedScaling,
    /// actual_momentum.
    Momentum,
    /// actual_robot_current.
    RobotCurrent,
    /// actual_digital_output_bits.
    DigitalOutputBits,
    /// standard_analog_outputN.
    AnalogOutput(usize),
    /// output_int_register_N / input_int_register_N.
    Int { input: bool, n: usize },
    /// output_double_register_N / input_double_register_N.
    Double { input: bool, n: usize },
    /// *_bit_register_N (64..=127).
    Bit { input: bool, n: usize },
    /// *_bit_registers0_to_31 / 32_to_63.
    BitWord { input: bool, high: bool },
    /// speed_slider_mask.
    SliderMask,
    /// speed_slider_fraction.
    SliderFraction,
    /// A known variable the stand-in does not model: a constant (e.g. 48 V for voltages, 0 otherwise).
    Constant(Value),
}

/// 6-vectors of the snapshot.
#[allow(missing_docs)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Vec6 {
    TargetQ,
    TargetQd,
    TargetQdd,
    TargetCurrent,
    TargetMoment,
    ActualQ,
    ActualQd,
    ActualCurrent,
    ActualTcpPose,
    ActualTcpSpeed,
    TargetTcpPose,
    TargetTcpSpeed,
    JointTemperatures,
}

/// 3-vectors of the snapshot.
#[allow(missing_docs)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Vec3 {
    ElbowPosition,
    ElbowVelocity,
    ToolAccelerometer,
}

fn register_index(name: &str, prefix: &str) -> Option<usize> {
    name.strip_prefix(prefix)?.parse().ok()
}

/// Resolve a known output (or input, echoed) variable name; `ty` is its RTDE type.
pub fn resolve_output(name: &str, ty: FieldType) -> OutVar {
    use OutVar as O;
    for (input, dir) in [(true, "input_"), (false, "output_")] {
        if let Some(n) = register_index(name, &format!("{dir}int_register_")) {
            return O::Int { input, n };
        }
        if let Some(n) = register_index(name, &format!("{dir}double_register_")) {
            return O::Double { input, n };
        }
        if let Some(n) = register_index(name, &format!("{dir}bit_register_")) {
            return O::Bit { input, n };
        }
        if name == format!("{dir}bit_registers0_to_31") {
            return O::BitWord { input, high: false };
        }
        if name == format!("{dir}bit_registers32_to_63") {
            return O::BitWord { input, high: true };
        }
    }
    match name {
        "timestamp" => O::Timestamp,
        "target_q" => O::Vec6(Vec6::TargetQ),
        "target_qd" => O::Vec6(Vec6::TargetQd),
        "target_qdd" => O::Vec6(Vec6::TargetQdd),
        "target_current" => O::Vec6(Vec6::TargetCurrent),
        "target_moment" | "actual_current_as_torque" => O::Vec6(Vec6::TargetMoment),
        "actual_q" => O::Vec6(Vec6::ActualQ),
        "actual_qd" => O::Vec6(Vec6::ActualQd),
        "actual_current" | "actual_current_window" => O::Vec6(Vec6::ActualCurrent),
        "actual_TCP_pose" => O::Vec6(Vec6::ActualTcpPose),
        "actual_TCP_speed" => O::Vec6(Vec6::ActualTcpSpeed),
        "target_TCP_pose" => O::Vec6(Vec6::TargetTcpPose),
        "target_TCP_speed" => O::Vec6(Vec6::TargetTcpSpeed),
        "joint_temperatures" => O::Vec6(Vec6::JointTemperatures),
        "elbow_position" => O::Vec3(Vec3::ElbowPosition),
        "elbow_velocity" => O::Vec3(Vec3::ElbowVelocity),
        "actual_tool_accelerometer" => O::Vec3(Vec3::ToolAccelerometer),
        "robot_mode" => O::RobotMode,
        "safety_mode" | "safety_status" => O::SafetyMode,
        "runtime_state" => O::RuntimeState,
        "joint_mode" => O::JointMode,
        "robot_status_bits" => O::RobotStatusBits,
        "safety_status_bits" => O::SafetyStatusBits,
        "speed_scaling" | "target_speed_fraction" => O::SpeedScaling,
        "actual_momentum" => O::Momentum,
        "actual_robot_current" => O::RobotCurrent,
        "actual_digital_output_bits" => O::DigitalOutputBits,
        "standard_analog_output0" => O::AnalogOutput(0),
        "standard_analog_output1" => O::AnalogOutput(1),
        "speed_slider_mask" => O::SliderMask,
        "speed_slider_fraction" => O::SliderFraction,
        "actual_main_voltage" | "actual_robot_voltage" => O::Constant(Value::Double(48.0)),
        "actual_joint_voltage" => O::Constant(Value::Vector6d([48.0; 6])),
        "actual_execution_time" => O::Constant(Value::Double(0.35)),
        "payload" => O::Constant(Value::Double(1.0)),
        "payload_cog" => O::Constant(Value::Vector3d([0.0, 0.0, 0.07])),
        _ => O::Constant(ty.zero()),
    }
}

fn bit(word: u64, n: usize) -> bool {
    n < 64 && (word >> n) & 1 == 1
}

/// The value of `var` in `s`.
pub fn value(var: OutVar, s: &Snapshot) -> Value {
    use OutVar as O;
    let r = &s.regs;
    match var {
        O::Timestamp => Value::Double(s.time_ns as f64 * 1e-9),
        O::Vec6(v) => Value::Vector6d(match v {
            Vec6::TargetQ => s.target_q,
            Vec6::TargetQd => s.target_qd,
            Vec6::TargetQdd => s.target_qdd,
            Vec6::TargetCurrent => s.target_current,
            Vec6::TargetMoment => s.target_moment,
            Vec6::ActualQ => s.actual_q,
            Vec6::ActualQd => s.actual_qd,
            Vec6::ActualCurrent => s.actual_current,
            Vec6::ActualTcpPose => s.actual_tcp_pose,
            Vec6::ActualTcpSpeed => s.actual_tcp_speed,
            Vec6::TargetTcpPose => s.target_tcp_pose,
            Vec6::TargetTcpSpeed => s.target_tcp_speed,
            Vec6::JointTemperatures => s.joint_temperatures,
        }),
        O::Vec3(v) => Value::Vector3d(match v {
            Vec3::ElbowPosition => s.elbow_position,
            Vec3::ElbowVelocity => s.elbow_velocity,
            Vec3::ToolAccelerometer => s.tool_accelerometer,
        }),
        O::RobotMode => Value::Int32(s.robot_mode),
        O::SafetyMode => Value::Int32(s.safety_mode),
        O::RuntimeState => Value::Uint32(s.runtime_state),
        O::JointMode => Value::Vector6Int32(s.joint_mode),
        O::RobotStatusBits => Value::Uint32(s.robot_status_bits),
        O::SafetyStatusBits => Value::Uint32(s.safety_status_bits),
        O::SpeedScaling => Value::Double(s.speed_scaling),
        O::Momentum => Value::Double(s.momentum),
        O::RobotCurrent => Value::Double(s.robot_current),
        O::DigitalOutputBits => Value::Uint64(r.digital_outputs),
        O::AnalogOutput(i) => Value::Double(r.analog_outputs[i.min(1)]),
        O::Int { input, n } => {
            let regs = if input { &r.input_int } else { &r.output_int };
            Value::Int32(regs.get(n).copied().unwrap_or(0))
        }
        O::Double { input, n } => {
            let regs = if input {
                &r.input_double
            } else {
                &r.output_double
            };
            Value::Double(regs.get(n).copied().unwrap_or(0.0))
        }
        O::Bit { input, n } => {
            let w = if input {
                r.input_bits_high
            } else {
                r.output_bits_high
            };
            Value::Bool(bit(w, n.wrapping_sub(64)))
        }
        O::BitWord { input, high } => {
            let w = if input {
                r.input_bits_low
            } else {
                r.output_bits_low
            };
            Value::Uint32(if high { (w >> 32) as u32 } else { w as u32 })
        }
        O::SliderMask => Value::Uint32(r.speed_slider_mask),
        O::SliderFraction => Value::Double(r.speed_slider_fraction),
        O::Constant(v) => v,
    }
}

/// Masked digital output writes of one input package (UR applies a package's mask and value together).
#[derive(Debug, Default, Clone, Copy)]
struct OutputWrites {
    /// (mask, value) of the standard (bits 0–7), configurable (8–15) and tool (16–17) outputs.
    banks: [(Option<u8>, Option<u8>); 3],
}

impl OutputWrites {
    fn apply(&self, ctrl: &mut Controller) {
        let r = ctrl.registers_mut();
        for (bank, (mask, value)) in self.banks.iter().enumerate() {
            if let (Some(mask), Some(value)) = (mask, value) {
                let shift = 8 * bank;
                let m = u64::from(*mask) << shift;
                r.digital_outputs = (r.digital_outputs & !m) | ((u64::from(*value) << shift) & m);
            }
        }
    }
}

/// Apply one decoded input field to the controller (digital output writes are collected in `outs`).
fn apply_input(ctrl: &mut Controller, name: &str, v: Value, outs: &mut OutputWrites) {
    let bank = |n: &str| match n {
        "standard_digital_output_mask" | "standard_digital_output" => Some(0),
        "configurable_digital_output_mask" | "configurable_digital_output" => Some(1),
        "tool_digital_output_mask" | "tool_digital_output" => Some(2),
        _ => None,
    };
    if let (Some(b), Value::Uint8(x)) = (bank(name), v) {
        if name.ends_with("_mask") {
            outs.banks[b].0 = Some(x);
        } else {
            outs.banks[b].1 = Some(x);
        }
        return;
    }
    let set_bit = |w: &mut u64, n: usize, on: bool| {
        if n < 64 {
            if on {
                *w |= 1 << n;
            } else {
                *w &= !(1 << n);
            }
        }
    };
    if let (Some(n), Value::Int32(x)) = (register_index(name, "input_int_register_"), v) {
        ctrl.set_input_int(n, x);
    } else if let (Some(n), Value::Double(x)) = (register_index(name, "input_double_register_"), v)
    {
        ctrl.set_input_double(n, x);
    } else if let (Some(n), Value::Bool(b)) = (register_index(name, "input_bit_register_"), v) {
        set_bit(
            &mut ctrl.registers_mut().input_bits_high,
            n.wrapping_sub(64),
            b,
        );
    } else {
        let r = ctrl.registers_mut();
        match (name, v) {
            ("input_bit_registers0_to_31", Value::Uint32(w)) => {
                r.input_bits_low = (r.input_bits_low & !0xffff_ffff) | u64::from(w)
            }
            ("input_bit_registers32_to_63", Value::Uint32(w)) => {
                r.input_bits_low = (r.input_bits_low & 0xffff_ffff) | (u64::from(w) << 32)
            }
            ("speed_slider_mask", Value::Uint32(m)) => r.speed_slider_mask = m,
            ("speed_slider_fraction", Value::Double(f)) => r.speed_slider_fraction = f,
            ("standard_analog_output_0", Value::Double(x)) => r.analog_outputs[0] = x,
            ("standard_analog_output_1", Value::Double(x)) => r.analog_outputs[1] = x,
            _ => {}
        }
    }
}

#[derive(Debug, Clone)]
struct OutRecipe {
    id: u8,
    vars: Vec<OutVar>,
    period_ns: u64,
    next_due_ns: u64,
}

#[derive(Debug, Clone)]
struct InRecipe {
    id: u8,
    names: Vec<String>,
    types: Vec<FieldType>,
}

#[derive(Debug)]
struct ConnState {
    version: ProtocolVersion,
    started: bool,
    outputs: Vec<OutRecipe>,
    inputs: Vec<InRecipe>,
    /// Last output recipe id handed out. Output and input recipes are numbered separately, each from 1, as a UR
    /// controller does (ur_rtde's control interface sends its input recipes by those fixed numbers).
    last_out_id: u8,
    /// Last input recipe id handed out.
    last_in_id: u8,
    warned_inputs_before_start: bool,
}

/// The RTDE server's shared state: which connection owns which input variable.
#[derive(Debug)]
pub struct RtdeServer {
    shared: Arc<Shared>,
    persona: Persona,
    owners: Mutex<HashMap<String, u64>>,
    next_conn: AtomicU64,
    /// The rate limit of every log line about clients (shared with the connections' output threads).
    log: Arc<Mutex<LogLimit>>,
}

impl RtdeServer {
    /// A server for `shared`'s controller, impersonating `persona`.
    pub fn new(shared: Arc<Shared>, persona: Persona) -> Arc<Self> {
        Arc::new(Self {
            shared,
            persona,
            owners: Mutex::new(HashMap::new()),
            next_conn: AtomicU64::new(1),
            log: Arc::new(Mutex::new(LogLimit::new(LOG_BURST, LOG_WINDOW))),
        })
    }

    fn version(&self) -> ControllerVersion {
        let (a, b, c, d) = self.persona.controller_version();
        ControllerVersion::new(a, b, c, d)
    }

    /// Accept clients on `listener` until shutdown, one reader and one writer thread per connection.
    pub fn serve(self: Arc<Self>, listener: TcpListener) {
        let _ = listener.set_nonblocking(true);
        while !self.shared.is_shutdown() {
            match listener.accept() {
                Ok((stream, peer)) => {
                    let id = self.next_conn.fetch_add(1, Ordering::Relaxed);
                    limited!(self.log, info!(%peer, conn = id, "RTDE client connected"));
                    let me = self.clone();
                    let _ = std::thread::Builder::new()
                        .name(format!("rtde-conn-{id}"))
                        .spawn(move || {
                            match me.connection(stream, peer, id) {
                                Ok(()) => limited!(
                                    me.log,
                                    info!(%peer, conn = id, "RTDE client disconnected")
                                ),
                                Err(e) => limited!(
                                    me.log,
                                    warn!(%peer, conn = id, error = %e, "RTDE connection closed")
                                ),
                            }
                            me.owners
                                .lock()
                                .unwrap_or_else(|e| e.into_inner())
                                .retain(|_, owner| *owner != id);
                        });
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    flush_log(&self.log);
                    std::thread::sleep(Duration::from_millis(20))
                }
                Err(e) => {
                    warn!(error = %e, "RTDE accept failed");
                    std::thread::sleep(Duration::from_millis(50));
                }
            }
        }
    }

    fn connection(&self, stream: TcpStream, peer: SocketAddr, id: u64) -> Result<(), ConnError> {
        stream.set_nonblocking(false)?;
        stream.set_nodelay(true)?;
        stream.set_read_timeout(Some(Duration::from_millis(100)))?;
        let writer = Arc::new(Mutex::new(stream.try_clone()?));
        // Fault injection (`drop_rtde`): a blocked link closes new connections at once.
        if !self.shared.faults().register_rtde(&writer) {
            return Ok(());
        }
        let state = Arc::new(Mutex::new(ConnState {
            version: ProtocolVersion::V1,
            started: false,
            outputs: Vec::new(),
            inputs: Vec::new(),
            last_out_id: 0,
            last_in_id: 0,
            warned_inputs_before_start: false,
        }));
        let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let first_tick = self.shared.latest().tick;
        let out_thread = {
            let (shared, writer, state, done, log) = (
                self.shared.clone(),
                writer.clone(),
                state.clone(),
                done.clone(),
                self.log.clone(),
            );
            std::thread::Builder::new()
                .name(format!("rtde-out-{id}"))
                .spawn(move || {
                    output_loop(&shared, &writer, &state, &done, &log, peer, first_tick)
                })?
        };
        let result = self.read_loop(stream, &writer, &state, id, peer);
        done.store(true, Ordering::SeqCst);
        let _ = writer
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .shutdown(std::net::Shutdown::Both);
        let _ = out_thread.join();
        result
    }

    fn read_loop(
        &self,
        mut stream: TcpStream,
        writer: &Mutex<TcpStream>,
        state: &Mutex<ConnState>,
        id: u64,
        peer: SocketAddr,
    ) -> Result<(), ConnError> {
        let mut dec = PackageDecoder::with_max_package_len(MAX_CLIENT_PACKAGE);
        let mut reply = Vec::with_capacity(1024);
        loop {
            if self.shared.is_shutdown() {
                return Ok(());
            }
            match dec.read_from(&mut stream) {
                Ok(0) => {
                    dec.finish()?;
                    return Ok(());
                }
                Ok(_) => {}
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    continue;
                }
                Err(e) => return Err(e.into()),
            }
            reply.clear();
            let r = self.process(&mut dec, state, id, peer, &mut reply);
            if !reply.is_empty() {
                writer
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .write_all(&reply)?;
            }
            r?;
        }
    }

    /// Handle every complete package buffered in `dec`, appending the replies to `reply`. An error means the
    /// connection must be closed (after sending what is in `reply`).
    fn process(
        &self,
        dec: &mut PackageDecoder,
        state: &Mutex<ConnState>,
        id: u64,
        peer: SocketAddr,
        reply: &mut Vec<u8>,
    ) -> Result<(), ConnError> {
        loop {
            let version = state.lock().unwrap_or_else(|e| e.into_inner()).version;
            let pkg = match dec.next_package() {
                Ok(Some(p)) => p,
                Ok(None) => return Ok(()),
                Err(WireError::UnknownType { .. }) => {
                    limited!(
                        self.log,
                        warn!(%peer, "RTDE package of unknown type skipped")
                    );
                    continue;
                }
                Err(e) => return Err(e.into()),
            };
            let msg = ClientMessage::decode(pkg, version)?;
            self.handle(msg, state, id, peer, reply)?;
        }
    }

    fn handle(
        &self,
        msg: ClientMessage<'_>,
        state: &Mutex<ConnState>,
        id: u64,
        peer: SocketAddr,
        reply: &mut Vec<u8>,
    ) -> Result<(), ConnError> {
        let mut st = state.lock().unwrap_or_else(|e| e.into_inner());
        let version = st.version;
        match msg {
            ClientMessage::RequestProtocolVersion { version: v } => {
                let accepted = match ProtocolVersion::from_u16(v) {
                    Some(pv) if !st.started => {
                        st.version = pv;
                        true
                    }
                    _ => false,
                };
                limited!(
                    self.log,
                    info!(%peer, requested = v, accepted, "RTDE protocol version")
                );
                // The reply is in the format of the version now in force.
                ServerMessage::ProtocolVersionReply { accepted }.encode(st.version, reply)?;
            }
            ClientMessage::GetUrControlVersion => {
                ServerMessage::UrControlVersion(self.version()).encode(version, reply)?;
            }
            ClientMessage::TextMessage(t) => {
                limited!(
                    self.log,
                    info!(%peer, level = t.level, source = %Clipped(t.source, LOG_TEXT_MAX),
                          message = %Clipped(t.message, LOG_TEXT_MAX), "RTDE text message from client")
                );
            }
            ClientMessage::SetupOutputs {
                frequency,
                variables,
            } => {
                let max = self.persona.max_frequency_hz();
                let freq = frequency.unwrap_or(125.0_f64.min(max));
                let mut types = Vec::new();
                let mut vars = Vec::new();
                let mut all_found = true;
                for name in wire::split_list(variables) {
                    // A controller without this output (fault injection: `hide_output`).
                    let hidden = self.shared.faults().hides_output(name);
                    match wire::lookup_for(name, self.version()).filter(|_| !hidden) {
                        Some(info) => {
                            types.push(info.ty.name());
                            vars.push(resolve_output(name, info.ty));
                        }
                        None => {
                            types.push(NOT_FOUND);
                            all_found = false;
                        }
                    }
                }
                let type_list = types.join(",");
                let ok_freq = freq.is_finite() && freq > 0.0 && freq <= max + 1e-9;
                let ok = all_found
                    && ok_freq
                    && !vars.is_empty()
                    && !st.started
                    && st.outputs.len() < MAX_RECIPES;
                let recipe_id = if ok {
                    if version == ProtocolVersion::V1 {
                        st.outputs.clear();
                    }
                    st.last_out_id = st.last_out_id.wrapping_add(1).max(1);
                    let rid = st.last_out_id;
                    let period_ns = (1e9 / freq).round() as u64;
                    st.outputs.push(OutRecipe {
                        id: rid,
                        vars,
                        period_ns,
                        next_due_ns: 0,
                    });
                    rid
                } else {
                    0
                };
                limited!(
                    self.log,
                    info!(%peer, recipe_id, frequency_hz = freq, names = %Clipped(variables, LOG_TEXT_MAX),
                          types = %Clipped(&type_list, LOG_TEXT_MAX), "RTDE output recipe")
                );
                if !ok_freq {
                    limited!(
                        self.log,
                        warn!(%peer, frequency_hz = freq, max_hz = max, "RTDE output frequency out of range")
                    );
                }
                let rid = (version == ProtocolVersion::V2).then_some(recipe_id);
                ServerMessage::SetupOutputsReply {
                    recipe_id: rid,
                    types: &type_list,
                }
                .encode(version, reply)?;
            }
            ClientMessage::SetupInputs { variables } => {
                let mut owners = self.owners.lock().unwrap_or_else(|e| e.into_inner());
                let mut types = Vec::new();
                let mut names = Vec::new();
                let mut ftypes = Vec::new();
                let mut ok = !st.started && st.inputs.len() < MAX_RECIPES;
                for name in wire::split_list(variables) {
                    match wire::lookup_for(name, self.version()).filter(|i| i.is_input()) {
                        Some(info) => {
                            if owners.get(name).is_some_and(|o| *o != id) {
                                types.push(IN_USE);
                                ok = false;
                            } else {
                                types.push(info.ty.name());
                            }
                            names.push(name.to_string());
                            ftypes.push(info.ty);
                        }
                        None => {
                            types.push(NOT_FOUND);
                            ok = false;
                        }
                    }
                }
                ok &= !names.is_empty();
                let type_list = types.join(",");
                let recipe_id = if ok {
                    for n in &names {
                        owners.insert(n.clone(), id);
                    }
                    st.last_in_id = st.last_in_id.wrapping_add(1).max(1);
                    let rid = st.last_in_id;
                    st.inputs.push(InRecipe {
                        id: rid,
                        names,
                        types: ftypes,
                    });
                    rid
                } else {
                    0
                };
                limited!(
                    self.log,
                    info!(%peer, recipe_id, names = %Clipped(variables, LOG_TEXT_MAX),
                          types = %Clipped(&type_list, LOG_TEXT_MAX), "RTDE input recipe")
                );
                ServerMessage::SetupInputsReply {
                    recipe_id,
                    types: &type_list,
                }
                .encode(version, reply)?;
            }
            ClientMessage::Start => {
                let accepted = !st.outputs.is_empty() || !st.inputs.is_empty();
                if accepted {
                    st.started = true;
                    for r in &mut st.outputs {
                        r.next_due_ns = 0;
                    }
                }
                limited!(self.log, info!(%peer, accepted, "RTDE start"));
                ServerMessage::StartReply { accepted }.encode(version, reply)?;
            }
            ClientMessage::Pause => {
                st.started = false;
                limited!(self.log, info!(%peer, "RTDE pause"));
                ServerMessage::PauseReply { accepted: true }.encode(version, reply)?;
            }
            ClientMessage::DataPackage { recipe_id, payload } => {
                let Some(r) = st.inputs.iter().find(|r| r.id == recipe_id) else {
                    limited!(
                        self.log,
                        warn!(%peer, recipe_id, "RTDE input data for an unknown recipe ignored")
                    );
                    let text = format!("unknown input recipe id {recipe_id}");
                    ServerMessage::TextMessage(TextMessage {
                        message: &text,
                        source: "urcem-sim",
                        level: 1,
                    })
                    .encode(version, reply)?;
                    return Ok(());
                };
                let mut values = [Value::Bool(false); 64];
                let n = r.types.len();
                if n > values.len() {
                    return Err(ConnError::Protocol(format!(
                        "input recipe {recipe_id} has {n} fields"
                    )));
                }
                wire::decode_fields(payload, &r.types, &mut values[..n])?;
                let names = r.names.clone();
                if !st.started && !st.warned_inputs_before_start {
                    // A controller applies input packages without a start (ur_rtde's RTDEIOInterface never sends
                    // one); only output packages wait for it.
                    limited!(
                        self.log,
                        info!(%peer, "RTDE input data without a start: applied")
                    );
                    st.warned_inputs_before_start = true;
                }
                drop(st);
                let mut ctrl = self.shared.ctrl();
                let mut outs = OutputWrites::default();
                for (name, v) in names.iter().zip(values.iter()) {
                    apply_input(&mut ctrl, name, *v, &mut outs);
                }
                outs.apply(&mut ctrl);
                debug!(recipe_id, "RTDE inputs applied");
            }
        }
        Ok(())
    }
}

fn output_loop(
    shared: &Shared,
    writer: &Mutex<TcpStream>,
    state: &Mutex<ConnState>,
    done: &std::sync::atomic::AtomicBool,
    log: &Mutex<LogLimit>,
    peer: SocketAddr,
    first_tick: u64,
) {
    // Cycles after the connection was accepted are sent, however late this thread starts.
    let mut last_tick = first_tick;
    let mut buf = Vec::with_capacity(4096);
    let mut snaps = Vec::with_capacity(super::sim::RECENT);
    while !done.load(Ordering::SeqCst) && !shared.is_shutdown() {
        snaps.clear();
        shared.wait_newer(last_tick, Duration::from_millis(100), &mut snaps);
        let Some(last) = snaps.last() else { continue };
        last_tick = last.tick;
        buf.clear();
        let mut st = state.lock().unwrap_or_else(|e| e.into_inner());
        if !st.started {
            continue;
        }
        let version = st.version;
        for snap in &snaps {
            for r in &mut st.outputs {
                // The controller's clock went back (a restart): schedule from its new time.
                if snap.time_ns + r.period_ns < r.next_due_ns {
                    r.next_due_ns = 0;
                }
                if snap.time_ns < r.next_due_ns {
                    continue;
                }
                // Absolute schedule on controller time; after a long stall, resume from now rather than burst.
                r.next_due_ns = if r.next_due_ns == 0 || snap.time_ns >= r.next_due_ns + r.period_ns
                {
                    snap.time_ns + r.period_ns
                } else {
                    r.next_due_ns + r.period_ns
                };
                let start = wire::begin_package(&mut buf, PackageType::DataPackage);
                if version == ProtocolVersion::V2 {
                    buf.push(r.id);
                }
                for v in &r.vars {
                    value(*v, snap).encode(&mut buf);
                }
                if let Err(e) = wire::finish_package(&mut buf, start) {
                    limited!(
                        log,
                        warn!(%peer, error = %e, "RTDE output recipe too large")
                    );
                    buf.truncate(start);
                }
            }
        }
        drop(st);
        if buf.is_empty() {
            continue;
        }
        if let Err(e) = writer
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .write_all(&buf)
        {
            debug!(%peer, error = %e, "RTDE output write failed");
            return;
        }
    }
}

/// Why a connection was closed.
#[derive(Debug, thiserror::Error)]
pub enum ConnError {
    /// Socket error.
    #[error("socket: {0}")]
    Io(#[from] std::io::Error),
    /// A malformed package.
    #[error("bad package: {0}")]
    Wire(#[from] WireError),
    /// A package that is well-formed but not acceptable.
    #[error("protocol: {0}")]
    Protocol(String),
}

const _: () = assert!(N_REGISTERS == 48);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::standin::arm::ArmConfig;
    use crate::standin::controller::ControllerConfig;
    use proptest::prelude::*;

    fn fresh_state() -> Mutex<ConnState> {
        Mutex::new(ConnState {
            version: ProtocolVersion::V1,
            started: false,
            outputs: Vec::new(),
            inputs: Vec::new(),
            last_out_id: 0,
            last_in_id: 0,
            warned_inputs_before_start: false,
        })
    }

    fn well_formed() -> impl Strategy<Value = Vec<u8>> {
        // Valid-looking packages: correct header, a known type, random payloads, so the fuzzing reaches the
        // handlers and not only the framing.
        let one = (
            prop::sample::select(b"VvMOISPU".to_vec()),
            prop::collection::vec(any::<u8>(), 0..64),
        )
            .prop_map(|(t, mut p)| {
                if t == b'O' || t == b'I' {
                    // Sometimes a real name list.
                    if p.first().is_some_and(|b| b % 2 == 0) {
                        p = b"timestamp,input_int_register_24,actual_q,".to_vec();
                    }
                }
                let mut b = ((p.len() + 3) as u16).to_be_bytes().to_vec();
                b.push(t);
                b.extend_from_slice(&p);
                b
            });
        prop::collection::vec(one, 0..12).prop_map(|v| v.concat())
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic_or_move_the_arm(
            bytes in prop_oneof![prop::collection::vec(any::<u8>(), 0..512), well_formed()],
            chunk in 1usize..64,
        ) {
            let cfg = ControllerConfig {
                arm: ArmConfig { start_running: true, ..ArmConfig::ideal() },
                ..Default::default()
            };
            let shared = Shared::new(Controller::new(cfg));
            let server = RtdeServer::new(shared.clone(), Persona::ESeries);
            let state = fresh_state();
            let peer: SocketAddr = "127.0.0.1:1".parse().unwrap();
            let mut dec = PackageDecoder::with_max_package_len(MAX_CLIENT_PACKAGE);
            let mut reply = Vec::new();
            for c in bytes.chunks(chunk) {
                if dec.push(c).is_err() {
                    break;
                }
                if server.process(&mut dec, &state, 1, peer, &mut reply).is_err() {
                    break;
                }
            }
            // Every reply the server produced is well framed, package after package.
            let mut off = 0;
            while off < reply.len() {
                prop_assert!(reply.len() - off >= 3);
                let n = u16::from_be_bytes([reply[off], reply[off + 1]]) as usize;
                prop_assert!(n >= 3 && off + n <= reply.len());
                prop_assert!(drivers::rtde::wire::Package::parse(&reply[off..off + n]).is_ok());
                off += n;
            }
            shared.step(10);
            prop_assert!(shared.ctrl().arm().at_rest());
        }
    }
}
