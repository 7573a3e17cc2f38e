//! A small blocking client of the Robotiq gripper URCap's socket (TCP 63352 on the robot; urcem-sim emulates it):
//! connect with a timeout, activate, move to a position at a speed and force, wait for the motion's end with a
//! deadline, read position, object detection and faults. `urcem task grip` uses it.
//!
//! [`protocol`] holds the variable names, reply texts and parsers, shared with urcem-sim's server.
//!
//! ```no_run
//! use drivers::robotiq::RobotiqClient;
//! use std::time::Duration;
//! # fn main() -> Result<(), drivers::robotiq::RobotiqError> {
//! let mut g = RobotiqClient::connect("192.168.1.10:63352".parse().unwrap(), Duration::from_secs(2))?;
//! g.activate(Duration::from_secs(10))?;
//! g.move_to(255, 255, 128)?;
//! let end = g.wait_motion(Duration::from_secs(5))?;
//! println!("stopped at {} ({})", end.pos, end.obj.name());
//! # Ok(()) }
//! ```

pub mod protocol;

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use protocol::{ACK, MAX_LINE, NOT_UNDERSTOOD, Obj, ReplyError, Var, fault, status};

/// How often the waits poll the gripper.
pub const POLL: Duration = Duration::from_millis(10);

/// Errors of the gripper client; each names the gripper's address and what was being done.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RobotiqError {
    /// TCP connect failed or timed out.
    #[error(
        "cannot connect to the gripper socket at {addr}: {source} (is the Robotiq URCap installed and the robot on?)"
    )]
    Connect {
        /// Address.
        addr: SocketAddr,
        /// Cause.
        source: std::io::Error,
    },
    /// No (complete) reply within the timeout.
    #[error("the gripper at {addr} did not answer `{command}` within {timeout:?}")]
    Timeout {
        /// Address.
        addr: SocketAddr,
        /// The command sent.
        command: String,
        /// The reply timeout.
        timeout: Duration,
    },
    /// The server closed the connection.
    #[error("the gripper at {addr} closed the connection during `{command}`")]
    Disconnected {
        /// Address.
        addr: SocketAddr,
        /// The command sent.
        command: String,
    },
    /// Another socket error.
    #[error("gripper socket error at {addr} during `{command}`: {source}")]
    Io {
        /// Address.
        addr: SocketAddr,
        /// The command.
        command: String,
        /// Cause.
        source: std::io::Error,
    },
    /// A `SET` was answered with something else than `ack`.
    #[error("the gripper at {addr} refused `{command}`: answered `{reply}` instead of `ack`")]
    NotAcked {
        /// Address.
        addr: SocketAddr,
        /// The command.
        command: String,
        /// The reply (clipped).
        reply: String,
    },
    /// A `GET` reply that is not the variable's value.
    #[error("gripper at {addr}: {source}")]
    Reply {
        /// Address.
        addr: SocketAddr,
        /// What was wrong.
        source: ReplyError,
    },
    /// The gripper reports a fault.
    #[error("the gripper at {addr} reports fault {code:#04x} ({}) while {doing}", fault::describe(*code))]
    Fault {
        /// Address.
        addr: SocketAddr,
        /// `FLT`.
        code: u8,
        /// What the client was doing.
        doing: &'static str,
    },
    /// A wait ran past its deadline.
    #[error(
        "the gripper at {addr} did not {what} within {waited:?} (STA {sta}, POS {pos}, OBJ {obj}, FLT {flt})"
    )]
    Deadline {
        /// Address.
        addr: SocketAddr,
        /// What was waited for.
        what: &'static str,
        /// How long.
        waited: Duration,
        /// Status at the deadline.
        sta: u8,
        /// Position at the deadline.
        pos: u8,
        /// Object detection at the deadline.
        obj: u8,
        /// Fault at the deadline.
        flt: u8,
    },
    /// A motion was asked of a gripper that is not activated.
    #[error("the gripper at {addr} is not activated (STA {sta}); activate it first")]
    NotActive {
        /// Address.
        addr: SocketAddr,
        /// `STA`.
        sta: u8,
    },
}

/// The gripper's registers as read at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GripperState {
    /// `STA`: 0 reset, 1 activating, 3 active.
    pub sta: u8,
    /// `POS`: the fingers' position, 0 open .. 255 closed.
    pub pos: u8,
    /// `PRE`: the requested position.
    pub pre: u8,
    /// `OBJ`: object detection (an unknown value reads as moving).
    pub obj: Obj,
    /// `FLT`: fault code.
    pub flt: u8,
}

/// The end of a motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MotionEnd {
    /// Where the fingers stopped, 0 open .. 255 closed.
    pub pos: u8,
    /// Why: at the requested position, or stopped by an object.
    pub obj: Obj,
    /// How long the wait took.
    pub waited: Duration,
}

/// How a motion ended against what was asked: a close should grip an object, an open or a position should reach
/// it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GripEnd {
    /// Closed on an object (`OBJ 2`).
    Gripped,
    /// At the requested position.
    Reached,
    /// A close that reached its position: nothing between the fingers.
    ClosedOnNothing,
    /// An open or a position stopped by an object.
    StoppedByObject,
}

impl GripEnd {
    /// The verdict on `end` of a close (`close`) or of an open/position request.
    pub fn of(close: bool, end: &MotionEnd) -> Self {
        match (close, end.obj) {
            (true, Obj::ObjectClosing) => Self::Gripped,
            (true, _) => Self::ClosedOnNothing,
            (false, Obj::AtPosition) => Self::Reached,
            (false, _) => Self::StoppedByObject,
        }
    }

    /// Ended as asked.
    pub fn ok(self) -> bool {
        matches!(self, Self::Gripped | Self::Reached)
    }

    /// Its name in outputs (`gripped`, `reached`, `closed_on_nothing`, `stopped_by_object`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Gripped => "gripped",
            Self::Reached => "reached",
            Self::ClosedOnNothing => "closed_on_nothing",
            Self::StoppedByObject => "stopped_by_object",
        }
    }
}

/// A connection to the gripper socket.
#[derive(Debug)]
pub struct RobotiqClient {
    stream: TcpStream,
    addr: SocketAddr,
    timeout: Duration,
    buf: Vec<u8>,
}

impl RobotiqClient {
    /// Connects within `timeout`; every reply is then awaited for `timeout` too.
    pub fn connect(addr: SocketAddr, timeout: Duration) -> Result<Self, RobotiqError> {
        let timeout = timeout.max(Duration::from_millis(1));
        let stream = TcpStream::connect_timeout(&addr, timeout)
            .map_err(|source| RobotiqError::Connect { addr, source })?;
        let _ = stream.set_nodelay(true);
        Ok(Self {
            stream,
            addr,
            timeout,
            buf: Vec::new(),
        })
    }

    /// The gripper's address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    fn io(&self, command: &str, source: std::io::Error) -> RobotiqError {
        RobotiqError::Io {
            addr: self.addr,
            command: command.trim_end().to_string(),
            source,
        }
    }

    fn send(&mut self, line: &str) -> Result<(), RobotiqError> {
        self.stream
            .write_all(line.as_bytes())
            .map_err(|e| self.io(line, e))
    }

    /// Reads more bytes into the buffer, waiting until `deadline`.
    fn fill(&mut self, command: &str, deadline: Instant) -> Result<(), RobotiqError> {
        let now = Instant::now();
        if now >= deadline {
            return Err(RobotiqError::Timeout {
                addr: self.addr,
                command: command.trim_end().to_string(),
                timeout: self.timeout,
            });
        }
        self.stream
            .set_read_timeout(Some(deadline - now))
            .map_err(|e| self.io(command, e))?;
        let mut chunk = [0u8; 256];
        match self.stream.read(&mut chunk) {
            Ok(0) => Err(RobotiqError::Disconnected {
                addr: self.addr,
                command: command.trim_end().to_string(),
            }),
            Ok(n) => {
                self.buf.extend_from_slice(&chunk[..n]);
                Ok(())
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                Err(RobotiqError::Timeout {
                    addr: self.addr,
                    command: command.trim_end().to_string(),
                    timeout: self.timeout,
                })
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => Ok(()),
            Err(e) => Err(self.io(command, e)),
        }
    }

    /// Drops leading white space (a server that ends `ack` with a newline leaves one before the next reply).
    fn skip_blank(&mut self) {
        let n = self
            .buf
            .iter()
            .take_while(|b| b.is_ascii_whitespace())
            .count();
        self.buf.drain(..n);
    }

    /// One `\n`-terminated reply line (without it).
    fn line(&mut self, command: &str) -> Result<String, RobotiqError> {
        let deadline = Instant::now() + self.timeout;
        loop {
            self.skip_blank();
            if let Some(i) = self.buf.iter().position(|b| *b == b'\n') {
                let l: Vec<u8> = self.buf.drain(..=i).collect();
                return Ok(String::from_utf8_lossy(&l).trim().to_string());
            }
            // `?` may come without a newline, as `ack` does
            if self.buf == NOT_UNDERSTOOD.as_bytes() {
                self.buf.clear();
                return Ok(NOT_UNDERSTOOD.into());
            }
            if self.buf.len() > MAX_LINE {
                let reply: String = String::from_utf8_lossy(&self.buf)
                    .chars()
                    .take(80)
                    .collect();
                self.buf.clear();
                return Err(RobotiqError::NotAcked {
                    addr: self.addr,
                    command: command.trim_end().to_string(),
                    reply: format!("{reply}... (a line longer than {MAX_LINE} bytes)"),
                });
            }
            self.fill(command, deadline)?;
        }
    }

    /// `GET v`.
    pub fn get(&mut self, v: Var) -> Result<u8, RobotiqError> {
        let cmd = protocol::get_line(v);
        self.send(&cmd)?;
        let line = self.line(&cmd)?;
        protocol::parse_get_reply(v, &line).map_err(|source| RobotiqError::Reply {
            addr: self.addr,
            source,
        })
    }

    /// `SET` of every pair in one line; `ack` expected.
    pub fn set(&mut self, pairs: &[(Var, u8)]) -> Result<(), RobotiqError> {
        let cmd = protocol::set_line(pairs);
        self.send(&cmd)?;
        let deadline = Instant::now() + self.timeout;
        loop {
            self.skip_blank();
            if self.buf.starts_with(ACK.as_bytes()) {
                self.buf.drain(..ACK.len());
                return Ok(());
            }
            let partial = ACK.as_bytes().starts_with(&self.buf);
            if !partial {
                // not `ack`: the rest of the line (or what came) is the reply
                let reply = match self.buf.iter().position(|b| *b == b'\n') {
                    Some(i) => {
                        let l: Vec<u8> = self.buf.drain(..=i).collect();
                        String::from_utf8_lossy(&l).trim().to_string()
                    }
                    None => String::from_utf8_lossy(&std::mem::take(&mut self.buf))
                        .trim()
                        .to_string(),
                };
                return Err(RobotiqError::NotAcked {
                    addr: self.addr,
                    command: cmd.trim_end().to_string(),
                    reply: reply.chars().take(80).collect(),
                });
            }
            self.fill(&cmd, deadline)?;
        }
    }

    /// STA, POS, PRE, OBJ and FLT.
    pub fn state(&mut self) -> Result<GripperState, RobotiqError> {
        Ok(GripperState {
            sta: self.get(Var::Sta)?,
            pos: self.get(Var::Pos)?,
            pre: self.get(Var::Pre)?,
            obj: Obj::from_u8(self.get(Var::Obj)?).unwrap_or(Obj::Moving),
            flt: self.get(Var::Flt)?,
        })
    }

    fn deadline_error(&mut self, what: &'static str, waited: Duration) -> RobotiqError {
        match self.state() {
            Ok(s) => RobotiqError::Deadline {
                addr: self.addr,
                what,
                waited,
                sta: s.sta,
                pos: s.pos,
                obj: s.obj as u8,
                flt: s.flt,
            },
            Err(e) => e,
        }
    }

    /// Activates the gripper unless it is active: reset (`ACT 0`, until `STA 0`), then `ACT 1` until `STA 3`,
    /// all within `deadline`. A real Hand-E moves its fingers while it activates.
    pub fn activate(&mut self, deadline: Duration) -> Result<(), RobotiqError> {
        let t0 = Instant::now();
        if self.get(Var::Sta)? == status::ACTIVE && self.get(Var::Flt)? == fault::NONE {
            return Ok(());
        }
        self.set(&[(Var::Act, 0), (Var::Atr, 0)])?;
        while self.get(Var::Sta)? != status::RESET {
            if t0.elapsed() > deadline {
                return Err(self.deadline_error("reset before its activation", t0.elapsed()));
            }
            std::thread::sleep(POLL);
        }
        self.set(&[(Var::Act, 1)])?;
        loop {
            if self.get(Var::Sta)? == status::ACTIVE {
                return Ok(());
            }
            if t0.elapsed() > deadline {
                return Err(self.deadline_error("activate", t0.elapsed()));
            }
            std::thread::sleep(POLL);
        }
    }

    /// Starts a motion to `pos` (0 open .. 255 closed) at `speed` and `force` (0..255 each) and waits (up to the
    /// reply timeout) until the gripper echoes the request in `PRE`. Refused when the gripper is not active.
    pub fn move_to(&mut self, pos: u8, speed: u8, force: u8) -> Result<(), RobotiqError> {
        let sta = self.get(Var::Sta)?;
        if sta != status::ACTIVE {
            return Err(RobotiqError::NotActive {
                addr: self.addr,
                sta,
            });
        }
        self.set(&[
            (Var::Pos, pos),
            (Var::Spe, speed),
            (Var::For, force),
            (Var::Gto, 1),
        ])?;
        let t0 = Instant::now();
        loop {
            if self.get(Var::Pre)? == pos {
                return Ok(());
            }
            let flt = self.get(Var::Flt)?;
            if flt != fault::NONE {
                return Err(RobotiqError::Fault {
                    addr: self.addr,
                    code: flt,
                    doing: "starting a motion",
                });
            }
            if t0.elapsed() > self.timeout {
                return Err(self.deadline_error("take the position request", t0.elapsed()));
            }
            std::thread::sleep(POLL);
        }
    }

    /// Waits until the motion ends (`OBJ` ≠ 0) within `deadline`: where the fingers stopped and why. A fault
    /// during the wait is an error.
    pub fn wait_motion(&mut self, deadline: Duration) -> Result<MotionEnd, RobotiqError> {
        let t0 = Instant::now();
        loop {
            let obj = Obj::from_u8(self.get(Var::Obj)?).unwrap_or(Obj::Moving);
            if obj != Obj::Moving {
                return Ok(MotionEnd {
                    pos: self.get(Var::Pos)?,
                    obj,
                    waited: t0.elapsed(),
                });
            }
            let flt = self.get(Var::Flt)?;
            if flt != fault::NONE {
                return Err(RobotiqError::Fault {
                    addr: self.addr,
                    code: flt,
                    doing: "waiting for the motion's end",
                });
            }
            if t0.elapsed() > deadline {
                return Err(self.deadline_error("end its motion", t0.elapsed()));
            }
            std::thread::sleep(POLL);
        }
    }
}
