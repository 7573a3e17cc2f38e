//! The Robotiq gripper URCap's socket protocol (TCP 63352 on the robot), both sides: variable names, reply texts,
//! the parser of a command line (for urcem-sim's server) and of a reply (for the client).
//!
//! ASCII, one command per `\n`-terminated line:
//! - `GET <VAR>` → `<VAR> <value>\n` (value an integer; `?` instead of the value when the gripper cannot be read,
//!   e.g. during an emergency stop: ur_rtde's `RobotiqGripper::getVar`).
//! - `SET <VAR> <value> [<VAR> <value> ...]` → `ack` (three bytes, *no* newline: ur_rtde and the Python clients
//!   compare the whole `recv` with `ack`).
//!
//! Variables (Robotiq's register names): ACT activate, GTO go to, ATR auto-release, ARD auto-release direction
//! (1 open, 0 close; some clients spell it ADR), FOR force, SPE speed, POS position (0 open .. 255 closed; `SET POS`
//! is the request, `GET POS` the fingers' actual position), MOD gripper mode; read-only: STA status (0 reset, 1
//! activating, 3 active), PRE echo of the requested position, OBJ object detection, FLT fault code.

/// The URCap's gripper socket port on the robot.
pub const PORT: u16 = 63352;

/// Reply to a `SET` that was applied (sent without a newline).
pub const ACK: &str = "ack";

/// Reply to a line the socket does not understand (unknown command or variable, a value that is not a number, a
/// `SET` of a read-only variable), and the value of a `GET` the gripper cannot answer.
pub const NOT_UNDERSTOOD: &str = "?";

/// Longest command line the server reads (bytes); the rest of a longer line is discarded.
pub const MAX_LINE: usize = 1024;

/// Most variables one `SET` line may carry.
pub const MAX_SET_VARS: usize = 16;

/// A gripper variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Var {
    /// Activation request (1 activate, 0 reset; a rising edge clears faults).
    Act,
    /// Go to the requested position (1) or stop (0).
    Gto,
    /// Automatic release (emergency slow move to `Ard`'s side).
    Atr,
    /// Automatic release direction: 1 open, 0 close.
    Ard,
    /// Force, 0..255.
    For,
    /// Speed, 0..255.
    Spe,
    /// Position: `SET` requests it, `GET` reads the actual one; 0 open .. 255 closed.
    Pos,
    /// Gripper mode (kept and echoed; a 2-finger gripper has one mode).
    Mod,
    /// Status, read-only: 0 reset, 1 activating, 3 active.
    Sta,
    /// Echo of the requested position, read-only.
    Pre,
    /// Object detection, read-only ([`Obj`]).
    Obj,
    /// Fault code, read-only ([`fault`]).
    Flt,
}

impl Var {
    /// Every variable.
    pub const ALL: [Var; 12] = [
        Var::Act,
        Var::Gto,
        Var::Atr,
        Var::Ard,
        Var::For,
        Var::Spe,
        Var::Pos,
        Var::Mod,
        Var::Sta,
        Var::Pre,
        Var::Obj,
        Var::Flt,
    ];

    /// The name on the wire.
    pub fn name(self) -> &'static str {
        match self {
            Var::Act => "ACT",
            Var::Gto => "GTO",
            Var::Atr => "ATR",
            Var::Ard => "ARD",
            Var::For => "FOR",
            Var::Spe => "SPE",
            Var::Pos => "POS",
            Var::Mod => "MOD",
            Var::Sta => "STA",
            Var::Pre => "PRE",
            Var::Obj => "OBJ",
            Var::Flt => "FLT",
        }
    }

    /// Parses a name (upper case, as the URCap has them; `ADR` is taken for `ARD`).
    pub fn parse(s: &str) -> Option<Var> {
        if s == "ADR" {
            return Some(Var::Ard);
        }
        Var::ALL.into_iter().find(|v| v.name() == s)
    }

    /// Whether a `SET` may write it.
    pub fn writable(self) -> bool {
        !matches!(self, Var::Sta | Var::Pre | Var::Obj | Var::Flt)
    }

    /// The largest value it takes (`SET` values above are refused).
    pub fn max(self) -> u8 {
        match self {
            Var::Act | Var::Gto | Var::Atr | Var::Ard => 1,
            Var::Mod => 3,
            _ => 255,
        }
    }
}

/// Object detection (`OBJ`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Obj {
    /// Fingers moving toward the requested position.
    Moving = 0,
    /// Stopped by an object while opening.
    ObjectOpening = 1,
    /// Stopped by an object while closing (a part gripped).
    ObjectClosing = 2,
    /// At the requested position, no object (or stopped with no motion requested).
    AtPosition = 3,
}

impl Obj {
    /// Decodes the wire value.
    pub fn from_u8(v: u8) -> Option<Obj> {
        Some(match v {
            0 => Obj::Moving,
            1 => Obj::ObjectOpening,
            2 => Obj::ObjectClosing,
            3 => Obj::AtPosition,
            _ => return None,
        })
    }

    /// A short name.
    pub fn name(self) -> &'static str {
        match self {
            Obj::Moving => "moving",
            Obj::ObjectOpening => "object detected while opening",
            Obj::ObjectClosing => "object detected while closing",
            Obj::AtPosition => "at the requested position, no object",
        }
    }
}

/// Gripper status (`STA`).
pub mod status {
    /// Reset (not activated).
    pub const RESET: u8 = 0;
    /// Activation in progress.
    pub const ACTIVATING: u8 = 1;
    /// Activated.
    pub const ACTIVE: u8 = 3;
}

/// Fault codes (`FLT`, Robotiq's gFLT; ur_rtde's `eFaultCode`).
pub mod fault {
    /// No fault.
    pub const NONE: u8 = 0x00;
    /// Action delayed: the activation must complete first.
    pub const ACTION_DELAYED: u8 = 0x05;
    /// The activation bit must be set before the action.
    pub const ACTIVATION_BIT: u8 = 0x07;
    /// Automatic release in progress.
    pub const AUTO_RELEASE_ACTIVE: u8 = 0x0B;
    /// Automatic release completed (a reset is needed).
    pub const AUTO_RELEASE_DONE: u8 = 0x0F;

    /// What a fault code means.
    pub fn describe(code: u8) -> &'static str {
        match code {
            NONE => "no fault",
            ACTION_DELAYED => "action delayed: the activation must complete first",
            ACTIVATION_BIT => "the activation bit must be set before the action",
            0x08 => "maximum operating temperature exceeded",
            0x09 => "no communication for at least 1 s",
            0x0A => "under minimum operating voltage",
            AUTO_RELEASE_ACTIVE => "automatic release in progress",
            0x0C => "internal fault",
            0x0D => "activation fault",
            0x0E => "overcurrent",
            AUTO_RELEASE_DONE => "automatic release completed",
            _ => "unknown fault code",
        }
    }
}

/// One command line, parsed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Request {
    /// `GET <VAR>`.
    Get(Var),
    /// `SET <VAR> <value> ...` (at most [`MAX_SET_VARS`] pairs, values within [`Var::max`]).
    Set(Vec<(Var, u8)>),
}

/// Parses one command line (without its newline; surrounding white space and a `\r` are ignored). `None`: not a
/// command the socket understands (answered with [`NOT_UNDERSTOOD`]).
pub fn parse_request(line: &str) -> Option<Request> {
    let mut words = line.split_ascii_whitespace();
    match words.next()? {
        "GET" => {
            let v = Var::parse(words.next()?)?;
            words.next().is_none().then_some(Request::Get(v))
        }
        "SET" => {
            let words: Vec<&str> = words.take(2 * MAX_SET_VARS + 1).collect();
            if words.len() % 2 == 1 {
                return None;
            }
            let mut pairs = Vec::with_capacity(words.len() / 2);
            for w in words.chunks(2) {
                let v = Var::parse(w[0]).filter(|v| v.writable())?;
                let value: u16 = w[1].parse().ok()?;
                if value > v.max() as u16 {
                    return None;
                }
                pairs.push((v, value as u8));
            }
            (!pairs.is_empty()).then_some(Request::Set(pairs))
        }
        _ => None,
    }
}

/// The `SET` line for `pairs` (with its newline).
pub fn set_line(pairs: &[(Var, u8)]) -> String {
    let mut s = String::from("SET");
    for (v, x) in pairs {
        s += &format!(" {} {x}", v.name());
    }
    s.push('\n');
    s
}

/// The `GET` line for `v` (with its newline).
pub fn get_line(v: Var) -> String {
    format!("GET {}\n", v.name())
}

/// The reply to `GET v` with `value` (with its newline).
pub fn get_reply(v: Var, value: u8) -> String {
    format!("{} {value}\n", v.name())
}

/// Why a reply line is not the answer to a `GET`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ReplyError {
    /// The gripper answered `?`: it did not understand, or cannot be read now (an emergency stop).
    #[error(
        "the gripper answered `?` to `GET {0}` (not understood, or unreadable now: emergency stop?)"
    )]
    NotUnderstood(&'static str),
    /// Another variable, or not `<VAR> <integer 0..255>`.
    #[error("unexpected reply `{reply}` to `GET {var}`")]
    Unexpected {
        /// The variable asked for.
        var: &'static str,
        /// What came back (clipped).
        reply: String,
    },
}

/// Parses the reply line to `GET v` (without its newline).
pub fn parse_get_reply(v: Var, line: &str) -> Result<u8, ReplyError> {
    let line = line.trim();
    if line == NOT_UNDERSTOOD {
        return Err(ReplyError::NotUnderstood(v.name()));
    }
    let mut w = line.split_ascii_whitespace();
    let name = w.next();
    let value = w.next();
    let unexpected = || ReplyError::Unexpected {
        var: v.name(),
        reply: line.chars().take(80).collect(),
    };
    if name.and_then(Var::parse) != Some(v) || w.next().is_some() {
        return Err(unexpected());
    }
    match value {
        Some(NOT_UNDERSTOOD) => Err(ReplyError::NotUnderstood(v.name())),
        Some(x) => x.parse::<u8>().map_err(|_| unexpected()),
        None => Err(unexpected()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_parse_as_the_urcap_reads_them() {
        assert_eq!(parse_request("GET POS"), Some(Request::Get(Var::Pos)));
        assert_eq!(parse_request(" GET OBJ \r"), Some(Request::Get(Var::Obj)));
        assert_eq!(
            parse_request("SET POS 255 SPE 64 FOR 1 GTO 1"),
            Some(Request::Set(vec![
                (Var::Pos, 255),
                (Var::Spe, 64),
                (Var::For, 1),
                (Var::Gto, 1)
            ]))
        );
        assert_eq!(
            parse_request("SET ADR 1"),
            Some(Request::Set(vec![(Var::Ard, 1)]))
        );
        for bad in [
            "",
            "GET",
            "GET XYZ",
            "GET POS POS",
            "get pos",
            "SET",
            "SET POS",
            "SET POS 256",
            "SET POS -1",
            "SET POS x",
            "SET STA 3",
            "SET GTO 2",
            "FOO",
        ] {
            assert_eq!(parse_request(bad), None, "{bad:?}");
        }
        let long = format!("SET{}", " POS 1".repeat(MAX_SET_VARS + 1));
        assert_eq!(parse_request(&long), None);
    }

    #[test]
    fn get_replies_parse_or_name_what_is_wrong() {
        assert_eq!(parse_get_reply(Var::Pos, "POS 12\n"), Ok(12));
        assert_eq!(
            parse_get_reply(Var::Pos, "POS ?"),
            Err(ReplyError::NotUnderstood("POS"))
        );
        assert_eq!(
            parse_get_reply(Var::Pos, "?"),
            Err(ReplyError::NotUnderstood("POS"))
        );
        assert!(matches!(
            parse_get_reply(Var::Pos, "OBJ 3"),
            Err(ReplyError::Unexpected { .. })
        ));
        assert!(matches!(
            parse_get_reply(Var::Pos, "POS 300"),
            Err(ReplyError::Unexpected { .. })
        ));
        assert_eq!(set_line(&[(Var::Act, 1)]), "SET ACT 1\n");
        assert_eq!(get_line(Var::Flt), "GET FLT\n");
        assert_eq!(get_reply(Var::Sta, 3), "STA 3\n");
    }
}
