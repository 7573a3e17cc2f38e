//! The script ports (TCP 30001 primary, 30002 secondary, 30003 real-time): URScript text.
//!
//! Programs are recognised by their content and run as emulations of what they do: urcem's control program (its
//! header, register protocol from `drivers::urscript`), ur_rtde's `rtde_control` script (`ur_rtde`) and the
//! UR Client Library's `external_control` (`external_control`, whose sockets to the PC [`serve`] opens).
//! Any other `def` program replaces the running one and stops at once, with the log line "program not supported by
//! urcem-sim: first line …" (the controller then shows that program STOPPED); a `sec` (secondary) program is
//! logged and leaves the running program alone. One-line `speedj(...)` / `stopj(a)` commands move the arm as on a
//! real controller, `stop program` stops the running program; other single lines are logged and ignored. The
//! robot-state stream a real controller sends on these ports is not simulated.

use std::io::Read;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::time::Duration;

use tracing::{info, warn};

use super::arm::{DOF, MotionCommand};
use super::controller::Controller;
use super::external_control::{self, ExternalControlEmu, ExternalControlParams};
use super::sim::Shared;
use super::ur_rtde::{self, RtdeControlEmu, RtdeControlParams};
use super::urcem_control::{self, ControlProgramParams, UrcemControl};

/// Longest script accepted (bytes); more closes the connection.
pub(crate) const MAX_SCRIPT: usize = 1 << 20;

/// What a piece of URScript did.
#[derive(Debug, Clone, PartialEq)]
pub enum ScriptOutcome {
    /// urcem's control program started.
    ControlProgramStarted(String),
    /// ur_rtde's control script started.
    UrRtdeStarted(String),
    /// The UR Client Library's external_control started: its sockets must be connected (program generation).
    ExternalControlStarted(u64, ExternalControlParams),
    /// A program the stand-in does not run: it was loaded and stopped (name, first line).
    Rejected(String, String),
    /// `stop program`: the running program was stopped.
    Stopped,
    /// A motion command was executed.
    Motion(MotionCommand),
    /// Not something the stand-in runs (logged).
    Ignored(String),
    /// The controller refused it (robot not ready, bad header, ...).
    Refused(String),
}

/// Parse a one-line motion command: `speedj([6 floats], a[, t])` or `stopj(a)`.
pub(crate) fn parse_motion(line: &str) -> Option<MotionCommand> {
    let l: String = line.chars().filter(|c| !c.is_whitespace()).collect();
    if let Some(args) = l.strip_prefix("speedj(").and_then(|r| r.strip_suffix(')')) {
        let args = args.strip_prefix('[')?;
        let (vec, rest) = args.split_once(']')?;
        let qd: Vec<f64> = vec
            .split(',')
            .map(|x| x.parse::<f64>())
            .collect::<Result<_, _>>()
            .ok()?;
        if qd.len() != DOF {
            return None;
        }
        let rest: Vec<f64> = rest
            .trim_start_matches(',')
            .split(',')
            .filter(|s| !s.is_empty())
            .map(|x| {
                x.trim_start_matches("a=")
                    .trim_start_matches("t=")
                    .parse::<f64>()
            })
            .collect::<Result<_, _>>()
            .ok()?;
        let a = *rest.first()?;
        let t = rest.get(1).copied().unwrap_or(0.0);
        if rest.len() > 2 || !a.is_finite() || !t.is_finite() || qd.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let mut q = [0.0; DOF];
        q.copy_from_slice(&qd);
        return Some(MotionCommand::SpeedJ { qd: q, a, t });
    }
    if let Some(arg) = l.strip_prefix("stopj(").and_then(|r| r.strip_suffix(')')) {
        let a = arg.trim_start_matches("a=").parse::<f64>().ok()?;
        return a.is_finite().then_some(MotionCommand::StopJ { a });
    }
    None
}

/// An uploaded program that urcem-sim runs, with what its text says.
#[derive(Debug, Clone, PartialEq)]
enum Recognised {
    UrRtde(RtdeControlParams),
    ExternalControl(ExternalControlParams),
    Urcem(ControlProgramParams),
}

/// A program's recogniser: `None` when the text is not that program, else its parameters or why they cannot be read.
type Recogniser = fn(&str, &str) -> Option<Result<Recognised, String>>;

/// The registry of the programs urcem-sim runs, tried in this order on every uploaded `def` program (ur_rtde's and
/// external_control's by their content, urcem's by its header line). A new emulated program is a file implementing
/// [`super::program::Program`] with a `recognise` function, and its line here and in [`Recognised::start`].
const PROGRAMS: [Recogniser; 3] = [
    |name, text| ur_rtde::recognise(name, text).map(|r| r.map(Recognised::UrRtde)),
    |name, text| {
        external_control::recognise(name, text).map(|r| r.map(Recognised::ExternalControl))
    },
    |name, text| urcem_control::recognise(name, text).map(|r| r.map(Recognised::Urcem)),
];

/// Which program of [`PROGRAMS`] the text of program `name` is (`None`: none of them).
fn recognise(name: &str, text: &str) -> Option<Result<Recognised, String>> {
    PROGRAMS.iter().find_map(|r| r(name, text))
}

impl Recognised {
    /// Start the program on the controller (replacing the running one), unless the controller refuses it.
    fn start(self, ctrl: &mut Controller, name: &str) -> ScriptOutcome {
        let refused =
            || ScriptOutcome::Refused(format!("program {name}: robot not RUNNING/NORMAL"));
        match self {
            Recognised::UrRtde(p) => ctrl
                .start_program(name, |io| RtdeControlEmu::start(p, io))
                .map_or_else(refused, |_| ScriptOutcome::UrRtdeStarted(name.to_string())),
            Recognised::ExternalControl(p) => {
                let params = p.clone();
                ctrl.start_program(name, |io| ExternalControlEmu::start(p, io))
                    .map_or_else(refused, |generation| {
                        ScriptOutcome::ExternalControlStarted(generation, params)
                    })
            }
            Recognised::Urcem(p) => ctrl
                .start_program(name, |io| UrcemControl::start(p, io))
                .map_or_else(refused, |_| {
                    ScriptOutcome::ControlProgramStarted(name.to_string())
                }),
        }
    }
}

/// Run one complete unit of URScript (a program or a single line) on the controller.
pub fn run_script(ctrl: &mut Controller, text: &str) -> ScriptOutcome {
    let first = text
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with('#'))
        .unwrap_or("");
    if first.starts_with("def ") || first.starts_with("sec ") {
        let name = first[4..]
            .split('(')
            .next()
            .unwrap_or("")
            .trim()
            .to_string();
        if first.starts_with("sec ") {
            // A secondary program runs beside the main program on a real controller; none is simulated.
            return ScriptOutcome::Ignored(format!(
                "secondary program not simulated by urcem-sim: first line {first:?}"
            ));
        }
        return match recognise(&name, text) {
            Some(Ok(program)) => program.start(ctrl, &name),
            Some(Err(e)) => ScriptOutcome::Refused(format!("program {name}: {e}")),
            None => {
                let line: String = first.chars().take(120).collect();
                ctrl.reject_program(&name, &line);
                ScriptOutcome::Rejected(name, line)
            }
        };
    }
    if first == "stop program" {
        ctrl.stop_program("stop program");
        return ScriptOutcome::Stopped;
    }
    match parse_motion(first) {
        Some(cmd) => {
            if ctrl.one_liner(cmd) {
                ScriptOutcome::Motion(cmd)
            } else {
                ScriptOutcome::Refused(format!("{first}: robot not RUNNING/NORMAL"))
            }
        }
        None => ScriptOutcome::Ignored(first.chars().take(120).collect()),
    }
}

/// Splits a byte stream of URScript into complete units: whole `def`/`sec` programs (by block depth) or single
/// lines outside any program.
#[derive(Debug, Default)]
pub(crate) struct ScriptSplitter {
    pending: String,
    program: String,
    depth: i32,
}

fn opens_block(line: &str) -> bool {
    let w = line
        .split(|c: char| c.is_whitespace() || c == '(' || c == ':')
        .next()
        .unwrap_or("");
    matches!(w, "def" | "sec" | "thread" | "while" | "if" | "for")
}

impl ScriptSplitter {
    /// Feed text; returns the complete units it finished.
    pub fn push(&mut self, text: &str) -> Vec<String> {
        self.pending.push_str(text);
        let mut out = Vec::new();
        while let Some(i) = self.pending.find('\n') {
            let line: String = self.pending.drain(..=i).collect();
            let t = line.trim();
            let code = t.split('#').next().unwrap_or("").trim();
            if self.depth == 0 {
                if code.is_empty() {
                    continue;
                }
                if opens_block(code) && (code.starts_with("def") || code.starts_with("sec")) {
                    self.program.clear();
                    self.program.push_str(&line);
                    self.depth = 1;
                } else {
                    out.push(t.to_string());
                }
                continue;
            }
            self.program.push_str(&line);
            if opens_block(code) {
                self.depth += 1;
            } else if code == "end" {
                self.depth -= 1;
                if self.depth == 0 {
                    out.push(std::mem::take(&mut self.program));
                }
            }
        }
        out
    }

    /// Bytes buffered in an unfinished unit.
    pub fn buffered(&self) -> usize {
        self.pending.len() + self.program.len()
    }
}

/// Accept URScript clients on `listener` until shutdown.
pub fn serve(listener: TcpListener, shared: Arc<Shared>, port_name: &'static str) {
    let _ = listener.set_nonblocking(true);
    let bind = listener
        .local_addr()
        .map(|a| a.ip())
        .unwrap_or(std::net::IpAddr::V4(std::net::Ipv4Addr::LOCALHOST));
    while !shared.is_shutdown() {
        match listener.accept() {
            Ok((stream, peer)) => {
                info!(%peer, port = port_name, "script client connected");
                let shared = shared.clone();
                let _ = std::thread::Builder::new()
                    .name("script-conn".into())
                    .spawn(move || match connection(stream, peer, &shared, bind) {
                        Ok(()) => info!(%peer, port = port_name, "script client disconnected"),
                        Err(e) => {
                            warn!(%peer, port = port_name, error = %e, "script connection closed")
                        }
                    });
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => {
                warn!(error = %e, "script accept failed");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
}

fn connection(
    mut stream: TcpStream,
    peer: SocketAddr,
    shared: &Arc<Shared>,
    bind: std::net::IpAddr,
) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(Duration::from_millis(200)))?;
    let mut split = ScriptSplitter::default();
    let mut buf = [0u8; 8192];
    loop {
        if shared.is_shutdown() {
            return Ok(());
        }
        let n = match stream.read(&mut buf) {
            Ok(0) => {
                // A client may send a last line without newline and close: run it.
                let units = split.push("\n");
                run_units(shared, peer, units, bind);
                return Ok(());
            }
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue;
            }
            Err(e) => return Err(e),
        };
        let units = split.push(&String::from_utf8_lossy(&buf[..n]));
        run_units(shared, peer, units, bind);
        if split.buffered() > MAX_SCRIPT {
            return Err(std::io::Error::other(format!(
                "script longer than {MAX_SCRIPT} bytes"
            )));
        }
    }
}

fn run_units(shared: &Arc<Shared>, peer: SocketAddr, units: Vec<String>, bind: std::net::IpAddr) {
    for unit in units {
        let outcome = run_script(&mut shared.ctrl(), &unit);
        match &outcome {
            ScriptOutcome::Ignored(what) => info!(%peer, %what, "URScript ignored (not simulated)"),
            ScriptOutcome::Refused(why) => warn!(%peer, %why, "URScript refused (runtime error)"),
            ScriptOutcome::Rejected(name, _) => {
                info!(%peer, program = %name, "program loaded and stopped (not supported)")
            }
            ScriptOutcome::ExternalControlStarted(generation, p) => {
                info!(%peer, program = %p.name, "URScript: external_control started");
                if let Err(e) =
                    external_control::spawn_link(shared.clone(), *generation, p.clone(), bind)
                {
                    warn!(error = %e, "cannot start the external_control link thread");
                }
            }
            other => info!(%peer, outcome = ?other, "URScript"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::standin::arm::{ArmConfig, runtime_state};
    use crate::standin::controller::ControllerConfig;
    use drivers::urscript;

    #[test]
    fn parses_motion_lines() {
        assert_eq!(
            parse_motion("speedj([0.1, 0, 0, 0, 0, -0.2], 1.5, 0.008)"),
            Some(MotionCommand::SpeedJ {
                qd: [0.1, 0.0, 0.0, 0.0, 0.0, -0.2],
                a: 1.5,
                t: 0.008
            })
        );
        assert_eq!(
            parse_motion("stopj(2.0)"),
            Some(MotionCommand::StopJ { a: 2.0 })
        );
        assert_eq!(parse_motion("speedj([0.1,0,0], 1.5)"), None);
        assert_eq!(parse_motion("movej([0,0,0,0,0,0])"), None);
        assert_eq!(parse_motion("speedj([nan,0,0,0,0,0], 1.5)"), None);
    }

    #[test]
    fn splits_programs_and_lines() {
        let mut s = ScriptSplitter::default();
        let mut units = s.push("stopj(1.0)\ndef prog():\n  while True:\n    if x:\n");
        assert_eq!(units, vec!["stopj(1.0)".to_string()]);
        units = s.push("      sync()\n    end\n  end\nend\nspeedj([0,0,0,0,0,0],1)\n");
        assert_eq!(units.len(), 2);
        assert!(units[0].starts_with("def prog():") && units[0].trim_end().ends_with("end"));
        assert_eq!(units[1], "speedj([0,0,0,0,0,0],1)");
    }

    #[test]
    fn urcem_program_is_recognised_and_runs() {
        let mut c = Controller::new(ControllerConfig {
            arm: ArmConfig {
                start_running: true,
                ..ArmConfig::ideal()
            },
            ..Default::default()
        });
        let program = urscript::ProgramConfig::default().render().unwrap();
        let mut s = ScriptSplitter::default();
        let units = s.push(&program);
        assert_eq!(units.len(), 1, "the whole program is one unit");
        assert_eq!(
            run_script(&mut c, &units[0]),
            ScriptOutcome::ControlProgramStarted("urcem_control".into())
        );
        assert_eq!(c.runtime_state(), runtime_state::PLAYING);
        assert!(matches!(
            run_script(&mut c, "def other():\n  sync()\nend\n"),
            ScriptOutcome::Rejected(..)
        ));
        assert_eq!(c.runtime_state(), runtime_state::STOPPED);
        assert_eq!(c.program_name(), Some("other"));
        assert!(matches!(
            run_script(&mut c, "textmsg(\"hi\")"),
            ScriptOutcome::Ignored(_)
        ));
    }
}
