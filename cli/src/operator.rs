//! `urcem ack` and `urcem stop`: an operator's commands to urcem-servo, over iceoryx2 (`urcem/operator`).
//!
//! After a fault (link loss, implausible or non-finite robot state, protective stop, robot or program restart, the
//! control program's watchdog) the servo keeps the arm stopped until an operator acknowledges. `urcem ack` sends the
//! acknowledgement and waits (with a deadline) for the servo's answer in its `ServoStatus`: resumed, still waiting
//! (for a protective-stop unlock it does itself over the dashboard once the controller allows it), or refused and
//! why, with what to do about it. `urcem stop` stops the arm the same way a fault does (resume with `urcem ack`).

use std::time::Duration;

use anyhow::bail;
use drivers::rtde::client::StateField;
use planner::client::{self, Client};
use shm_types::clock::monotonic_ns;
use shm_types::ipc::Domain;
use shm_types::{Fault, FaultText, OperatorKind, OperatorResult, ServoState, ServoStatus};

/// Arguments of `urcem ack` / `urcem stop`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// iceoryx2 domain of the servo (its `[ipc] domain`).
    #[arg(long, default_value = Domain::DEFAULT)]
    pub domain: String,
    /// Give up waiting for the servo's answer after this many seconds.
    #[arg(long, default_value_t = 20.0)]
    pub timeout: f64,
    /// Print the outcome as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// A fault and its detail for people; a missing robot output is named.
pub fn fault_text(fault: Fault, detail: i32) -> String {
    match (fault, usize::try_from(detail)) {
        (Fault::MissingRobotOutput, Ok(i)) if i < StateField::ALL.len() => {
            format!("{} (`{}`)", fault.name(), StateField::ALL[i].name_for(None))
        }
        _ => FaultText(fault, detail).to_string(),
    }
}

fn state_name(s: &ServoStatus) -> String {
    ServoState::from_u32(s.state).map_or_else(|| format!("state {}", s.state), |s| format!("{s:?}"))
}

/// One line on where the servo stands.
pub fn describe(s: &ServoStatus) -> String {
    let mut line = format!("servo {}", state_name(s));
    let fault = Fault::from_u32(s.fault).unwrap_or(Fault::None);
    if fault != Fault::None {
        let ago = monotonic_ns().saturating_sub(s.fault_since_ns) as f64 * 1e-9;
        line += &format!(
            ", fault: {} ({ago:.1} s ago)",
            fault_text(fault, s.fault_detail)
        );
    }
    let blocking = Fault::from_u32(s.blocking).unwrap_or(Fault::None);
    if blocking != Fault::None {
        line += &format!(", now: {}", fault_text(blocking, s.blocking_detail));
    }
    line
}

/// `urcem ack`.
pub fn run_ack(a: Args) -> anyhow::Result<u8> {
    run(a, OperatorKind::Ack)
}

/// `urcem stop`.
pub fn run_stop(a: Args) -> anyhow::Result<u8> {
    run(a, OperatorKind::Stop)
}

fn run(a: Args, kind: OperatorKind) -> anyhow::Result<u8> {
    if !(a.timeout.is_finite() && a.timeout > 0.0 && a.timeout <= 3600.0) {
        bail!("--timeout {}: allowed 0 < s ≤ 3600", a.timeout);
    }
    let mut cl = Client::connect(&a.domain, "urcem-operator")?;
    let before = cl.servo_status(&mut client::sleep)?;
    if !a.json {
        eprintln!("{}", describe(&before));
    }
    let json = a.json;
    let answer = cl.operator(
        kind,
        Duration::from_secs_f64(a.timeout),
        &mut |waits| {
            if !json {
                eprintln!("waiting: {} ...", waiting_text(waits));
            }
        },
        &mut client::sleep,
    )?;
    let (result, last, token) = (answer.result, answer.last, answer.token);
    let detail = Fault::from_u32(last.operator_detail).unwrap_or(Fault::None);
    let (code, text) = match result {
        Some(OperatorResult::Accepted) => (
            0,
            "acknowledged: the servo is Ready and follows fresh plans".to_string(),
        ),
        Some(OperatorResult::Stopped) => (
            0,
            "stopped: the servo brakes the arm and holds it until `urcem ack`".to_string(),
        ),
        Some(OperatorResult::NothingToAck) => (
            0,
            format!("nothing to acknowledge: {}", describe(&last)),
        ),
        Some(OperatorResult::Refused) => (
            1,
            format!(
                "refused: {}: {}",
                fault_text(detail, last.blocking_detail),
                detail.remedy()
            ),
        ),
        Some(OperatorResult::Expired) => (
            1,
            "the servo received the command too late (older than its operator_command_max_age_ms); try again"
                .to_string(),
        ),
        _ => (
            1,
            format!(
                "no answer from the servo within {} s; {}",
                a.timeout,
                describe(&last)
            ),
        ),
    };
    if a.json {
        let v = serde_json::json!({
            "command": match kind { OperatorKind::Ack => "ack", OperatorKind::Stop => "stop" },
            "token": token,
            "result": result.map(|r| format!("{r:?}")),
            "detail": detail.name(),
            "state": state_name(&last),
            "fault": Fault::from_u32(last.fault).unwrap_or(Fault::None).name(),
            "message": text,
        });
        println!("{v}");
    } else if code == 0 {
        println!("{text}");
    } else {
        eprintln!("{text}");
    }
    Ok(code)
}

fn waiting_text(f: Fault) -> &'static str {
    match f {
        Fault::ProtectiveStop => {
            "robot in protective stop: the servo unlocks it over the dashboard once the controller allows it"
        }
        Fault::ProgramNotRunning => "the servo restarts its control program",
        Fault::ControllerRestarted | Fault::ProgramRestarted => {
            "the robot restarted; waiting for fresh data"
        }
        _ => "the servo works on it",
    }
}
