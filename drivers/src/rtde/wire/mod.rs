//! The RTDE wire format, both directions, protocol versions 1 and 2.
//!
//! Shared by the client ([`crate::rtde::client`]) and the stand-in's server, so both speak one implementation.
//!
//! Every package is `u16 size | u8 type | payload`, big-endian, where `size` counts the 3-byte header too.
//!
//! | type | byte | client → server | server → client |
//! |---|---|---|---|
//! | `V` | 86 | u16 protocol version | u8 accepted |
//! | `v` | 118 | (empty) | 4×u32 major, minor, bugfix, build |
//! | `M` | 77 | text message (v2 layout) | text message: v1 `u8 level, text…`; v2 `u8 len, text, u8 len, source, u8 level` |
//! | `O` | 79 | v1: names; v2: f64 frequency (Hz) + names | v1: types; v2: u8 recipe id + types (`NOT_FOUND` per unknown name) |
//! | `I` | 73 | names | u8 recipe id + types (`NOT_FOUND`, `IN_USE`) |
//! | `S` | 83 | (empty) | u8 accepted |
//! | `P` | 80 | (empty) | u8 accepted |
//! | `U` | 85 | u8 recipe id + fields | v1: fields; v2: u8 recipe id + fields |
//!
//! Names and types are comma-separated ASCII lists; a trailing comma (as SDU's ur_rtde sends) is allowed.
//!
//! Decoding borrows from the input (no allocation); the [`PackageDecoder`] frames a byte stream into packages with a
//! fixed buffer and never panics on any input.

mod stream;
mod types;
pub mod vars;

pub use stream::{Package, PackageDecoder};
pub use types::{FieldType, Value};
pub use vars::{
    Availability, Direction, RegisterKind, VariableInfo, lookup, lookup_for, register_name,
};

/// Bytes in a package header: u16 size + u8 type.
pub const HEADER_LEN: usize = 3;
/// Largest package the u16 size field can describe, header included (bytes).
pub const MAX_PACKAGE_LEN: usize = u16::MAX as usize;
/// Type string in a setup reply for a name the controller does not know.
pub const NOT_FOUND: &str = "NOT_FOUND";
/// Type string in a setup-inputs reply for an input another client already owns.
pub const IN_USE: &str = "IN_USE";
/// Recipe id a controller returns when a setup request failed (v2).
pub const INVALID_RECIPE_ID: u8 = 0;

/// Errors of the wire codec. Plain and `Copy`: they occur on the hot receive path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum WireError {
    /// A header's size field is below the 3 header bytes themselves.
    #[error("RTDE package size {size} is smaller than the 3-byte header")]
    BadSize {
        /// The size field (bytes).
        size: u16,
    },
    /// A package larger than the configured maximum.
    #[error("RTDE package of {size} bytes exceeds the maximum of {max}")]
    Oversized {
        /// Size from the header, or the size an encoder would produce (bytes).
        size: usize,
        /// Maximum (bytes).
        max: usize,
    },
    /// A package type byte that is none of V v M O I S P U.
    #[error("unknown RTDE package type {ptype} (0x{ptype:02x})")]
    UnknownType {
        /// The type byte.
        ptype: u8,
    },
    /// Fewer bytes than a field needs.
    #[error("truncated RTDE {what}: needs {needed} bytes, {available} available")]
    Truncated {
        /// Which field.
        what: &'static str,
        /// Bytes needed.
        needed: usize,
        /// Bytes there.
        available: usize,
    },
    /// A payload of a fixed-length package with the wrong length.
    #[error("RTDE {what} payload has {got} bytes, expected {expected}")]
    BadLength {
        /// Which package.
        what: &'static str,
        /// Expected payload bytes.
        expected: usize,
        /// Actual payload bytes.
        got: usize,
    },
    /// A text field that is not UTF-8.
    #[error("RTDE {what} is not valid UTF-8")]
    InvalidUtf8 {
        /// Which field.
        what: &'static str,
    },
    /// A text field too long for its u8 length prefix (encoding).
    #[error("RTDE {what} is {len} bytes, at most {max} fit")]
    TooLong {
        /// Which field.
        what: &'static str,
        /// Its length (bytes).
        len: usize,
        /// Maximum (bytes).
        max: usize,
    },
    /// An output slice too small for what is being encoded.
    #[error("buffer too small: {needed} bytes needed, {available} available")]
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes available.
        available: usize,
    },
    /// The stream decoder has no room for more bytes (the caller did not drain packages).
    #[error("RTDE stream buffer full ({capacity} bytes)")]
    BufferFull {
        /// Buffer capacity (bytes).
        capacity: usize,
    },
    /// The stream ended in the middle of a package.
    #[error("RTDE stream ended inside a package ({buffered} bytes buffered)")]
    UnexpectedEof {
        /// Bytes of the incomplete package.
        buffered: usize,
    },
    /// A data package whose field bytes do not match the recipe.
    #[error("RTDE data package has {got} field bytes, the recipe needs {expected}")]
    RecipeMismatch {
        /// Bytes the recipe's types need.
        expected: usize,
        /// Bytes in the package.
        got: usize,
    },
}

/// RTDE package types (the header's type byte).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum PackageType {
    /// `V` (86): request protocol version.
    RequestProtocolVersion = b'V',
    /// `v` (118): get URControl version.
    GetUrControlVersion = b'v',
    /// `M` (77): text message.
    TextMessage = b'M',
    /// `U` (85): data package.
    DataPackage = b'U',
    /// `O` (79): setup outputs.
    SetupOutputs = b'O',
    /// `I` (73): setup inputs.
    SetupInputs = b'I',
    /// `S` (83): start.
    Start = b'S',
    /// `P` (80): pause.
    Pause = b'P',
}

impl PackageType {
    /// The type for a header byte.
    ///
    /// # Errors
    /// [`WireError::UnknownType`] for any other byte.
    pub const fn from_u8(b: u8) -> Result<PackageType, WireError> {
        Ok(match b {
            b'V' => PackageType::RequestProtocolVersion,
            b'v' => PackageType::GetUrControlVersion,
            b'M' => PackageType::TextMessage,
            b'U' => PackageType::DataPackage,
            b'O' => PackageType::SetupOutputs,
            b'I' => PackageType::SetupInputs,
            b'S' => PackageType::Start,
            b'P' => PackageType::Pause,
            ptype => return Err(WireError::UnknownType { ptype }),
        })
    }
}

/// RTDE protocol version. Before a `V` request is accepted a connection speaks version 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ProtocolVersion {
    /// Version 1 (CB3 before 3.5): one output recipe, no frequency, no recipe id in output data packages.
    V1 = 1,
    /// Version 2: output frequency, several recipes, recipe id in every data package.
    V2 = 2,
}

impl ProtocolVersion {
    /// The number on the wire.
    pub const fn as_u16(self) -> u16 {
        self as u16
    }

    /// The version for a number, if it is 1 or 2.
    pub const fn from_u16(v: u16) -> Option<ProtocolVersion> {
        match v {
            1 => Some(ProtocolVersion::V1),
            2 => Some(ProtocolVersion::V2),
            _ => None,
        }
    }
}

/// Controller software version from `v` (e.g. 5.11.1.108318 on a UR5e). Major 3 is CB3, 5 e-Series.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ControllerVersion {
    /// Major (3 CB3, 5 e-Series).
    pub major: u32,
    /// Minor.
    pub minor: u32,
    /// Bugfix.
    pub bugfix: u32,
    /// Build.
    pub build: u32,
}

impl ControllerVersion {
    /// A version from its four numbers.
    pub const fn new(major: u32, minor: u32, bugfix: u32, build: u32) -> ControllerVersion {
        ControllerVersion {
            major,
            minor,
            bugfix,
            build,
        }
    }

    /// Whether the controller is an e-Series (or later) controller with 500 Hz RTDE.
    pub const fn is_eseries(&self) -> bool {
        self.major >= 5
    }

    /// Highest output frequency the controller serves (Hz): 125 for CB3, 500 for e-Series.
    pub const fn max_frequency_hz(&self) -> f64 {
        if self.is_eseries() { 500.0 } else { 125.0 }
    }
}

impl std::fmt::Display for ControllerVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}.{}.{}.{}",
            self.major, self.minor, self.bugfix, self.build
        )
    }
}

/// Severity of a text message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum MessageLevel {
    /// 0.
    Exception = 0,
    /// 1.
    Error = 1,
    /// 2.
    Warning = 2,
    /// 3.
    Info = 3,
}

impl MessageLevel {
    /// The level for a wire byte (`None` for bytes above 3).
    pub const fn from_u8(b: u8) -> Option<MessageLevel> {
        match b {
            0 => Some(MessageLevel::Exception),
            1 => Some(MessageLevel::Error),
            2 => Some(MessageLevel::Warning),
            3 => Some(MessageLevel::Info),
            _ => None,
        }
    }
}

/// A text message (`M`), either direction.
///
/// Protocol v1 carries only level and text (encoding drops `source`); v2 carries all three.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TextMessage<'a> {
    /// The text (at most 255 bytes in v2).
    pub message: &'a str,
    /// Who sent it (v2, at most 255 bytes; empty in v1).
    pub source: &'a str,
    /// Severity, see [`MessageLevel`] (kept raw: a server may send other values).
    pub level: u8,
}

/// Packages a client sends to the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClientMessage<'a> {
    /// `V`: ask for a protocol version.
    RequestProtocolVersion {
        /// Requested version (1 or 2; other numbers are sent as they are).
        version: u16,
    },
    /// `v`: ask for the controller version.
    GetUrControlVersion,
    /// `M`: a text message for the controller's log (v2 layout in both versions: v1 servers ignore it).
    TextMessage(TextMessage<'a>),
    /// `O`: set up an output recipe.
    SetupOutputs {
        /// Output frequency (Hz); `Some` in v2, `None` in v1.
        frequency: Option<f64>,
        /// Comma-separated variable names.
        variables: &'a str,
    },
    /// `I`: set up an input recipe.
    SetupInputs {
        /// Comma-separated variable names.
        variables: &'a str,
    },
    /// `S`: start streaming.
    Start,
    /// `P`: pause streaming.
    Pause,
    /// `U`: input values for a recipe.
    DataPackage {
        /// Input recipe id from the setup-inputs reply.
        recipe_id: u8,
        /// The encoded fields in recipe order (see [`encode_fields`]).
        payload: &'a [u8],
    },
}

/// Packages the controller sends to a client.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ServerMessage<'a> {
    /// `V` reply.
    ProtocolVersionReply {
        /// Whether the requested version is accepted.
        accepted: bool,
    },
    /// `v` reply.
    UrControlVersion(ControllerVersion),
    /// `M`: a text message.
    TextMessage(TextMessage<'a>),
    /// `O` reply.
    SetupOutputsReply {
        /// Recipe id (v2; `None` in v1, which has a single output recipe). 0 means the setup failed.
        recipe_id: Option<u8>,
        /// Comma-separated type names, `NOT_FOUND` for unknown names.
        types: &'a str,
    },
    /// `I` reply.
    SetupInputsReply {
        /// Recipe id; 0 means the setup failed.
        recipe_id: u8,
        /// Comma-separated type names, `NOT_FOUND` / `IN_USE` where a name cannot be used.
        types: &'a str,
    },
    /// `S` reply.
    StartReply {
        /// Whether streaming started.
        accepted: bool,
    },
    /// `P` reply.
    PauseReply {
        /// Whether streaming paused.
        accepted: bool,
    },
    /// `U`: output values.
    DataPackage {
        /// Output recipe id (v2; `None` in v1).
        recipe_id: Option<u8>,
        /// The encoded fields in recipe order (see [`decode_fields`]).
        payload: &'a [u8],
    },
}

/// Splits a comma-separated name or type list, skipping empty entries (so a trailing comma is harmless) and
/// surrounding whitespace.
pub fn split_list(list: &str) -> impl Iterator<Item = &str> {
    list.split(',').map(str::trim).filter(|s| !s.is_empty())
}

/// Starts a package in `out`: writes a header with a placeholder size. Returns the package's start offset for
/// [`finish_package`]. Appending to a `Vec` with enough capacity does not allocate.
pub fn begin_package(out: &mut Vec<u8>, ptype: PackageType) -> usize {
    let start = out.len();
    out.extend_from_slice(&[0, 0, ptype as u8]);
    start
}

/// Patches the size field of the package started at `start` (by [`begin_package`]).
///
/// # Errors
/// [`WireError::Oversized`] if the package grew beyond 65535 bytes; `out` is then truncated back to `start`.
pub fn finish_package(out: &mut Vec<u8>, start: usize) -> Result<(), WireError> {
    let size = out.len() - start;
    let Ok(size16) = u16::try_from(size) else {
        out.truncate(start);
        return Err(WireError::Oversized {
            size,
            max: MAX_PACKAGE_LEN,
        });
    };
    out[start..start + 2].copy_from_slice(&size16.to_be_bytes());
    Ok(())
}

/// One whole package: header, then `body`'s bytes, then the size patched in; on any error (`body`'s or
/// [`WireError::Oversized`]) `out` is truncated back to where it was.
fn encode_package(
    out: &mut Vec<u8>,
    ptype: PackageType,
    body: impl FnOnce(&mut Vec<u8>) -> Result<(), WireError>,
) -> Result<(), WireError> {
    let start = begin_package(out, ptype);
    if let Err(e) = body(out) {
        out.truncate(start);
        return Err(e);
    }
    finish_package(out, start)
}

fn push_str_u8(out: &mut Vec<u8>, s: &str, what: &'static str) -> Result<(), WireError> {
    let len = u8::try_from(s.len()).map_err(|_| WireError::TooLong {
        what,
        len: s.len(),
        max: 255,
    })?;
    out.push(len);
    out.extend_from_slice(s.as_bytes());
    Ok(())
}

fn utf8<'a>(b: &'a [u8], what: &'static str) -> Result<&'a str, WireError> {
    std::str::from_utf8(b).map_err(|_| WireError::InvalidUtf8 { what })
}

fn exact<'a>(payload: &'a [u8], n: usize, what: &'static str) -> Result<&'a [u8], WireError> {
    if payload.len() != n {
        return Err(WireError::BadLength {
            what,
            expected: n,
            got: payload.len(),
        });
    }
    Ok(payload)
}

fn first_byte(payload: &[u8], what: &'static str) -> Result<u8, WireError> {
    payload.first().copied().ok_or(WireError::Truncated {
        what,
        needed: 1,
        available: 0,
    })
}

fn encode_text(
    out: &mut Vec<u8>,
    t: &TextMessage<'_>,
    version: ProtocolVersion,
) -> Result<(), WireError> {
    match version {
        ProtocolVersion::V1 => {
            out.push(t.level);
            out.extend_from_slice(t.message.as_bytes());
        }
        ProtocolVersion::V2 => {
            push_str_u8(out, t.message, "text message")?;
            push_str_u8(out, t.source, "text message source")?;
            out.push(t.level);
        }
    }
    Ok(())
}

fn decode_text(p: &[u8], version: ProtocolVersion) -> Result<TextMessage<'_>, WireError> {
    match version {
        ProtocolVersion::V1 => {
            let level = first_byte(p, "text message level")?;
            Ok(TextMessage {
                message: utf8(&p[1..], "text message")?,
                source: "",
                level,
            })
        }
        ProtocolVersion::V2 => {
            let mlen = usize::from(first_byte(p, "text message length")?);
            let rest = &p[1..];
            if rest.len() < mlen + 1 {
                return Err(WireError::Truncated {
                    what: "text message",
                    needed: mlen + 1,
                    available: rest.len(),
                });
            }
            let message = utf8(&rest[..mlen], "text message")?;
            let rest = &rest[mlen..];
            let slen = usize::from(rest[0]);
            let rest = &rest[1..];
            if rest.len() != slen + 1 {
                if rest.len() < slen + 1 {
                    return Err(WireError::Truncated {
                        what: "text message source",
                        needed: slen + 1,
                        available: rest.len(),
                    });
                }
                return Err(WireError::BadLength {
                    what: "text message",
                    expected: p.len() - (rest.len() - slen - 1),
                    got: p.len(),
                });
            }
            let source = utf8(&rest[..slen], "text message source")?;
            Ok(TextMessage {
                message,
                source,
                level: rest[slen],
            })
        }
    }
}

impl ClientMessage<'_> {
    /// The package type.
    pub const fn package_type(&self) -> PackageType {
        match self {
            ClientMessage::RequestProtocolVersion { .. } => PackageType::RequestProtocolVersion,
            ClientMessage::GetUrControlVersion => PackageType::GetUrControlVersion,
            ClientMessage::TextMessage(_) => PackageType::TextMessage,
            ClientMessage::SetupOutputs { .. } => PackageType::SetupOutputs,
            ClientMessage::SetupInputs { .. } => PackageType::SetupInputs,
            ClientMessage::Start => PackageType::Start,
            ClientMessage::Pause => PackageType::Pause,
            ClientMessage::DataPackage { .. } => PackageType::DataPackage,
        }
    }

    /// Appends the whole package (header included) to `out`. `SetupOutputs` carries the frequency iff it is `Some`
    /// (v2); text messages use the v2 layout. Does not allocate if `out` has the capacity.
    ///
    /// # Errors
    /// [`WireError::Oversized`] beyond 65535 bytes, [`WireError::TooLong`] for text fields over 255 bytes.
    pub fn encode(&self, out: &mut Vec<u8>) -> Result<(), WireError> {
        encode_package(out, self.package_type(), |out| match *self {
            ClientMessage::RequestProtocolVersion { version } => {
                out.extend_from_slice(&version.to_be_bytes());
                Ok(())
            }
            ClientMessage::GetUrControlVersion | ClientMessage::Start | ClientMessage::Pause => {
                Ok(())
            }
            ClientMessage::TextMessage(ref t) => encode_text(out, t, ProtocolVersion::V2),
            ClientMessage::SetupOutputs {
                frequency,
                variables,
            } => {
                if let Some(f) = frequency {
                    out.extend_from_slice(&f.to_be_bytes());
                }
                out.extend_from_slice(variables.as_bytes());
                Ok(())
            }
            ClientMessage::SetupInputs { variables } => {
                out.extend_from_slice(variables.as_bytes());
                Ok(())
            }
            ClientMessage::DataPackage { recipe_id, payload } => {
                out.push(recipe_id);
                out.extend_from_slice(payload);
                Ok(())
            }
        })
    }
}

impl<'a> ClientMessage<'a> {
    /// Decodes a client package as a server sees it, given the connection's negotiated `version` (which decides
    /// whether `O` carries a frequency). Text messages are read with the v2 layout in v2, v1 layout in v1.
    ///
    /// # Errors
    /// A [`WireError`] naming the bad field; never panics.
    pub fn decode(
        pkg: Package<'a>,
        version: ProtocolVersion,
    ) -> Result<ClientMessage<'a>, WireError> {
        let p = pkg.payload;
        Ok(match pkg.ptype {
            PackageType::RequestProtocolVersion => {
                let b = exact(p, 2, "request protocol version")?;
                ClientMessage::RequestProtocolVersion {
                    version: u16::from_be_bytes([b[0], b[1]]),
                }
            }
            PackageType::GetUrControlVersion => {
                exact(p, 0, "get URControl version")?;
                ClientMessage::GetUrControlVersion
            }
            PackageType::TextMessage => ClientMessage::TextMessage(decode_text(p, version)?),
            PackageType::SetupOutputs => match version {
                ProtocolVersion::V1 => ClientMessage::SetupOutputs {
                    frequency: None,
                    variables: utf8(p, "setup outputs names")?,
                },
                ProtocolVersion::V2 => {
                    if p.len() < 8 {
                        return Err(WireError::Truncated {
                            what: "setup outputs frequency",
                            needed: 8,
                            available: p.len(),
                        });
                    }
                    let f = f64::from_bits(u64::from_be_bytes([
                        p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7],
                    ]));
                    ClientMessage::SetupOutputs {
                        frequency: Some(f),
                        variables: utf8(&p[8..], "setup outputs names")?,
                    }
                }
            },
            PackageType::SetupInputs => ClientMessage::SetupInputs {
                variables: utf8(p, "setup inputs names")?,
            },
            PackageType::Start => {
                exact(p, 0, "start")?;
                ClientMessage::Start
            }
            PackageType::Pause => {
                exact(p, 0, "pause")?;
                ClientMessage::Pause
            }
            PackageType::DataPackage => {
                let recipe_id = first_byte(p, "data package recipe id")?;
                ClientMessage::DataPackage {
                    recipe_id,
                    payload: &p[1..],
                }
            }
        })
    }
}

impl ServerMessage<'_> {
    /// The package type.
    pub const fn package_type(&self) -> PackageType {
        match self {
            ServerMessage::ProtocolVersionReply { .. } => PackageType::RequestProtocolVersion,
            ServerMessage::UrControlVersion(_) => PackageType::GetUrControlVersion,
            ServerMessage::TextMessage(_) => PackageType::TextMessage,
            ServerMessage::SetupOutputsReply { .. } => PackageType::SetupOutputs,
            ServerMessage::SetupInputsReply { .. } => PackageType::SetupInputs,
            ServerMessage::StartReply { .. } => PackageType::Start,
            ServerMessage::PauseReply { .. } => PackageType::Pause,
            ServerMessage::DataPackage { .. } => PackageType::DataPackage,
        }
    }

    /// Appends the whole package (header included) to `out`. Recipe ids are written iff they are `Some`; text
    /// messages use the layout of `version`. Does not allocate if `out` has the capacity.
    ///
    /// # Errors
    /// [`WireError::Oversized`] beyond 65535 bytes, [`WireError::TooLong`] for v2 text fields over 255 bytes.
    pub fn encode(&self, version: ProtocolVersion, out: &mut Vec<u8>) -> Result<(), WireError> {
        encode_package(out, self.package_type(), |out| match *self {
            ServerMessage::ProtocolVersionReply { accepted }
            | ServerMessage::StartReply { accepted }
            | ServerMessage::PauseReply { accepted } => {
                out.push(u8::from(accepted));
                Ok(())
            }
            ServerMessage::UrControlVersion(v) => {
                for x in [v.major, v.minor, v.bugfix, v.build] {
                    out.extend_from_slice(&x.to_be_bytes());
                }
                Ok(())
            }
            ServerMessage::TextMessage(ref t) => encode_text(out, t, version),
            ServerMessage::SetupOutputsReply { recipe_id, types } => {
                if let Some(id) = recipe_id {
                    out.push(id);
                }
                out.extend_from_slice(types.as_bytes());
                Ok(())
            }
            ServerMessage::SetupInputsReply { recipe_id, types } => {
                out.push(recipe_id);
                out.extend_from_slice(types.as_bytes());
                Ok(())
            }
            ServerMessage::DataPackage { recipe_id, payload } => {
                if let Some(id) = recipe_id {
                    out.push(id);
                }
                out.extend_from_slice(payload);
                Ok(())
            }
        })
    }
}

impl<'a> ServerMessage<'a> {
    /// Decodes a server package as a client sees it, given the connection's negotiated `version` (which decides the
    /// text-message layout and whether `O` replies and `U` packages carry a recipe id).
    ///
    /// # Errors
    /// A [`WireError`] naming the bad field; never panics.
    pub fn decode(
        pkg: Package<'a>,
        version: ProtocolVersion,
    ) -> Result<ServerMessage<'a>, WireError> {
        let p = pkg.payload;
        let v2 = version == ProtocolVersion::V2;
        Ok(match pkg.ptype {
            PackageType::RequestProtocolVersion => ServerMessage::ProtocolVersionReply {
                accepted: exact(p, 1, "protocol version reply")?[0] != 0,
            },
            PackageType::GetUrControlVersion => {
                let b = exact(p, 16, "URControl version")?;
                let w = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
                ServerMessage::UrControlVersion(ControllerVersion::new(w(0), w(4), w(8), w(12)))
            }
            PackageType::TextMessage => ServerMessage::TextMessage(decode_text(p, version)?),
            PackageType::SetupOutputs => {
                if v2 {
                    let id = first_byte(p, "setup outputs recipe id")?;
                    ServerMessage::SetupOutputsReply {
                        recipe_id: Some(id),
                        types: utf8(&p[1..], "setup outputs types")?,
                    }
                } else {
                    ServerMessage::SetupOutputsReply {
                        recipe_id: None,
                        types: utf8(p, "setup outputs types")?,
                    }
                }
            }
            PackageType::SetupInputs => {
                let id = first_byte(p, "setup inputs recipe id")?;
                ServerMessage::SetupInputsReply {
                    recipe_id: id,
                    types: utf8(&p[1..], "setup inputs types")?,
                }
            }
            PackageType::Start => ServerMessage::StartReply {
                accepted: exact(p, 1, "start reply")?[0] != 0,
            },
            PackageType::Pause => ServerMessage::PauseReply {
                accepted: exact(p, 1, "pause reply")?[0] != 0,
            },
            PackageType::DataPackage => {
                if v2 {
                    let id = first_byte(p, "data package recipe id")?;
                    ServerMessage::DataPackage {
                        recipe_id: Some(id),
                        payload: &p[1..],
                    }
                } else {
                    ServerMessage::DataPackage {
                        recipe_id: None,
                        payload: p,
                    }
                }
            }
        })
    }
}

/// Bytes the fields of a recipe with these types occupy in a data package.
pub fn recipe_payload_len(types: &[FieldType]) -> usize {
    types.iter().map(|t| t.size()).sum()
}

/// Decodes the fields of a data package (the payload after any recipe id) into `out`, one value per type.
///
/// # Errors
/// [`WireError::RecipeMismatch`] if the byte count is not exactly what `types` need, [`WireError::BufferTooSmall`]
/// if `out` is shorter than `types`.
pub fn decode_fields(
    payload: &[u8],
    types: &[FieldType],
    out: &mut [Value],
) -> Result<(), WireError> {
    let expected = recipe_payload_len(types);
    if payload.len() != expected {
        return Err(WireError::RecipeMismatch {
            expected,
            got: payload.len(),
        });
    }
    if out.len() < types.len() {
        return Err(WireError::BufferTooSmall {
            needed: types.len(),
            available: out.len(),
        });
    }
    let mut off = 0;
    for (ty, slot) in types.iter().zip(out.iter_mut()) {
        *slot = Value::decode(*ty, &payload[off..])?;
        off += ty.size();
    }
    Ok(())
}

/// Appends the encoded values in order (the fields of a data package). Does not allocate given the capacity.
pub fn encode_fields(values: &[Value], out: &mut Vec<u8>) {
    for v in values {
        v.encode(out);
    }
}

/// Parses a setup reply's type list into the types of the recipe, in order. Entries that are `NOT_FOUND`/`IN_USE`
/// or unknown strings yield `Err(the string)` at their position, so the caller can name the variable.
pub fn parse_type_list(types: &str) -> impl Iterator<Item = Result<FieldType, &str>> {
    split_list(types).map(|t| FieldType::from_name(t).ok_or(t))
}

#[cfg(test)]
mod tests;
