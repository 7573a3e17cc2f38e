//! `urcem task grip`: drive the gripper over the Robotiq URCap's socket (TCP 63352 on the robot; urcem-sim emulates
//! a Hand-E there), with `drivers::robotiq`'s client: activate it if it is not, move the fingers (open, close, or a
//! position), and with `--wait` follow the motion to its end.
//!
//! Exit codes as the other task commands: 0 the request was taken (without `--wait`), or the motion ended as asked
//! (`close`: an object gripped; `open` and `--pos`: at the position); 1 it ended otherwise (`close` on nothing,
//! stopped by an object, still moving at the deadline); 3 the gripper refused it (`?` to a SET, a fault); 2 an error
//! (no gripper answering, bad arguments).

use std::net::{SocketAddr, ToSocketAddrs};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use drivers::robotiq::protocol::{Obj, PORT};
use drivers::robotiq::{GripEnd, RobotiqClient, RobotiqError};

use crate::task::{EXIT_NOT_REACHED, EXIT_REJECTED};

/// The Hand-E's stroke (m), for the opening printed next to the position register.
const HANDE_STROKE_M: f64 = 0.050;

/// What the fingers should do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Action {
    /// Fully open (position 0).
    Open,
    /// Close (position 255) until the fingers meet an object.
    Close,
}

/// `urcem task grip`.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("target").required(true).args(["action", "pos"])))]
pub struct GripArgs {
    /// `open` or `close`.
    pub action: Option<Action>,
    /// A position instead: 0 (open) .. 255 (closed).
    #[arg(long, value_parser = clap::value_parser!(u8))]
    pub pos: Option<u8>,
    /// Finger speed as a fraction of the gripper's range, [0, 1] (Hand-E: 20..150 mm/s).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Grip force as a fraction of the gripper's range, [0, 1] (Hand-E: 20..185 N).
    #[arg(long, default_value_t = 0.5)]
    pub force: f64,
    /// The gripper socket, HOST:PORT (the robot's address and the URCap's port; `urcem up --sim`: its --bind).
    #[arg(long, default_value = "127.0.0.1:63352")]
    pub gripper: String,
    /// Wait until the motion ends; exit 0 only when it ended as asked.
    #[arg(long)]
    pub wait: bool,
    /// How long `--wait` (and an activation) may take, s.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// Print the outcome as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

fn fraction(name: &str, x: f64) -> anyhow::Result<u8> {
    if !(0.0..=1.0).contains(&x) {
        bail!("--{name} {x}: must be a fraction in [0, 1]");
    }
    Ok((x * 255.0).round() as u8)
}

fn resolve(s: &str) -> anyhow::Result<SocketAddr> {
    let with_port = if s.contains(':') {
        s.to_string()
    } else {
        format!("{s}:{PORT}")
    };
    with_port
        .to_socket_addrs()
        .with_context(|| format!("--gripper {s}: expected HOST:PORT"))?
        .next()
        .with_context(|| format!("--gripper {s}: the name has no address"))
}

/// `urcem task grip`.
pub fn run(a: GripArgs) -> anyhow::Result<u8> {
    let (what, pos) = match (a.action, a.pos) {
        (Some(Action::Open), None) => ("open", 0u8),
        (Some(Action::Close), None) => ("close", 255u8),
        (None, Some(p)) => ("pos", p),
        _ => bail!("give either open, close or --pos N"),
    };
    let speed = fraction("speed", a.speed)?;
    let force = fraction("force", a.force)?;
    if !(a.timeout > 0.0 && a.timeout.is_finite()) {
        bail!("--timeout {}: must be > 0", a.timeout);
    }
    let timeout = Duration::from_secs_f64(a.timeout);
    let addr = resolve(&a.gripper)?;
    let t0 = Instant::now();
    let mut g = RobotiqClient::connect(addr, Duration::from_secs(2))?;
    let refused = |e: &RobotiqError| {
        matches!(
            e,
            RobotiqError::NotAcked { .. }
                | RobotiqError::Fault { .. }
                | RobotiqError::NotActive { .. }
        )
    };
    let started = (|| -> Result<(), RobotiqError> {
        if g.get(drivers::robotiq::protocol::Var::Sta)?
            != drivers::robotiq::protocol::status::ACTIVE
        {
            if !a.json {
                eprintln!("activating the gripper at {addr} (its fingers move)");
            }
            g.activate(timeout)?;
        }
        g.move_to(pos, speed, force)
    })();
    match started {
        Ok(()) => {}
        Err(e) if refused(&e) => {
            report(
                &a,
                what,
                addr,
                pos,
                "rejected",
                None,
                t0,
                Some(&e.to_string()),
            );
            return Ok(EXIT_REJECTED);
        }
        Err(e) => return Err(e.into()),
    }
    if !a.wait {
        report(&a, what, addr, pos, "started", None, t0, None);
        return Ok(0);
    }
    match g.wait_motion(timeout) {
        Ok(end) => {
            let verdict = GripEnd::of(what == "close", &end);
            report(
                &a,
                what,
                addr,
                pos,
                verdict.name(),
                Some((end.pos, end.obj)),
                t0,
                None,
            );
            Ok(if verdict.ok() { 0 } else { EXIT_NOT_REACHED })
        }
        Err(e @ RobotiqError::Deadline { .. }) => {
            report(
                &a,
                what,
                addr,
                pos,
                "timeout",
                None,
                t0,
                Some(&e.to_string()),
            );
            Ok(EXIT_NOT_REACHED)
        }
        Err(e) if refused(&e) => {
            report(
                &a,
                what,
                addr,
                pos,
                "failed",
                None,
                t0,
                Some(&e.to_string()),
            );
            Ok(EXIT_NOT_REACHED)
        }
        Err(e) => Err(e.into()),
    }
}

#[allow(clippy::too_many_arguments)]
fn report(
    a: &GripArgs,
    what: &str,
    addr: SocketAddr,
    requested: u8,
    state: &str,
    end: Option<(u8, Obj)>,
    t0: Instant,
    detail: Option<&str>,
) {
    let opening_mm = |p: u8| HANDE_STROKE_M * (1.0 - p as f64 / 255.0) * 1e3;
    if a.json {
        let v = serde_json::json!({
            "action": what,
            "gripper": addr.to_string(),
            "requested_pos": requested,
            "state": state,
            "pos": end.map(|e| e.0),
            "obj": end.map(|e| e.1 as u8),
            "object": end.map(|e| e.1.name()),
            "opening_mm": end.map(|e| opening_mm(e.0)),
            "detail": detail,
            "wall_s": t0.elapsed().as_secs_f64(),
        });
        println!("{v}");
    } else {
        let mut line = format!("grip {what} (position {requested}) {state}");
        if let Some((p, o)) = end {
            line += &format!(
                ": position {p} ({:.1} mm open on a Hand-E), {}",
                opening_mm(p),
                o.name()
            );
        }
        line += &format!(", {:.2} s", t0.elapsed().as_secs_f64());
        if let Some(d) = detail {
            line += &format!(": {d}");
        }
        println!("{line}");
    }
}
