//! The fixed-size frames that urcem processes exchange (ARCHITECTURE.md, "IPC").
//!
//! Every frame is `#[repr(C)]`, `Copy`, [`ZeroCopySend`] with an explicit type name, has no pointers, starts with a
//! [`Header`], and has its size and alignment asserted at compile time. A frame's [`Frame::LAYOUT`] is a hash of its
//! name, version, size, alignment and field offsets: a peer built from other sources is refused on open.

use iceoryx2::prelude::ZeroCopySend;

use crate::validate::{FrameError, check_finite};

/// Degrees of freedom of the arm. The frames are sized for a 6-axis arm.
pub const DOF: usize = 6;
/// Maximum number of steps in a [`VelocitySegment`].
pub const MAX_SEGMENT_STEPS: usize = 64;
/// Maximum number of bodies in a [`MocapFrame`].
pub const MAX_BODIES: usize = 32;
/// Maximum number of targets in a [`TaskCommand`].
pub const MAX_TARGETS: usize = 8;
/// Number of cost-term slots in a [`PlannerStatus`].
pub const MAX_COST_TERMS: usize = 8;
/// Length of a body name, bytes (UTF-8, NUL-padded).
pub const NAME_LEN: usize = 32;

/// The header that starts every frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::Header")]
pub struct Header {
    /// Sequence number, set by the publisher: 0 for the first frame, +1 per frame.
    pub seq: u64,
    /// CLOCK_MONOTONIC of the publisher when the frame was made, ns.
    pub stamp_ns: u64,
    /// The source's own clock where there is one (robot controller time, mocap system time), ns; 0 if none.
    pub source_stamp_ns: u64,
    /// Layout hash of the frame type ([`Frame::LAYOUT`]), set by the publisher, checked by every subscriber.
    pub layout: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

/// What every frame type provides to the IPC layer.
pub trait Frame: Copy + core::fmt::Debug + ZeroCopySend + Send + 'static {
    /// Service name below the domain, e.g. `urcem/joint_state`.
    const SERVICE: &'static str;
    /// Layout hash: a peer with another value is refused.
    const LAYOUT: u32;
    /// A human-readable name for logs and errors.
    const NAME: &'static str;
    /// The header.
    fn header(&self) -> &Header;
    /// The header, mutable (the publisher stamps seq and layout).
    fn header_mut(&mut self) -> &mut Header;
    /// Checks values: finite floats, counts in range, step sizes > 0. The header's layout is checked separately.
    fn validate(&self) -> Result<(), FrameError>;
    /// An all-zero frame (every frame is plain old data; zero is a valid bit pattern).
    fn zeroed() -> Self;
}

/// FNV-1a over bytes, usable in const context.
const fn fnv1a(mut h: u32, bytes: &[u8]) -> u32 {
    let mut i = 0;
    while i < bytes.len() {
        h ^= bytes[i] as u32;
        h = h.wrapping_mul(0x0100_0193);
        i += 1;
    }
    h
}

const fn fnv1a_u64(h: u32, v: u64) -> u32 {
    fnv1a(h, &v.to_le_bytes())
}

/// Layout hash from a name, a version, size, alignment and field offsets.
#[doc(hidden)]
pub const fn layout_hash(
    name: &str,
    version: u32,
    size: usize,
    align: usize,
    offsets: &[usize],
) -> u32 {
    let mut h = fnv1a(0x811c_9dc5, name.as_bytes());
    h = fnv1a_u64(h, version as u64);
    h = fnv1a_u64(h, size as u64);
    h = fnv1a_u64(h, align as u64);
    let mut i = 0;
    while i < offsets.len() {
        h = fnv1a_u64(h, offsets[i] as u64);
        i += 1;
    }
    h
}

/// Implements [`Frame`] and the compile-time layout checks for a frame type.
macro_rules! frame {
    ($ty:ident, $service:expr, version $version:expr, size $size:expr, align $align:expr, fields [$($field:ident),* $(,)?]) => {
        const _: () = assert!(core::mem::size_of::<$ty>() == $size, concat!("size of ", stringify!($ty), " changed"));
        const _: () = assert!(core::mem::align_of::<$ty>() == $align, concat!("alignment of ", stringify!($ty), " changed"));
        const _: () = assert!(core::mem::offset_of!($ty, header) == 0, concat!(stringify!($ty), " must start with its header"));
        impl Frame for $ty {
            const SERVICE: &'static str = $service;
            const NAME: &'static str = stringify!($ty);
            const LAYOUT: u32 = layout_hash(
                stringify!($ty),
                $version,
                core::mem::size_of::<$ty>(),
                core::mem::align_of::<$ty>(),
                &[$(core::mem::offset_of!($ty, $field)),*],
            );
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
            fn validate(&self) -> Result<(), FrameError> {
                self.check()
            }
            fn zeroed() -> Self {
                // SAFETY: the frame is #[repr(C)] plain old data made of integers, floats, and arrays of them
                // (ZeroCopySend forbids pointers); the all-zero bit pattern is a valid value of each.
                unsafe { core::mem::zeroed() }
            }
        }
        impl Default for $ty {
            fn default() -> Self {
                <$ty as Frame>::zeroed()
            }
        }
    };
}

// ---------------------------------------------------------------------------------------------------------------
// JointState

/// The servo loop's state machine (ARCHITECTURE.md, "The servo's faults"), as published in [`JointState::servo_state`]
/// and [`ServoStatus`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ServoState {
    /// Connecting to the robot (RTDE handshake, control program upload).
    Connect = 0,
    /// Connected, robot RUNNING/NORMAL/PLAYING, holding still, waiting for a usable segment.
    Ready = 1,
    /// Following a segment.
    Following = 2,
    /// Ramping to zero velocity on its own (no usable segment, off plan, stale).
    Stopping = 3,
    /// Not commanding motion: a latched fault whose cause is gone (waits for an operator's acknowledgement), an
    /// operator stop, or before the first start a robot that is not ready yet.
    Stopped = 4,
    /// A latched fault whose cause is still present (protective stop, link loss, implausible data, ...): the arm
    /// is stopped; it resumes only after the cause is gone and an operator acknowledged.
    Faulted = 5,
}

impl ServoState {
    /// Decodes the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Connect,
            1 => Self::Ready,
            2 => Self::Following,
            3 => Self::Stopping,
            4 => Self::Stopped,
            5 => Self::Faulted,
            _ => return None,
        })
    }
}

/// Robot state, published by urcem-servo every servo tick (125 Hz) on `urcem/joint_state`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::JointState")]
pub struct JointState {
    /// Common header; `stamp_ns` is the servo tick time, `source_stamp_ns` the controller's timestamp.
    pub header: Header,
    /// Measured joint positions, rad.
    pub q: [f64; DOF],
    /// Measured joint velocities, rad/s.
    pub qd: [f64; DOF],
    /// The controller's target joint positions (RTDE `target_q`), rad.
    pub q_target: [f64; DOF],
    /// The controller's target joint velocities (RTDE `target_qd`), rad/s.
    pub qd_target: [f64; DOF],
    /// The velocity urcem-servo commanded at this tick, rad/s.
    pub qd_cmd: [f64; DOF],
    /// The acceleration of urcem-servo's command at this tick, rad/s².
    pub qdd_cmd: [f64; DOF],
    /// Sequence number of the segment being followed (0 if none).
    pub segment_seq: u64,
    /// Robot mode (RTDE `robot_mode`: 7 RUNNING, 5 IDLE, 3 POWER_OFF, ...).
    pub robot_mode: i32,
    /// Safety mode (RTDE `safety_mode`: 1 NORMAL, 3 PROTECTIVE_STOP, 6/7 emergency stops, ...).
    pub safety_mode: i32,
    /// Runtime state (RTDE `runtime_state`: 2 PLAYING, 1 STOPPED, ...).
    pub runtime_state: i32,
    /// [`ServoState`] as u32.
    pub servo_state: u32,
}
frame!(JointState, "urcem/joint_state", version 1, size 344, align 8,
       fields [header, q, qd, q_target, qd_target, qd_cmd, qdd_cmd, segment_seq, robot_mode, safety_mode,
               runtime_state, servo_state]);

impl JointState {
    fn check(&self) -> Result<(), FrameError> {
        check_finite("q", &self.q)?;
        check_finite("qd", &self.qd)?;
        check_finite("q_target", &self.q_target)?;
        check_finite("qd_target", &self.qd_target)?;
        check_finite("qd_cmd", &self.qd_cmd)?;
        check_finite("qdd_cmd", &self.qdd_cmd)?;
        if ServoState::from_u32(self.servo_state).is_none() {
            return Err(FrameError::OutOfRange {
                field: "servo_state",
                value: self.servo_state as i64,
                max: 5,
            });
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------------------------
// MocapFrame

/// What a tracked body is to the planner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum BodyRole {
    /// Tracked but without a role (logged only).
    None = 0,
    /// An obstacle to keep clear of ([`MocapBody::shape`] and [`MocapBody::size`] describe it).
    Obstacle = 1,
    /// A goal pose for the TCP.
    Goal = 2,
    /// An object the robot may push.
    Pushable = 3,
}

impl BodyRole {
    /// Decodes the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::None,
            1 => Self::Obstacle,
            2 => Self::Goal,
            3 => Self::Pushable,
            _ => return None,
        })
    }
}

/// Shape of a tracked obstacle or object, in its body frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum BodyShape {
    /// No shape (goal, or an untracked role).
    None = 0,
    /// Sphere: `size[0]` = radius, m.
    Sphere = 1,
    /// Box: `size` = half extents, m.
    Box = 2,
    /// Capsule along the body z axis: `size[0]` = radius, `size[1]` = half length of the segment, m.
    Capsule = 3,
}

impl BodyShape {
    /// Decodes the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::None,
            1 => Self::Sphere,
            2 => Self::Box,
            3 => Self::Capsule,
            _ => return None,
        })
    }
}

/// [`MocapBody::flags`] bit: the body is tracked and fresh.
pub const BODY_VALID: u32 = 1;

/// One tracked body, in the robot base frame.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::MocapBody")]
pub struct MocapBody {
    /// The mocap system's id of the body (NatNet rigid body id, VRPN sensor index).
    pub id: i32,
    /// [`BodyRole`] as u32.
    pub role: u32,
    /// [`BodyShape`] as u32.
    pub shape: u32,
    /// Bit 0 ([`BODY_VALID`]): tracked and not older than the configured staleness bound.
    pub flags: u32,
    /// Body name, UTF-8, NUL-padded.
    pub name: [u8; NAME_LEN],
    /// Position in the robot base frame, m.
    pub pos: [f64; 3],
    /// Orientation in the robot base frame, unit quaternion (w, x, y, z).
    pub quat: [f64; 4],
    /// Shape size, m (see [`BodyShape`]).
    pub size: [f64; 3],
    /// Time since the body was last seen tracked, at `header.stamp_ns`, ns.
    pub age_ns: u64,
    /// The mocap system's mean marker error for the body, m (0 if unknown).
    pub mean_error: f64,
}

impl MocapBody {
    /// The name as a string (up to the first NUL; invalid UTF-8 gives "").
    pub fn name_str(&self) -> &str {
        name_from_bytes(&self.name)
    }
    /// Sets the name, truncated to [`NAME_LEN`] bytes at a character boundary.
    pub fn set_name(&mut self, name: &str) {
        self.name = name_to_bytes(name);
    }
    /// Whether the valid flag is set.
    pub fn is_valid(&self) -> bool {
        self.flags & BODY_VALID != 0
    }
}

/// Decodes a NUL-padded name.
pub fn name_from_bytes(bytes: &[u8; NAME_LEN]) -> &str {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(NAME_LEN);
    core::str::from_utf8(&bytes[..end]).unwrap_or("")
}

/// Encodes a name, NUL-padded, truncated at a character boundary.
pub fn name_to_bytes(name: &str) -> [u8; NAME_LEN] {
    let mut out = [0u8; NAME_LEN];
    let mut end = name.len().min(NAME_LEN);
    while !name.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&name.as_bytes()[..end]);
    out
}

/// Tracked bodies, published by urcem-mocap per mocap frame on `urcem/mocap`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::MocapFrame")]
pub struct MocapFrame {
    /// Common header; `stamp_ns` is the local receive time of the packet, `source_stamp_ns` the mocap system's.
    pub header: Header,
    /// The mocap system's frame number.
    pub frame_number: u64,
    /// Number of valid entries in `bodies` (≤ [`MAX_BODIES`]).
    pub n_bodies: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Bodies; entries past `n_bodies` are ignored.
    pub bodies: [MocapBody; MAX_BODIES],
}
frame!(MocapFrame, "urcem/mocap", version 1, size 4656, align 8,
       fields [header, frame_number, n_bodies, reserved, bodies]);

impl MocapFrame {
    /// The bodies in use.
    pub fn bodies(&self) -> &[MocapBody] {
        &self.bodies[..(self.n_bodies as usize).min(MAX_BODIES)]
    }

    fn check(&self) -> Result<(), FrameError> {
        if self.n_bodies as usize > MAX_BODIES {
            return Err(FrameError::OutOfRange {
                field: "n_bodies",
                value: self.n_bodies as i64,
                max: MAX_BODIES as i64,
            });
        }
        for b in self.bodies() {
            check_finite("bodies.pos", &b.pos)?;
            check_finite("bodies.quat", &b.quat)?;
            check_finite("bodies.size", &b.size)?;
            check_finite("bodies.mean_error", &[b.mean_error])?;
            if BodyRole::from_u32(b.role).is_none() {
                return Err(FrameError::OutOfRange {
                    field: "bodies.role",
                    value: b.role as i64,
                    max: 3,
                });
            }
            if BodyShape::from_u32(b.shape).is_none() {
                return Err(FrameError::OutOfRange {
                    field: "bodies.shape",
                    value: b.shape as i64,
                    max: 3,
                });
            }
            if b.size.iter().any(|&s| s < 0.0) {
                return Err(FrameError::Invalid {
                    field: "bodies.size",
                    reason: "negative size",
                });
            }
            let n2: f64 = b.quat.iter().map(|v| v * v).sum();
            if b.is_valid() && (n2 - 1.0).abs() > 1e-3 {
                return Err(FrameError::Invalid {
                    field: "bodies.quat",
                    reason: "not a unit quaternion",
                });
            }
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------------------------
// VelocitySegment

/// The plan the servo loop follows (ARCHITECTURE.md, "Segments"), published by urcem-planner on `urcem/segment`.
///
/// It describes joint velocities over `[t0_ns, t0_ns + (n-1)·dt_ns]`, sampled on a grid of `n` steps; the servo loop
/// interpolates at its own tick times. Every segment ends at rest.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::VelocitySegment")]
pub struct VelocitySegment {
    /// Common header; `stamp_ns` is when the plan was published.
    pub header: Header,
    /// `seq` of the [`JointState`] it was planned from.
    pub planned_from: u64,
    /// `stamp_ns` of that [`JointState`], ns (for the staleness check).
    pub planned_from_stamp_ns: u64,
    /// CLOCK_MONOTONIC time of step 0, ns.
    pub t0_ns: u64,
    /// Step size, ns (> 0).
    pub dt_ns: u64,
    /// Number of steps in use (2 ≤ n ≤ [`MAX_SEGMENT_STEPS`]).
    pub n: u32,
    /// The newest [`MocapFrame`] the plan had folded in: its `header.seq + 1`, truncated to 32 bits (0: none).
    /// For debugging and for replaying a recording in lock step.
    pub mocap_seq: u32,
    /// Total cost of the plan (dimensionless).
    pub cost: f64,
    /// Planned joint velocities per step, rad/s.
    pub qd: [[f64; DOF]; MAX_SEGMENT_STEPS],
    /// Planned joint positions per step, rad.
    pub q: [[f64; DOF]; MAX_SEGMENT_STEPS],
    /// Planned joint accelerations per step, rad/s².
    pub qdd: [[f64; DOF]; MAX_SEGMENT_STEPS],
}
frame!(VelocitySegment, "urcem/segment", version 1, size 9296, align 8,
       fields [header, planned_from, planned_from_stamp_ns, t0_ns, dt_ns, n, mocap_seq, cost, qd, q, qdd]);

impl VelocitySegment {
    fn check(&self) -> Result<(), FrameError> {
        let n = self.n as usize;
        if !(2..=MAX_SEGMENT_STEPS).contains(&n) {
            return Err(FrameError::OutOfRange {
                field: "n",
                value: n as i64,
                max: MAX_SEGMENT_STEPS as i64,
            });
        }
        if self.dt_ns == 0 {
            return Err(FrameError::Invalid {
                field: "dt_ns",
                reason: "step size is zero",
            });
        }
        check_finite("cost", &[self.cost])?;
        for k in 0..n {
            check_finite("qd", &self.qd[k])?;
            check_finite("q", &self.q[k])?;
            check_finite("qdd", &self.qdd[k])?;
        }
        Ok(())
    }

    /// End time of the segment, ns.
    pub fn t_end_ns(&self) -> u64 {
        self.t0_ns + (self.n.max(1) as u64 - 1) * self.dt_ns
    }
}

// ---------------------------------------------------------------------------------------------------------------
// TaskCommand

/// What the planner is asked to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum TaskKind {
    /// Keep the scene's own task.
    SceneDefault = 0,
    /// Reach the target poses in turn.
    Reach = 1,
    /// Push the scene's pushable object to the target positions (pads) in turn.
    Push = 2,
    /// Follow a mocap body (`body_name`, else `body_id`) as a moving goal, at `offset` in the body's frame.
    FollowBody = 3,
    /// Hold the current position (plan to rest where the TCP is).
    Hold = 4,
    /// Cancel the current task and hold where the TCP is.
    Cancel = 5,
    /// Reach joint positions: `targets[i][..6]`, rad (the goal is their TCP pose).
    Joints = 6,
}

impl TaskKind {
    /// Every kind, in wire order.
    pub const ALL: [TaskKind; 7] = [
        Self::SceneDefault,
        Self::Reach,
        Self::Push,
        Self::FollowBody,
        Self::Hold,
        Self::Cancel,
        Self::Joints,
    ];

    /// Decodes the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }

    /// Short name for logs, the CLI and recordings.
    pub fn name(self) -> &'static str {
        match self {
            Self::SceneDefault => "scene",
            Self::Reach => "goto",
            Self::Push => "push",
            Self::FollowBody => "follow",
            Self::Hold => "hold",
            Self::Cancel => "cancel",
            Self::Joints => "joints",
        }
    }
}

/// [`TaskCommand::flags`] bit: `weights` overrides the scene's cost weights.
pub const TASK_WEIGHTS_OVERRIDE: u32 = 1;

/// A task for the planner, published by `urcem task` (or any program) on `urcem/task`. The planner answers in
/// [`TaskStatus`]: the task is accepted (active) or rejected with the reason, then ends reached, failed,
/// preempted by a newer task, or cancelled. A rejected task never moves the arm and leaves the current one running.
///
/// Tolerances, speed and timeout of 0 mean the defaults: [`TASK_DEFAULT_POS_TOLERANCE`],
/// [`TASK_DEFAULT_ROT_TOLERANCE`], full speed, no timeout.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::TaskCommand")]
pub struct TaskCommand {
    /// Common header.
    pub header: Header,
    /// [`TaskKind`] as u32.
    pub kind: u32,
    /// Number of targets in use (≤ [`MAX_TARGETS`]).
    pub n_targets: u32,
    /// Targets: position (m, base frame) then orientation (w, x, y, z). For push, only x, y matter; for
    /// [`TaskKind::Joints`], the six joint positions (rad) then 0.
    pub targets: [[f64; 7]; MAX_TARGETS],
    /// Cost weights (w_pos, w_rot, w_col), used when `flags` has [`TASK_WEIGHTS_OVERRIDE`].
    pub weights: [f64; 3],
    /// Mocap body id for [`TaskKind::FollowBody`] when `body_name` is empty.
    pub body_id: i32,
    /// Flags ([`TASK_WEIGHTS_OVERRIDE`]).
    pub flags: u32,
    /// The task's id, chosen by the sender (non-zero, unique per sender; [`task_id`] makes one). 0: an
    /// anonymous command (a scene tool), answered under id 0.
    pub id: u64,
    /// Position tolerance of every target, m (0: [`TASK_DEFAULT_POS_TOLERANCE`]).
    pub pos_tolerance_m: f64,
    /// Orientation tolerance of every target, rad (0: [`TASK_DEFAULT_ROT_TOLERANCE`]).
    pub rot_tolerance_rad: f64,
    /// Fraction of the planner's joint speed limits, (0, 1] (0: 1).
    pub speed: f64,
    /// The task fails when not reached within this long after it was accepted, s (0: no timeout).
    pub timeout_s: f64,
    /// [`TaskKind::FollowBody`]: the goal in the body's frame, position (m) then orientation (w, x, y, z); all
    /// zero means the body's own pose.
    pub offset: [f64; 7],
    /// [`TaskKind::FollowBody`]: the mocap body's name (NUL-padded; empty: use `body_id`).
    pub body_name: [u8; NAME_LEN],
}
frame!(TaskCommand, "urcem/task", version 2, size 648, align 8,
       fields [header, kind, n_targets, targets, weights, body_id, flags, id, pos_tolerance_m, rot_tolerance_rad,
               speed, timeout_s, offset, body_name]);

/// Position tolerance of a task target when its command gives none, m.
pub const TASK_DEFAULT_POS_TOLERANCE: f64 = 0.001;
/// Orientation tolerance of a task target when its command gives none, rad.
pub const TASK_DEFAULT_ROT_TOLERANCE: f64 = 0.02;

/// A task id from the sender's process id and the clock: non-zero, and different for every call in practice.
pub fn task_id() -> u64 {
    let pid = std::process::id() as u64;
    let t = crate::clock::monotonic_ns();
    (pid << 40 ^ t ^ (t >> 24)).max(1)
}

impl TaskCommand {
    /// The body name of a follow task (up to the first NUL).
    pub fn body_name_str(&self) -> &str {
        name_from_bytes(&self.body_name)
    }

    /// The targets in use.
    pub fn targets(&self) -> &[[f64; 7]] {
        &self.targets[..(self.n_targets as usize).min(MAX_TARGETS)]
    }

    /// Structure only (kind, count, weights): the values of a task (finite targets, unit quaternions, tolerances,
    /// reachability) are the planner's to judge, so that it can reject them with the reason in [`TaskStatus`]
    /// instead of the frame vanishing in the subscriber.
    fn check(&self) -> Result<(), FrameError> {
        if TaskKind::from_u32(self.kind).is_none() {
            return Err(FrameError::OutOfRange {
                field: "kind",
                value: self.kind as i64,
                max: TaskKind::ALL.len() as i64 - 1,
            });
        }
        let n = self.n_targets as usize;
        if n > MAX_TARGETS {
            return Err(FrameError::OutOfRange {
                field: "n_targets",
                value: n as i64,
                max: MAX_TARGETS as i64,
            });
        }
        check_finite("weights", &self.weights)?;
        if self.weights.iter().any(|&w| w < 0.0) {
            return Err(FrameError::Invalid {
                field: "weights",
                reason: "negative weight",
            });
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------------------------
// TaskStatus

/// Where a task stands ([`TaskOutcome::state`], of [`TaskStatus::current`] and each ended task).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum TaskState {
    /// No task yet (the planner has not ticked).
    None = 0,
    /// Accepted and being carried out (a hold or follow task stays active until another task replaces it).
    Active = 1,
    /// Every target reached within its tolerances (the planner holds the last one).
    Reached = 2,
    /// Refused when it arrived ([`TaskReason`] says why); it never moved the arm.
    Rejected = 3,
    /// Given up ([`TaskReason`]: timeout, no progress); the planner holds where the arm is.
    Failed = 4,
    /// Replaced by a newer task before it ended; the motion went on continuously into the new one.
    Preempted = 5,
    /// Ended by a cancel command; the planner holds where the arm is.
    Cancelled = 6,
}

impl TaskState {
    /// Every state, in wire order.
    pub const ALL: [TaskState; 7] = [
        Self::None,
        Self::Active,
        Self::Reached,
        Self::Rejected,
        Self::Failed,
        Self::Preempted,
        Self::Cancelled,
    ];

    /// Decodes the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }

    /// Whether the task has ended (every state but None and Active).
    pub fn is_final(self) -> bool {
        !matches!(self, Self::None | Self::Active)
    }

    /// Lower-case name for the CLI and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Active => "active",
            Self::Reached => "reached",
            Self::Rejected => "rejected",
            Self::Failed => "failed",
            Self::Preempted => "preempted",
            Self::Cancelled => "cancelled",
        }
    }
}

/// Why a task was rejected or failed ([`TaskOutcome::reason`]); the outcome's `detail`
/// names the target and the numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum TaskReason {
    /// Nothing to report.
    None = 0,
    /// A target value is NaN or infinite.
    NotFinite = 1,
    /// A target orientation is not a unit quaternion (zero length included).
    BadQuaternion = 2,
    /// A tolerance is out of its range.
    ToleranceOutOfRange = 3,
    /// The speed fraction is out of (0, 1].
    SpeedOutOfRange = 4,
    /// The timeout is out of its range.
    TimeoutOutOfRange = 5,
    /// A task that needs targets has none.
    NoTargets = 6,
    /// No inverse kinematics solution of a target pose within the joint limits.
    OutOfReach = 7,
    /// Joint targets outside the joint limits.
    OutsideJointLimits = 8,
    /// Every configuration that reaches the target is within an obstacle's safety distance.
    InsideObstacle = 9,
    /// The mocap body to follow is not in the mocap stream.
    UnknownBody = 10,
    /// This planner cannot do the kind of task (e.g. push without a pushable in the scene).
    Unsupported = 11,
    /// Not reached within the task's timeout.
    Timeout = 12,
    /// The arm came to rest without getting closer for a while (blocked by an obstacle, or a pose the plans cannot
    /// reach safely).
    NoProgress = 13,
}

impl TaskReason {
    /// Every reason, in wire order.
    pub const ALL: [TaskReason; 14] = [
        Self::None,
        Self::NotFinite,
        Self::BadQuaternion,
        Self::ToleranceOutOfRange,
        Self::SpeedOutOfRange,
        Self::TimeoutOutOfRange,
        Self::NoTargets,
        Self::OutOfReach,
        Self::OutsideJointLimits,
        Self::InsideObstacle,
        Self::UnknownBody,
        Self::Unsupported,
        Self::Timeout,
        Self::NoProgress,
    ];

    /// Decodes the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }

    /// Snake-case name for the CLI and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::NotFinite => "not_finite",
            Self::BadQuaternion => "bad_quaternion",
            Self::ToleranceOutOfRange => "tolerance_out_of_range",
            Self::SpeedOutOfRange => "speed_out_of_range",
            Self::TimeoutOutOfRange => "timeout_out_of_range",
            Self::NoTargets => "no_targets",
            Self::OutOfReach => "out_of_reach",
            Self::OutsideJointLimits => "outside_joint_limits",
            Self::InsideObstacle => "inside_obstacle",
            Self::UnknownBody => "unknown_body",
            Self::Unsupported => "unsupported",
            Self::Timeout => "timeout",
            Self::NoProgress => "no_progress",
        }
    }
}

/// Length of a task outcome's detail text, bytes (UTF-8, NUL-padded).
pub const TASK_DETAIL_LEN: usize = 128;
/// Ended tasks a [`TaskStatus`] keeps, newest first.
pub const TASK_RECENT: usize = 8;

/// How a task ended (or, for the current task, where it stands).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::TaskOutcome")]
pub struct TaskOutcome {
    /// [`TaskCommand::id`].
    pub id: u64,
    /// [`TaskKind`] as u32.
    pub kind: u32,
    /// [`TaskState`] as u32.
    pub state: u32,
    /// [`TaskReason`] as u32.
    pub reason: u32,
    /// The target it ended at (or was rejected for).
    pub goal_index: u32,
    /// Targets in the task.
    pub n_goals: u32,
    /// Targets reached.
    pub goals_reached: u32,
    /// TCP position error to the current (final) target, m, measured from the arm's joint state.
    pub pos_err_m: f64,
    /// TCP orientation error to it, rad.
    pub rot_err_rad: f64,
    /// The task's position tolerance, m.
    pub pos_tolerance_m: f64,
    /// The task's orientation tolerance, rad.
    pub rot_tolerance_rad: f64,
    /// When the planner accepted (or rejected) it, on the joint states' clock, ns.
    pub started_ns: u64,
    /// When it ended, ns (0 while active).
    pub ended_ns: u64,
    /// What happened, for people (e.g. "target 2: no inverse kinematics solution within the joint limits").
    pub detail: [u8; TASK_DETAIL_LEN],
}

impl TaskOutcome {
    /// The detail text.
    pub fn detail_str(&self) -> &str {
        let end = self
            .detail
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(TASK_DETAIL_LEN);
        core::str::from_utf8(&self.detail[..end]).unwrap_or("")
    }

    /// Sets the detail text, truncated at a character boundary.
    pub fn set_detail(&mut self, text: &str) {
        self.detail = [0; TASK_DETAIL_LEN];
        let mut end = text.len().min(TASK_DETAIL_LEN);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        self.detail[..end].copy_from_slice(&text.as_bytes()[..end]);
    }

    /// The state (None for a value out of range; frames are validated on receive).
    pub fn state(&self) -> TaskState {
        TaskState::from_u32(self.state).unwrap_or(TaskState::None)
    }

    /// The reason.
    pub fn reason(&self) -> TaskReason {
        TaskReason::from_u32(self.reason).unwrap_or(TaskReason::None)
    }

    /// The kind.
    pub fn kind(&self) -> TaskKind {
        TaskKind::from_u32(self.kind).unwrap_or(TaskKind::SceneDefault)
    }

    fn check(&self, field: &'static str) -> Result<(), FrameError> {
        for (v, max) in [
            (self.kind, TaskKind::ALL.len()),
            (self.state, TaskState::ALL.len()),
            (self.reason, TaskReason::ALL.len()),
        ] {
            if v as usize >= max {
                return Err(FrameError::OutOfRange {
                    field,
                    value: v as i64,
                    max: max as i64 - 1,
                });
            }
        }
        check_finite(
            field,
            &[
                self.pos_err_m,
                self.rot_err_rad,
                self.pos_tolerance_m,
                self.rot_tolerance_rad,
            ],
        )
    }
}

/// The planner's task lifecycle, published every planner tick on `urcem/status/task`: the current task and the
/// tasks that ended most recently (newest first), so a client waiting for its task finds the outcome even when a
/// newer task has already replaced it.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::TaskStatus")]
pub struct TaskStatus {
    /// Common header; `stamp_ns` is the joint state's stamp the tick planned from.
    pub header: Header,
    /// The current task (state Active, Reached, Failed or Cancelled: what the planner does now).
    pub current: TaskOutcome,
    /// Number of valid entries in `recent`.
    pub n_recent: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Ended or rejected tasks, newest first.
    pub recent: [TaskOutcome; TASK_RECENT],
}
frame!(TaskStatus, "urcem/status/task", version 1, size 1912, align 8,
       fields [header, current, n_recent, reserved, recent]);

impl TaskStatus {
    /// The ended tasks in use, newest first.
    pub fn recent(&self) -> &[TaskOutcome] {
        &self.recent[..(self.n_recent as usize).min(TASK_RECENT)]
    }

    /// What is known of task `id`: the current task or an ended one.
    pub fn find(&self, id: u64) -> Option<&TaskOutcome> {
        core::iter::once(&self.current)
            .filter(|c| c.state() != TaskState::None)
            .chain(self.recent())
            .find(|o| o.id == id)
    }

    fn check(&self) -> Result<(), FrameError> {
        if self.n_recent as usize > TASK_RECENT {
            return Err(FrameError::OutOfRange {
                field: "n_recent",
                value: self.n_recent as i64,
                max: TASK_RECENT as i64,
            });
        }
        self.current.check("current")?;
        for r in self.recent() {
            r.check("recent")?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Status frames

/// urcem-servo's health, published every tick on `urcem/status/servo`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::ServoStatus")]
pub struct ServoStatus {
    /// Common header.
    pub header: Header,
    /// [`ServoState`] as u32.
    pub state: u32,
    /// The state before the last transition.
    pub prev_state: u32,
    /// Time of the last state transition, ns.
    pub last_transition_ns: u64,
    /// Number of state transitions so far.
    pub transitions: u64,
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that started later than one period after their deadline.
    pub overruns: u64,
    /// Whole periods skipped.
    pub missed_ticks: u64,
    /// This tick's wake-up time minus its deadline, ns.
    pub period_err_ns: i64,
    /// Largest `period_err_ns` so far, ns.
    pub period_err_max_ns: i64,
    /// Time spent in this tick's work, ns.
    pub tick_work_ns: u64,
    /// Times the servo loop had to ramp down on its own (no usable segment).
    pub watchdog_trips: u64,
    /// Segments accepted.
    pub segments_accepted: u64,
    /// Segments rejected: stale.
    pub segments_stale: u64,
    /// Segments rejected: failed validation (limits, NaN, discontinuity).
    pub segments_invalid: u64,
    /// Times the arm was found off the plan beyond the tolerance.
    pub off_plan: u64,
    /// Segment arrival to command on the wire for the newest segment, ns.
    pub command_latency_ns: u64,
    /// RTDE data packages received.
    pub rtde_packages: u64,
    /// RTDE packages missing (controller timestamp gaps).
    pub rtde_gaps: u64,
    /// Commands clamped by the safety filter this run.
    pub clamps: u64,
    /// The latched fault ([`crate::Fault`] as u32; 0 none): the servo stays Faulted/Stopped until acknowledged.
    pub fault: u32,
    /// Its detail (joint index or mode code, -1 none; see [`crate::FaultText`]).
    pub fault_detail: i32,
    /// When it was latched, ns (0 none).
    pub fault_since_ns: u64,
    /// What blocks motion right now ([`crate::Fault`] as u32; 0 nothing).
    pub blocking: u32,
    /// Its detail (-1 none).
    pub blocking_detail: i32,
    /// Faults latched so far.
    pub faults: u64,
    /// Acknowledgements that cleared a fault.
    pub acks: u64,
    /// `token` of the last [`OperatorCommand`] handled (0 none).
    pub operator_token: u64,
    /// What was done with it ([`crate::OperatorResult`] as u32).
    pub operator_result: u32,
    /// The [`crate::Fault`] that refused it or that it waits for (0 none).
    pub operator_detail: u32,
}
frame!(ServoStatus, "urcem/status/servo", version 2, size 232, align 8,
       fields [header, state, prev_state, last_transition_ns, transitions, ticks, overruns, missed_ticks,
               period_err_ns, period_err_max_ns, tick_work_ns, watchdog_trips, segments_accepted, segments_stale,
               segments_invalid, off_plan, command_latency_ns, rtde_packages, rtde_gaps, clamps, fault,
               fault_detail, fault_since_ns, blocking, blocking_detail, faults, acks, operator_token,
               operator_result, operator_detail]);

impl ServoStatus {
    fn check(&self) -> Result<(), FrameError> {
        for (field, v) in [("state", self.state), ("prev_state", self.prev_state)] {
            if ServoState::from_u32(v).is_none() {
                return Err(FrameError::OutOfRange {
                    field,
                    value: v as i64,
                    max: 5,
                });
            }
        }
        let max_fault = (crate::Fault::ALL.len() - 1) as i64;
        for (field, v) in [
            ("fault", self.fault),
            ("blocking", self.blocking),
            ("operator_detail", self.operator_detail),
        ] {
            if crate::Fault::from_u32(v).is_none() {
                return Err(FrameError::OutOfRange {
                    field,
                    value: v as i64,
                    max: max_fault,
                });
            }
        }
        if crate::OperatorResult::from_u32(self.operator_result).is_none() {
            return Err(FrameError::OutOfRange {
                field: "operator_result",
                value: self.operator_result as i64,
                max: 6,
            });
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------------------------
// OperatorCommand

/// An operator's command to urcem-servo (`urcem ack`, `urcem stop`), on `urcem/operator`.
///
/// The servo handles each `token` once, and only while the command is fresh (stamped within its
/// `operator_command_max_age_ms`): a command kept in the topic's history never acts on a servo started later. It
/// answers in [`ServoStatus::operator_token`] / [`ServoStatus::operator_result`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::OperatorCommand")]
pub struct OperatorCommand {
    /// Common header; `stamp_ns` is when the command was sent (CLOCK_MONOTONIC).
    pub header: Header,
    /// [`crate::OperatorKind`] as u32.
    pub kind: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Identifies this request (non-zero; the sender picks one it has not used).
    pub token: u64,
}
frame!(OperatorCommand, "urcem/operator", version 1, size 48, align 8,
       fields [header, kind, reserved, token]);

impl OperatorCommand {
    fn check(&self) -> Result<(), FrameError> {
        if crate::OperatorKind::from_u32(self.kind).is_none() {
            return Err(FrameError::OutOfRange {
                field: "kind",
                value: self.kind as i64,
                max: 2,
            });
        }
        if self.token == 0 {
            return Err(FrameError::Invalid {
                field: "token",
                reason: "must be non-zero",
            });
        }
        Ok(())
    }
}

/// Index of each cost term in [`PlannerStatus::cost_terms`].
pub mod cost_term {
    /// Goal position term.
    pub const GOAL: usize = 0;
    /// Orientation term.
    pub const ORIENTATION: usize = 1;
    /// Collision (control-barrier) term.
    pub const COLLISION: usize = 2;
    /// Push: alignment term.
    pub const ALIGN: usize = 3;
    /// Push: approach term.
    pub const APPROACH: usize = 4;
    /// Push: object-to-goal term.
    pub const OBJECT_TO_GOAL: usize = 5;
    /// Push: TCP orientation term.
    pub const TCP_ORIENTATION: usize = 6;
    /// Names, for logs and recordings.
    pub const NAMES: [&str; super::MAX_COST_TERMS] = [
        "goal",
        "orientation",
        "collision",
        "align",
        "approach",
        "object_to_goal",
        "tcp_orientation",
        "reserved",
    ];
}

/// urcem-planner's health, published per tick on `urcem/status/planner`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::PlannerStatus")]
pub struct PlannerStatus {
    /// Common header.
    pub header: Header,
    /// Planner ticks run.
    pub ticks: u64,
    /// Ticks skipped because the planner was late.
    pub skipped: u64,
    /// Duration of this tick, ns.
    pub tick_ns: u64,
    /// `seq` of the [`JointState`] planned from.
    pub planned_from: u64,
    /// CEM iterations this tick.
    pub iterations: u32,
    /// Samples per iteration.
    pub batch: u32,
    /// Index of the current goal in the task sequence.
    pub goal_index: u32,
    /// Goals reached so far.
    pub goals_reached: u32,
    /// Best total cost.
    pub best_cost: f64,
    /// The best plan's cost terms (see [`cost_term`]), weighted.
    pub cost_terms: [f64; MAX_COST_TERMS],
    /// Minimum signed clearance along the best plan, m.
    pub min_clearance_m: f64,
    /// Current TCP position error to the goal, m.
    pub pos_err_m: f64,
    /// Current TCP orientation error to the goal, rad.
    pub rot_err_rad: f64,
    /// Number of obstacles treated as invalid (conservatively) this tick.
    pub invalid_obstacles: u32,
    /// Tracked obstacles whose mocap stream is lost (stale past `mocap_timeout_ms`, or never seen) and that stop
    /// the arm: while this is not 0 the planner publishes braking and holding segments, not plans.
    pub mocap_lost: u32,
    /// Times the planner began bringing the arm to rest because a tracked obstacle's mocap stream, seen before, was
    /// lost (a body not seen yet holds the arm too, without counting here).
    pub mocap_stops: u64,
    /// Mocap body name of the first lost obstacle (NUL-padded; empty while `mocap_lost` is 0).
    pub mocap_lost_body: [u8; NAME_LEN],
}
frame!(PlannerStatus, "urcem/status/planner", version 2, size 224, align 8,
       fields [header, ticks, skipped, tick_ns, planned_from, iterations, batch, goal_index, goals_reached,
               best_cost, cost_terms, min_clearance_m, pos_err_m, rot_err_rad, invalid_obstacles, mocap_lost,
               mocap_stops, mocap_lost_body]);

impl PlannerStatus {
    /// The first lost body's name ([`PlannerStatus::mocap_lost_body`]).
    pub fn mocap_lost_body_str(&self) -> &str {
        name_from_bytes(&self.mocap_lost_body)
    }

    fn check(&self) -> Result<(), FrameError> {
        check_finite("best_cost", &[self.best_cost])?;
        check_finite("cost_terms", &self.cost_terms)?;
        check_finite("min_clearance_m", &[self.min_clearance_m])?;
        check_finite("pos_err_m", &[self.pos_err_m])?;
        check_finite("rot_err_rad", &[self.rot_err_rad])?;
        Ok(())
    }
}

/// urcem-mocap's health, published per mocap frame (or at least every 100 ms) on `urcem/status/mocap`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::MocapStatus")]
pub struct MocapStatus {
    /// Common header.
    pub header: Header,
    /// Frames received and published.
    pub frames: u64,
    /// Packets dropped (malformed, truncated, oversized, wrong source).
    pub drops: u64,
    /// Frame-number gaps (frames the mocap system sent that never arrived).
    pub gaps: u64,
    /// Parse errors.
    pub parse_errors: u64,
    /// Bodies invalid in the last frame.
    pub invalid_bodies: u32,
    /// Bodies in the last frame.
    pub bodies: u32,
    /// Packet arrival to frame published for the last frame, ns.
    pub latency_ns: u64,
    /// Time since the last packet, ns.
    pub since_last_packet_ns: u64,
    /// Reconnects so far.
    pub reconnects: u64,
}
frame!(MocapStatus, "urcem/status/mocap", version 1, size 96, align 8,
       fields [header, frames, drops, gaps, parse_errors, invalid_bodies, bodies, latency_ns,
               since_last_packet_ns, reconnects]);

impl MocapStatus {
    fn check(&self) -> Result<(), FrameError> {
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------------------------
// WorldTruth

/// What a [`TruthBody`] is in the scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum TruthBodyKind {
    /// A scene obstacle (static or moving).
    Obstacle = 1,
    /// A pushable object.
    Pushable = 2,
    /// A part the gripper can pick (a scene `[[parts]]` box); not a collision body.
    Part = 3,
}

impl TruthBodyKind {
    /// Decodes the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            1 => Self::Obstacle,
            2 => Self::Pushable,
            3 => Self::Part,
            _ => return None,
        })
    }
}

/// Why the simulated arm went into protective stop ([`WorldTruth::stop_cause`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum StopCauseCode {
    /// No protective stop yet.
    None = 0,
    /// Contact with a scene body ([`WorldTruth::stop_body`] says which).
    Collision = 1,
    /// Contact of the arm with itself.
    SelfCollision = 2,
    /// A joint beyond its position limit.
    JointPositionLimit = 3,
    /// A joint faster than its speed limit.
    JointSpeedLimit = 4,
    /// Anything else (e.g. a dashboard-requested stop).
    Other = 5,
}

impl StopCauseCode {
    /// Decodes the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::None,
            1 => Self::Collision,
            2 => Self::SelfCollision,
            3 => Self::JointPositionLimit,
            4 => Self::JointSpeedLimit,
            5 => Self::Other,
            _ => return None,
        })
    }
}

/// [`WorldTruth::contact`] bit: a robot part penetrates a scene obstacle.
pub const CONTACT_OBSTACLE: u32 = 1;
/// [`WorldTruth::contact`] bit: two robot parts (of links without a common joint) penetrate each other.
pub const CONTACT_SELF: u32 = 2;
/// [`WorldTruth::contact`] bit: a robot part penetrates a pushable (pushing it).
pub const CONTACT_PUSHABLE: u32 = 4;

/// No body index ([`WorldTruth::nearest_body`], [`WorldTruth::stop_body`]).
pub const NO_BODY: i32 = -1;

/// A scene body as the simulator has it: its true pose, not the mocap's measurement.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::TruthBody")]
pub struct TruthBody {
    /// [`TruthBodyKind`] as u32.
    pub kind: u32,
    /// Index in the scene's obstacles (or pushables), in scene order.
    pub index: u32,
    /// The scene's name of the body, UTF-8, NUL-padded.
    pub name: [u8; NAME_LEN],
    /// True position in the robot base frame, m.
    pub pos: [f64; 3],
    /// True orientation in the robot base frame, unit quaternion (w, x, y, z).
    pub quat: [f64; 4],
    /// True linear velocity, m/s.
    pub vel: [f64; 3],
    /// Smallest signed distance of the robot's meshes (and tool shapes) to the body, m (capped at 1 m).
    pub clearance_m: f64,
}

impl TruthBody {
    /// The name as a string.
    pub fn name_str(&self) -> &str {
        name_from_bytes(&self.name)
    }
}

/// The simulated world as it really is, published by urcem-sim on `urcem/truth` after every controller step (500
/// Hz) when it is given a domain: the arm's true joint state, every scene body's true pose, the clearances of the
/// official meshes, contact, and the protective stops it caused. Verdicts about a run (clearance, collisions,
/// protective stops, reaction to the true obstacle) come from this frame, not from what the controller believes.
///
/// `header.stamp_ns` is CLOCK_MONOTONIC when the step was published; `header.source_stamp_ns` the simulated
/// controller time of the step (the RTDE `timestamp` clock).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("urcem::WorldTruth")]
pub struct WorldTruth {
    /// Common header.
    pub header: Header,
    /// Controller steps since the simulator started.
    pub step: u64,
    /// True joint positions (no encoder noise), rad.
    pub q: [f64; DOF],
    /// True joint velocities, rad/s.
    pub qd: [f64; DOF],
    /// Smallest signed distance robot–obstacles (meshes and tool shapes), m; 1 m when there are none nearer.
    pub min_clearance_m: f64,
    /// The body of `min_clearance_m` (index into `bodies`), or [`NO_BODY`].
    pub nearest_body: i32,
    /// [`CONTACT_OBSTACLE`] | [`CONTACT_SELF`] | [`CONTACT_PUSHABLE`].
    pub contact: u32,
    /// The robot part of `min_clearance_m` (mesh or tool shape name), NUL-padded.
    pub nearest_part: [u8; NAME_LEN],
    /// Smallest signed distance between robot parts of links without a common joint, m (1 m: none nearer).
    pub min_self_clearance_m: f64,
    /// The two parts of `min_self_clearance_m`.
    pub self_parts: [[u8; NAME_LEN]; 2],
    /// Smallest signed distance robot–pushables, m (1 m: none nearer).
    pub min_pushable_clearance_m: f64,
    /// UR safety_mode (1 NORMAL, 3 PROTECTIVE_STOP, ...).
    pub safety_mode: i32,
    /// UR robot_mode (7 RUNNING, ...).
    pub robot_mode: i32,
    /// Protective stops since the simulator started.
    pub protective_stops: u32,
    /// [`StopCauseCode`] of the most recent protective stop.
    pub stop_cause: u32,
    /// For a collision stop, the body hit (index into `bodies`), else [`NO_BODY`].
    pub stop_body: i32,
    /// Number of valid entries in `bodies` (≤ [`MAX_BODIES`]).
    pub n_bodies: u32,
    /// Simulated time of the most recent protective stop, ns (0: none).
    pub stop_time_ns: u64,
    /// Signed distance at the most recent collision stop, m (0 otherwise).
    pub stop_distance_m: f64,
    /// Every scene body: obstacles first, then pushables, then parts, in scene order.
    pub bodies: [TruthBody; MAX_BODIES],
    /// The gripper's true finger opening (distance between the pads), m; 0 without a gripper.
    pub gripper_opening_m: f64,
    /// 1 when the simulator emulates a gripper (the fields below mean something), else 0.
    pub gripper_present: u32,
    /// The gripper's status register as its socket reports it (`STA`: 0 reset, 1 activating, 3 active).
    pub gripper_sta: u32,
    /// The finger position as its socket reports it (`POS`: 0 open .. 255 closed).
    pub gripper_pos: u32,
    /// Object detection as its socket reports it (`OBJ`: 0 moving, 1 object while opening, 2 object while
    /// closing, 3 at the requested position, no object).
    pub gripper_obj: u32,
    /// The part held between the fingers (index into `bodies`, a [`TruthBodyKind::Part`]), or [`NO_BODY`].
    pub held_body: i32,
    /// Reserved, zero.
    pub gripper_reserved: u32,
}
frame!(WorldTruth, "urcem/truth", version 2, size 4432, align 8,
       fields [header, step, q, qd, min_clearance_m, nearest_body, contact, nearest_part, min_self_clearance_m,
               self_parts, min_pushable_clearance_m, safety_mode, robot_mode, protective_stops, stop_cause,
               stop_body, n_bodies, stop_time_ns, stop_distance_m, bodies, gripper_opening_m, gripper_present,
               gripper_sta, gripper_pos, gripper_obj, held_body, gripper_reserved]);

impl WorldTruth {
    /// The bodies in use.
    pub fn bodies(&self) -> &[TruthBody] {
        &self.bodies[..(self.n_bodies as usize).min(MAX_BODIES)]
    }

    /// The part nearest an obstacle, as a string.
    pub fn nearest_part_str(&self) -> &str {
        name_from_bytes(&self.nearest_part)
    }

    fn check(&self) -> Result<(), FrameError> {
        check_finite("q", &self.q)?;
        check_finite("qd", &self.qd)?;
        check_finite(
            "clearances",
            &[
                self.min_clearance_m,
                self.min_self_clearance_m,
                self.min_pushable_clearance_m,
                self.stop_distance_m,
            ],
        )?;
        if self.n_bodies as usize > MAX_BODIES {
            return Err(FrameError::OutOfRange {
                field: "n_bodies",
                value: self.n_bodies as i64,
                max: MAX_BODIES as i64,
            });
        }
        if StopCauseCode::from_u32(self.stop_cause).is_none() {
            return Err(FrameError::OutOfRange {
                field: "stop_cause",
                value: self.stop_cause as i64,
                max: 5,
            });
        }
        check_finite("gripper_opening_m", &[self.gripper_opening_m])?;
        for (field, value, max) in [
            ("gripper_present", self.gripper_present, 1),
            ("gripper_sta", self.gripper_sta, 3),
            ("gripper_pos", self.gripper_pos, 255),
            ("gripper_obj", self.gripper_obj, 3),
        ] {
            if value > max {
                return Err(FrameError::OutOfRange {
                    field,
                    value: value as i64,
                    max: max as i64,
                });
            }
        }
        for (field, b) in [
            ("nearest_body", self.nearest_body),
            ("stop_body", self.stop_body),
            // only meaningful with a gripper: an all-zero frame of a gripper-less simulator stays valid
            (
                "held_body",
                if self.gripper_present == 1 {
                    self.held_body
                } else {
                    NO_BODY
                },
            ),
        ] {
            if b < NO_BODY || b >= self.n_bodies as i32 {
                return Err(FrameError::Invalid {
                    field,
                    reason: "not a body index or NO_BODY",
                });
            }
        }
        for b in self.bodies() {
            check_finite("bodies.pos", &b.pos)?;
            check_finite("bodies.quat", &b.quat)?;
            check_finite("bodies.vel", &b.vel)?;
            check_finite("bodies.clearance_m", &[b.clearance_m])?;
            if TruthBodyKind::from_u32(b.kind).is_none() {
                return Err(FrameError::OutOfRange {
                    field: "bodies.kind",
                    value: b.kind as i64,
                    max: 3,
                });
            }
        }
        Ok(())
    }
}
