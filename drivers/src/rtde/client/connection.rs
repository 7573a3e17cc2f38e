//! One RTDE connection: socket, handshake, recipe setup, start/pause, framing.

use std::io::{ErrorKind, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use crate::rtde::wire::{
    self, ClientMessage, ControllerVersion, FieldType, IN_USE, MessageLevel, NOT_FOUND,
    PackageDecoder, PackageType, ProtocolVersion, ServerMessage,
};

use super::RtdeError;
use crate::log_limit::{self, LogLimit, Suppressed};

/// Default RTDE port.
pub const RTDE_PORT: u16 = 30004;

/// How to reach the controller, and how long to wait.
#[derive(Debug, Clone, PartialEq)]
pub struct ConnectConfig {
    /// Controller address and port (usually port 30004).
    pub addr: SocketAddr,
    /// TCP connect timeout.
    pub connect_timeout: Duration,
    /// Longest wait for each handshake reply, and for each data package in a blocking receive.
    pub io_timeout: Duration,
    /// Highest protocol version to ask for (V2: ask for 2, fall back to 1 if refused).
    pub protocol: ProtocolVersion,
}

impl ConnectConfig {
    /// Defaults for `addr`: 1 s connect timeout, 500 ms reply timeout, protocol 2 with fallback.
    pub fn new(addr: SocketAddr) -> ConnectConfig {
        ConnectConfig {
            addr,
            connect_timeout: Duration::from_secs(1),
            io_timeout: Duration::from_millis(500),
            protocol: ProtocolVersion::V2,
        }
    }

    /// Resolves `host` (name or IP) with port 30004.
    ///
    /// # Errors
    /// [`RtdeError::Resolve`] if the name does not resolve.
    pub fn for_host(host: &str) -> Result<ConnectConfig, RtdeError> {
        let addr = (host, RTDE_PORT)
            .to_socket_addrs()
            .ok()
            .and_then(|mut a| a.next())
            .ok_or_else(|| RtdeError::Resolve {
                host: host.to_owned(),
            })?;
        Ok(ConnectConfig::new(addr))
    }
}

/// A negotiated recipe: id, and the variables the controller accepted with their types (in wire order).
#[derive(Debug, Clone, PartialEq)]
pub struct Recipe {
    /// Recipe id (`None` for a v1 output recipe, which has none on the wire).
    pub id: Option<u8>,
    /// Accepted variable names, in package order.
    pub names: Vec<String>,
    /// Their types.
    pub types: Vec<FieldType>,
    /// Requested names the controller answered `NOT_FOUND` for (outputs only; dropped with a warning).
    pub dropped: Vec<String>,
}

impl Recipe {
    /// Payload bytes of one data package of this recipe (without the recipe id).
    pub fn payload_len(&self) -> usize {
        wire::recipe_payload_len(&self.types)
    }

    /// Position of a variable in the recipe.
    pub fn position(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }
}

/// A connected, negotiated RTDE session (low level; [`super::RtdeReceive`] and [`super::RtdeControl`] build on it).
#[derive(Debug)]
pub struct Connection {
    stream: TcpStream,
    decoder: PackageDecoder,
    out: Vec<u8>,
    version: ProtocolVersion,
    controller: ControllerVersion,
    config: ConnectConfig,
    read_timeout: Option<Duration>,
    text: TextLog,
}

/// Text messages logged per second (burst) before the rest are counted instead of logged.
pub const TEXT_LOG_BURST: u32 = 10;
/// How often a summary of suppressed text messages is logged, and the budget refills.
pub const TEXT_LOG_WINDOW: Duration = Duration::from_secs(1);

/// Rate limit for the controller's text messages (`M`): at most [`TEXT_LOG_BURST`] lines per [`TEXT_LOG_WINDOW`],
/// then one summary line per window with the number suppressed and the last one's text (a [`LogLimit`]). A
/// controller (or a broken proxy) flooding messages cannot flood the log. No allocation: the last text is kept in a
/// fixed buffer.
#[derive(Debug)]
pub struct TextLog {
    limit: LogLimit,
    last: [u8; 160],
    last_len: usize,
    last_level: u8,
}

impl Default for TextLog {
    fn default() -> Self {
        Self {
            limit: LogLimit::new(TEXT_LOG_BURST, TEXT_LOG_WINDOW),
            last: [0; 160],
            last_len: 0,
            last_level: 3,
        }
    }
}

fn emit(level: u8, source: &str, message: &str) {
    match MessageLevel::from_u8(level) {
        Some(MessageLevel::Exception | MessageLevel::Error) => {
            tracing::error!(source, "RTDE controller message: {message}");
        }
        Some(MessageLevel::Warning) => tracing::warn!(source, "RTDE controller message: {message}"),
        _ => tracing::info!(source, "RTDE controller message: {message}"),
    }
}

/// The summary line of a window that suppressed messages; `last` (level `level`) is the last one suppressed.
fn summarise(s: &Suppressed, last: &[u8], level: u8) {
    let last = core::str::from_utf8(last).unwrap_or("");
    tracing::warn!(
        suppressed = s.count,
        total_suppressed = s.total,
        "RTDE controller messages: suppressed {} in the last {:.1} s (more than {} per second); last (level {}): \
         {last}",
        s.count,
        s.over.as_secs_f64(),
        s.burst,
        level,
    );
}

impl TextLog {
    /// Handles one message received at `now`.
    pub fn message(&mut self, t: &wire::TextMessage<'_>, now: Instant) {
        let (last, level) = (&self.last[..self.last_len], self.last_level);
        if self.limit.admit(now, |s| summarise(s, last, level)) {
            emit(t.level, t.source, t.message);
            return;
        }
        let m = log_limit::clip(t.message, self.last.len());
        self.last[..m.len()].copy_from_slice(m.as_bytes());
        self.last_len = m.len();
        self.last_level = t.level;
    }

    /// Logs the summary of a window that has ended (call now and then, e.g. on every poll). Reads the clock only
    /// when something was suppressed.
    pub fn flush(&mut self) {
        if self.limit.pending() {
            let (last, level) = (&self.last[..self.last_len], self.last_level);
            self.limit
                .roll(Instant::now(), |s| summarise(s, last, level));
        }
    }

    /// Messages not logged so far (summarised instead).
    pub fn suppressed_total(&self) -> u64 {
        self.limit.suppressed_total()
    }
}

fn map_io(e: std::io::Error, during: &'static str) -> RtdeError {
    match e.kind() {
        ErrorKind::WouldBlock | ErrorKind::TimedOut => RtdeError::Timeout { during },
        ErrorKind::UnexpectedEof
        | ErrorKind::ConnectionReset
        | ErrorKind::ConnectionAborted
        | ErrorKind::BrokenPipe => RtdeError::Disconnected { during },
        _ => RtdeError::Io { during, source: e },
    }
}

/// What a reply wait produced (owned, since it outlives the decoder borrow).
enum Reply {
    Accepted(bool),
    Version(ControllerVersion),
    Setup { id: Option<u8>, types: String },
}

impl Connection {
    /// Connects, negotiates the protocol version (2, falling back to 1 when refused) and reads the controller version.
    ///
    /// # Errors
    /// [`RtdeError::Connect`], [`RtdeError::Timeout`], [`RtdeError::ProtocolRefused`], or a wire/IO error.
    pub fn connect(config: &ConnectConfig) -> Result<Connection, RtdeError> {
        let stream =
            TcpStream::connect_timeout(&config.addr, config.connect_timeout).map_err(|source| {
                RtdeError::Connect {
                    addr: config.addr,
                    source,
                }
            })?;
        let _ = stream.set_nodelay(true);
        stream
            .set_write_timeout(Some(config.io_timeout))
            .map_err(|e| map_io(e, "configuring the socket"))?;
        let mut c = Connection {
            stream,
            decoder: PackageDecoder::new(),
            out: Vec::with_capacity(4096),
            version: ProtocolVersion::V1,
            controller: ControllerVersion::new(0, 0, 0, 0),
            config: config.clone(),
            read_timeout: None,
            text: TextLog::default(),
        };
        c.negotiate()?;
        Ok(c)
    }

    fn negotiate(&mut self) -> Result<(), RtdeError> {
        let mut accepted = None;
        let mut tried = Vec::new();
        for v in [ProtocolVersion::V2, ProtocolVersion::V1] {
            if v > self.config.protocol {
                continue;
            }
            tried.push(v.as_u16());
            self.send_msg(
                &ClientMessage::RequestProtocolVersion {
                    version: v.as_u16(),
                },
                "requesting protocol",
            )?;
            if let Reply::Accepted(true) =
                self.wait_reply(PackageType::RequestProtocolVersion, "protocol version")?
            {
                accepted = Some(v);
                break;
            }
            tracing::warn!(
                "RTDE server at {} refused protocol version {}",
                self.config.addr,
                v.as_u16()
            );
        }
        self.version = accepted.ok_or(RtdeError::ProtocolRefused { tried })?;
        self.send_msg(
            &ClientMessage::GetUrControlVersion,
            "requesting controller version",
        )?;
        if let Reply::Version(v) =
            self.wait_reply(PackageType::GetUrControlVersion, "controller version")?
        {
            self.controller = v;
        }
        tracing::info!(
            "RTDE connected to {}: protocol {}, controller {}",
            self.config.addr,
            self.version.as_u16(),
            self.controller
        );
        Ok(())
    }

    /// Negotiated protocol version.
    pub fn protocol(&self) -> ProtocolVersion {
        self.version
    }

    /// Controller software version.
    pub fn controller_version(&self) -> ControllerVersion {
        self.controller
    }

    /// The configuration this connection was made with.
    pub fn config(&self) -> &ConnectConfig {
        &self.config
    }

    fn send_msg(&mut self, msg: &ClientMessage<'_>, during: &'static str) -> Result<(), RtdeError> {
        self.out.clear();
        msg.encode(&mut self.out)?;
        self.stream
            .write_all(&self.out)
            .map_err(|e| map_io(e, during))
    }

    /// Sends pre-encoded package bytes (one or more complete packages).
    ///
    /// # Errors
    /// [`RtdeError::Timeout`] (write timeout), [`RtdeError::Disconnected`], [`RtdeError::Io`].
    pub fn send_raw(&mut self, bytes: &[u8], during: &'static str) -> Result<(), RtdeError> {
        self.stream.write_all(bytes).map_err(|e| map_io(e, during))
    }

    fn set_read_timeout(&mut self, t: Duration) -> Result<(), RtdeError> {
        // Whole milliseconds, rounded up: the first wait of every receive then asks for the same value as the last
        // one, so the hot path does not pay a setsockopt per package.
        let ms = t
            .as_nanos()
            .div_ceil(1_000_000)
            .clamp(1, u128::from(u32::MAX));
        let t = Duration::from_millis(ms as u64);
        if self.read_timeout != Some(t) {
            self.stream
                .set_read_timeout(Some(t))
                .map_err(|e| map_io(e, "configuring the socket"))?;
            self.read_timeout = Some(t);
        }
        Ok(())
    }

    /// Reads once from the socket into the decoder, blocking at most `timeout`.
    fn fill(&mut self, timeout: Duration, during: &'static str) -> Result<(), RtdeError> {
        self.set_read_timeout(timeout)?;
        match self.decoder.read_from(&mut self.stream) {
            Ok(0) => Err(RtdeError::Disconnected { during }),
            Ok(_) => Ok(()),
            Err(e) if e.kind() == ErrorKind::Interrupted => Ok(()),
            Err(e) => Err(map_io(e, during)),
        }
    }

    /// Non-blocking: reads whatever the socket already has into the decoder. Returns whether it stopped because the
    /// decoder's buffer is full (so more bytes may still be waiting in the socket).
    fn fill_nonblocking(&mut self, during: &'static str) -> Result<bool, RtdeError> {
        self.stream
            .set_nonblocking(true)
            .map_err(|e| map_io(e, during))?;
        let r = loop {
            match self.decoder.read_from(&mut self.stream) {
                Ok(0) if self.decoder.spare().is_empty() => break Ok(true),
                Ok(0) => break Err(RtdeError::Disconnected { during }),
                Ok(_) => {}
                Err(e) if e.kind() == ErrorKind::WouldBlock => break Ok(false),
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => break Err(map_io(e, during)),
            }
            if self.decoder.spare().is_empty() {
                break Ok(true);
            }
        };
        self.stream
            .set_nonblocking(false)
            .map_err(|e| map_io(e, during))?;
        r
    }

    /// Waits for the reply of `expected` type, skipping text messages (logged) and data packages.
    fn wait_reply(
        &mut self,
        expected: PackageType,
        during: &'static str,
    ) -> Result<Reply, RtdeError> {
        let deadline = Instant::now() + self.config.io_timeout;
        loop {
            while let Some(pkg) = self.decoder.next_package()? {
                if pkg.ptype != expected {
                    if let Ok(ServerMessage::TextMessage(t)) =
                        ServerMessage::decode(pkg, self.version)
                    {
                        self.text.message(&t, Instant::now());
                    }
                    continue;
                }
                return Ok(match ServerMessage::decode(pkg, self.version)? {
                    ServerMessage::ProtocolVersionReply { accepted }
                    | ServerMessage::StartReply { accepted }
                    | ServerMessage::PauseReply { accepted } => Reply::Accepted(accepted),
                    ServerMessage::UrControlVersion(v) => Reply::Version(v),
                    ServerMessage::SetupOutputsReply { recipe_id, types } => Reply::Setup {
                        id: recipe_id,
                        types: types.to_owned(),
                    },
                    ServerMessage::SetupInputsReply { recipe_id, types } => Reply::Setup {
                        id: Some(recipe_id),
                        types: types.to_owned(),
                    },
                    // Not reachable: `expected` is never M or U.
                    ServerMessage::TextMessage(_) | ServerMessage::DataPackage { .. } => continue,
                });
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(RtdeError::Timeout { during });
            }
            self.fill(deadline - now, during)?;
        }
    }

    /// Sets up an output recipe at `frequency_hz` (v2; ignored in v1, which streams at the controller rate).
    ///
    /// Names the controller answers `NOT_FOUND` for are dropped with a warning and the recipe is requested again
    /// without them; the dropped names are in [`Recipe::dropped`]. The frequency is clamped to the controller's
    /// maximum (125 Hz CB3, 500 Hz e-Series).
    ///
    /// # Errors
    /// [`RtdeError::SetupRejected`], [`RtdeError::NoOutputs`] if nothing is left, or IO/wire errors.
    pub fn setup_outputs(
        &mut self,
        names: &[&str],
        frequency_hz: f64,
    ) -> Result<Recipe, RtdeError> {
        let max = self.controller.max_frequency_hz();
        let freq = if !(frequency_hz.is_finite() && frequency_hz > 0.0) {
            max
        } else if frequency_hz > max {
            tracing::warn!(
                "RTDE output frequency {frequency_hz} Hz clamped to the controller's {max} Hz"
            );
            max
        } else {
            frequency_hz
        };
        let mut want: Vec<&str> = names.to_vec();
        let mut dropped = Vec::new();
        for _attempt in 0..2 {
            let list = want.join(",");
            let frequency = (self.version == ProtocolVersion::V2).then_some(freq);
            self.send_msg(
                &ClientMessage::SetupOutputs {
                    frequency,
                    variables: &list,
                },
                "setting up outputs",
            )?;
            let Reply::Setup { id, types } =
                self.wait_reply(PackageType::SetupOutputs, "setup outputs reply")?
            else {
                return Err(RtdeError::SetupRejected {
                    what: "outputs",
                    reason: "unexpected reply".to_owned(),
                });
            };
            let parsed: Vec<&str> = wire::split_list(&types).collect();
            if parsed.len() != want.len() {
                return Err(RtdeError::SetupRejected {
                    what: "outputs",
                    reason: format!("{} types for {} names: `{types}`", parsed.len(), want.len()),
                });
            }
            let not_found: Vec<&str> = want
                .iter()
                .zip(&parsed)
                .filter(|(_, t)| **t == NOT_FOUND)
                .map(|(n, _)| *n)
                .collect();
            if !not_found.is_empty() {
                for n in &not_found {
                    let hint = match wire::lookup(n) {
                        Some(info) => format!(
                            " (known from CB3 {:?} / e-Series {:?}; controller is {})",
                            info.availability.cb3, info.availability.eseries, self.controller
                        ),
                        None => " (not a known RTDE variable)".to_owned(),
                    };
                    tracing::warn!(
                        "RTDE output `{n}` dropped: controller answered NOT_FOUND{hint}"
                    );
                    dropped.push((*n).to_owned());
                }
                want.retain(|n| !not_found.contains(n));
                if want.is_empty() {
                    return Err(RtdeError::NoOutputs { dropped });
                }
                continue;
            }
            let mut tys = Vec::with_capacity(parsed.len());
            for (n, t) in want.iter().zip(&parsed) {
                let ty = FieldType::from_name(t).ok_or_else(|| RtdeError::SetupRejected {
                    what: "outputs",
                    reason: format!("unknown type `{t}` for `{n}`"),
                })?;
                tys.push(ty);
            }
            if id == Some(wire::INVALID_RECIPE_ID) {
                return Err(RtdeError::SetupRejected {
                    what: "outputs",
                    reason: "recipe id 0".to_owned(),
                });
            }
            return Ok(Recipe {
                id,
                names: want.iter().map(|s| (*s).to_owned()).collect(),
                types: tys,
                dropped,
            });
        }
        Err(RtdeError::SetupRejected {
            what: "outputs",
            reason: "NOT_FOUND again after dropping names".to_owned(),
        })
    }

    /// Sets up an input recipe. Every name must be accepted: `IN_USE` (another client owns it) and `NOT_FOUND` are
    /// errors, since a missing input would silently leave a command unsent.
    ///
    /// # Errors
    /// [`RtdeError::InputsInUse`], [`RtdeError::InputsNotFound`], [`RtdeError::SetupRejected`], IO/wire errors.
    pub fn setup_inputs(&mut self, names: &[&str]) -> Result<Recipe, RtdeError> {
        let list = names.join(",");
        self.send_msg(
            &ClientMessage::SetupInputs { variables: &list },
            "setting up inputs",
        )?;
        let Reply::Setup { id, types } =
            self.wait_reply(PackageType::SetupInputs, "setup inputs reply")?
        else {
            return Err(RtdeError::SetupRejected {
                what: "inputs",
                reason: "unexpected reply".to_owned(),
            });
        };
        let parsed: Vec<&str> = wire::split_list(&types).collect();
        if parsed.len() != names.len() {
            return Err(RtdeError::SetupRejected {
                what: "inputs",
                reason: format!(
                    "{} types for {} names: `{types}`",
                    parsed.len(),
                    names.len()
                ),
            });
        }
        let pick = |marker: &str| -> Vec<String> {
            names
                .iter()
                .zip(&parsed)
                .filter(|(_, t)| **t == marker)
                .map(|(n, _)| (*n).to_owned())
                .collect()
        };
        let in_use = pick(IN_USE);
        if !in_use.is_empty() {
            return Err(RtdeError::InputsInUse { names: in_use });
        }
        let not_found = pick(NOT_FOUND);
        if !not_found.is_empty() {
            return Err(RtdeError::InputsNotFound {
                names: not_found,
                controller: self.controller,
            });
        }
        let mut tys = Vec::with_capacity(parsed.len());
        for (n, t) in names.iter().zip(&parsed) {
            tys.push(
                FieldType::from_name(t).ok_or_else(|| RtdeError::SetupRejected {
                    what: "inputs",
                    reason: format!("unknown type `{t}` for `{n}`"),
                })?,
            );
        }
        if id == Some(wire::INVALID_RECIPE_ID) || id.is_none() {
            return Err(RtdeError::SetupRejected {
                what: "inputs",
                reason: "recipe id 0".to_owned(),
            });
        }
        Ok(Recipe {
            id,
            names: names.iter().map(|s| (*s).to_owned()).collect(),
            types: tys,
            dropped: Vec::new(),
        })
    }

    /// Starts streaming.
    ///
    /// # Errors
    /// [`RtdeError::StartRefused`], IO/wire errors.
    pub fn start(&mut self) -> Result<(), RtdeError> {
        self.send_msg(&ClientMessage::Start, "starting")?;
        match self.wait_reply(PackageType::Start, "start reply")? {
            Reply::Accepted(true) => Ok(()),
            _ => Err(RtdeError::StartRefused),
        }
    }

    /// Pauses streaming. Data packages already in flight are discarded.
    ///
    /// # Errors
    /// [`RtdeError::PauseRefused`], IO/wire errors.
    pub fn pause(&mut self) -> Result<(), RtdeError> {
        self.send_msg(&ClientMessage::Pause, "pausing")?;
        match self.wait_reply(PackageType::Pause, "pause reply")? {
            Reply::Accepted(true) => Ok(()),
            _ => Err(RtdeError::PauseRefused),
        }
    }

    /// Blocks (at most the configured io timeout) until a data package arrives, and calls `f` with its recipe id
    /// and field bytes. Text messages are logged; setup/start/pause replies are ignored. Does not allocate.
    ///
    /// # Errors
    /// [`RtdeError::Timeout`], [`RtdeError::Disconnected`], wire errors.
    pub fn recv_data<R>(
        &mut self,
        mut f: impl FnMut(Option<u8>, &[u8]) -> Result<R, RtdeError>,
    ) -> Result<R, RtdeError> {
        let deadline = Instant::now() + self.config.io_timeout;
        loop {
            if let Some(r) = self.next_buffered_data(&mut f)? {
                return Ok(r);
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(RtdeError::Timeout {
                    during: "waiting for a data package",
                });
            }
            self.fill(deadline - now, "receiving data")?;
        }
    }

    /// Like [`recv_data`](Self::recv_data) but drains everything already received and hands `f` only the newest
    /// data package; returns `Ok(None)` at once if none is there (never blocks). `skipped` counts the older data
    /// packages passed over.
    ///
    /// # Errors
    /// [`RtdeError::Disconnected`], wire errors.
    pub fn poll_latest_data<R>(
        &mut self,
        skipped: &mut u64,
        mut f: impl FnMut(Option<u8>, &[u8]) -> Result<R, RtdeError>,
    ) -> Result<Option<R>, RtdeError> {
        let mut more = self.fill_nonblocking("receiving data")?;
        self.text.flush();
        let mut latest: Option<R> = None;
        loop {
            match self.next_buffered_data(&mut f)? {
                Some(r) => {
                    if latest.is_some() {
                        *skipped += 1;
                    }
                    latest = Some(r);
                }
                // The decoder's buffer was full: read on until the socket is empty.
                None if more => more = self.fill_nonblocking("receiving data")?,
                None => return Ok(latest),
            }
        }
    }

    fn next_buffered_data<R>(
        &mut self,
        f: &mut impl FnMut(Option<u8>, &[u8]) -> Result<R, RtdeError>,
    ) -> Result<Option<R>, RtdeError> {
        loop {
            let Some(pkg) = (match self.decoder.next_package() {
                Ok(p) => p,
                Err(wire::WireError::UnknownType { ptype }) => {
                    tracing::warn!("RTDE: skipped a package of unknown type {ptype}");
                    continue;
                }
                Err(e) => return Err(e.into()),
            }) else {
                return Ok(None);
            };
            match ServerMessage::decode(pkg, self.version)? {
                ServerMessage::DataPackage { recipe_id, payload } => {
                    return f(recipe_id, payload).map(Some);
                }
                ServerMessage::TextMessage(t) => self.text.message(&t, Instant::now()),
                _ => {}
            }
        }
    }

    /// Non-blocking: reads and handles whatever the controller sent on a connection that is only written to (the
    /// control connection): text messages are logged (rate-limited), anything else is discarded. Keeps the
    /// socket's receive buffer from filling up. Does not allocate.
    ///
    /// # Errors
    /// [`RtdeError::Disconnected`], wire errors.
    pub fn drain_incoming(&mut self) -> Result<(), RtdeError> {
        loop {
            let more = self.fill_nonblocking("draining")?;
            self.text.flush();
            loop {
                let pkg = match self.decoder.next_package() {
                    Ok(Some(p)) => p,
                    Ok(None) => break,
                    Err(wire::WireError::UnknownType { .. }) => continue,
                    Err(e) => return Err(e.into()),
                };
                if let Ok(ServerMessage::TextMessage(t)) = ServerMessage::decode(pkg, self.version)
                {
                    self.text.message(&t, Instant::now());
                }
            }
            if !more {
                return Ok(());
            }
        }
    }

    /// Controller text messages received but not logged (rate limit, see [`TextLog`]).
    pub fn text_messages_suppressed(&self) -> u64 {
        self.text.suppressed_total()
    }

    /// Drops buffered bytes (after a pause, or before reuse).
    pub fn clear_buffer(&mut self) {
        self.decoder.clear();
    }

    /// Shuts the socket down (both directions).
    pub fn close(&mut self) {
        let _ = self.stream.shutdown(std::net::Shutdown::Both);
    }

    /// The raw socket (e.g. for socket options such as priority).
    pub fn socket(&self) -> &TcpStream {
        &self.stream
    }
}
