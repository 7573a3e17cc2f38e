//! Robot-side fault injection, for tests only: a frozen `actual_q` while the timestamps advance, NaN in the state,
//! a controller restart (its clock starts again, the program stops), a dropped RTDE link, a flood of RTDE text
//! messages.
//!
//! Nothing here is on the paths a real robot's protocols use: the faults are driven over a control socket of their
//! own (`urcem-sim --fault-port PORT`, off by default, loopback only) with a line protocol:
//!
//! | line | effect | reply |
//! |---|---|---|
//! | `freeze_q SECONDS` | RTDE reports the `actual_q` of now for SECONDS of controller time; everything else, the arm included, goes on | `ok ...` |
//! | `nan_q SECONDS` | RTDE reports `actual_q[1]` as NaN for SECONDS | `ok ...` |
//! | `restart` | the controller's `timestamp` starts again near 0 and the running program stops (as after a controller restart) | `ok ...` |
//! | `drop_rtde SECONDS` | every RTDE connection is closed; new ones are closed at once for SECONDS (wall clock) | `ok N connection(s) dropped ...` |
//! | `flood_text COUNT` | COUNT text messages (`M`, level warning, protocol v2 encoding) are sent to every RTDE connection | `ok ...` |
//! | `protective_stop` | the arm protective-stops (as on a collision) and the program pauses; unlock on the dashboard | `ok ...` |
//! | `hide_output NAME` | RTDE answers `NOT_FOUND` for output NAME in recipes set up from now on (a controller that lacks it) | `ok ...` |
//! | `clear` | ends freeze, NaN, the RTDE block and hidden outputs | `ok` |
//! | `status` | what is in effect | `ok ...` |
//! | `truth` | the simulated arm's own state, one JSON object: controller time `t_ns`, true `q`/`qd` (rad, rad/s, no encoder noise, no injected fault), `robot_mode`, `safety_mode`, `last_stop` (cause of the last protective stop, or null), `program` (the running program, or null) | `ok {...}` |
//!
//! Any other line gets `error: ...`. The faults in effect are a [`Faults`] (`fault_state.rs`), which changes a cycle's
//! snapshot before the RTDE writers see it; the simulated arm itself never sees a fault (the truth stays the truth).

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::Arc;
use std::time::Duration;

use tracing::warn;

pub use super::fault_state::Faults;
use super::sim::Shared;

/// Longest command line (bytes).
pub(crate) const MAX_LINE: usize = 256;
/// Most text messages one `flood_text` sends.
pub(crate) const MAX_FLOOD: u64 = 10_000_000;

/// Executes one command line; returns the reply line.
pub(crate) fn handle_line(shared: &Shared, line: &str) -> String {
    let mut it = line.split_whitespace();
    let cmd = it.next().unwrap_or("");
    let arg = it.next();
    let secs = |what: &str| -> Result<f64, String> {
        let v: f64 = arg
            .ok_or_else(|| format!("error: {what} needs SECONDS"))?
            .parse()
            .map_err(|_| format!("error: {what}: SECONDS must be a number"))?;
        if v.is_finite() && (0.0..=3600.0).contains(&v) {
            Ok(v)
        } else {
            Err(format!("error: {what}: SECONDS must be within 0..=3600"))
        }
    };
    let f = shared.faults();
    let r = match cmd {
        "freeze_q" => secs("freeze_q").map(|s| {
            f.freeze_q(s);
            format!("ok actual_q frozen for {s} s of controller time")
        }),
        "nan_q" => secs("nan_q").map(|s| {
            f.nan_q(s);
            format!("ok actual_q[1] is NaN for {s} s of controller time")
        }),
        "restart" => {
            shared
                .ctrl()
                .stop_program("controller restarted (fault injection)");
            f.restart();
            Ok("ok controller restarted: timestamp starts again, program stopped".into())
        }
        "drop_rtde" => secs("drop_rtde").map(|s| {
            let n = f.drop_rtde(s);
            format!("ok {n} RTDE connection(s) dropped; new ones refused for {s} s")
        }),
        "flood_text" => arg
            .and_then(|a| a.parse::<u64>().ok())
            .filter(|n| (1..=MAX_FLOOD).contains(n))
            .map(|n| {
                let c = f.flood_text(n);
                format!("ok flooding {n} text messages to {c} RTDE connection(s)")
            })
            .ok_or_else(|| format!("error: flood_text needs COUNT in 1..={MAX_FLOOD}")),
        "protective_stop" => {
            let mut c = shared.ctrl();
            let cause = super::arm::StopCause::Collision {
                pair: "fault injection".into(),
                distance: 0.0,
            };
            if c.arm_mut().protective_stop(cause) {
                c.pause_program();
                Ok("ok protective stop".into())
            } else {
                Err("error: already in protective stop".into())
            }
        }
        "hide_output" => match arg {
            Some(name)
                if name.len() <= 64
                    && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') =>
            {
                f.hide_output(name)
                    .map(|()| format!("ok RTDE output {name} answers NOT_FOUND in new recipes"))
            }
            _ => Err("error: hide_output needs an output NAME (letters, digits, _)".into()),
        },
        "clear" => {
            f.clear();
            Ok("ok".into())
        }
        "status" => Ok(f.status()),
        "truth" => Ok(truth(shared)),
        _ => Err(format!(
            "error: unknown command {cmd:?} (freeze_q S, nan_q S, restart, drop_rtde S, flood_text N, \
             protective_stop, hide_output NAME, clear, status, truth)"
        )),
    };
    let reply = r.unwrap_or_else(|e| e);
    if reply.starts_with("ok") && cmd != "status" && cmd != "truth" {
        warn!(command = line.trim(), "fault injection");
    }
    reply
}

/// The `truth` reply: the simulated arm's own state (what no fault injection touches).
fn truth(shared: &Shared) -> String {
    let c = shared.ctrl();
    let arm = c.arm();
    let json = serde_json::json!({
        "t_ns": arm.now_ns(),
        "q": arm.q_true(),
        "qd": arm.qd_true(),
        "robot_mode": arm.robot_mode(),
        "safety_mode": arm.safety_mode(),
        "last_stop": arm.last_stop().map(|s| s.to_string()),
        "program": c.program_name(),
    });
    format!("ok {json}")
}

/// Serves the fault control socket until shutdown.
pub fn serve(listener: TcpListener, shared: Arc<Shared>) {
    let _ = listener.set_nonblocking(true);
    while !shared.is_shutdown() {
        match listener.accept() {
            Ok((stream, _)) => {
                let shared = shared.clone();
                let _ = std::thread::Builder::new()
                    .name("fault-conn".into())
                    .spawn(move || {
                        let _ = connection(stream, &shared);
                    });
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    }
}

fn connection(stream: TcpStream, shared: &Shared) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(Duration::from_millis(200)))?;
    let mut out = stream.try_clone()?;
    let mut r = BufReader::new(stream);
    let mut line = Vec::new();
    while !shared.is_shutdown() {
        match r.read_until(b'\n', &mut line) {
            Ok(0) => return Ok(()),
            Ok(_) if line.ends_with(b"\n") => {
                let text = String::from_utf8_lossy(&line).into_owned();
                line.clear();
                let reply = handle_line(shared, &text);
                out.write_all(format!("{reply}\n").as_bytes())?;
            }
            Ok(_) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => return Err(e),
        }
        if line.len() > MAX_LINE {
            out.write_all(b"error: line too long\n")?;
            return Ok(());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::standin::controller::{Controller, ControllerConfig};

    fn shared() -> Arc<Shared> {
        Shared::new(Controller::new(ControllerConfig::default()))
    }

    #[test]
    fn freeze_holds_actual_q_for_the_given_controller_time_then_releases_it() {
        let sh = shared();
        sh.step(1);
        assert!(handle_line(&sh, "freeze_q 0.01").starts_with("ok"));
        let mut snap = sh.latest().as_ref().clone();
        let t0 = snap.time_ns;
        snap.actual_q[0] = 1.0;
        sh.faults().apply(&mut snap);
        let frozen = snap.actual_q;
        for k in 1..5 {
            let mut s = snap.clone();
            s.time_ns = t0 + k * 2_000_000;
            s.actual_q[0] = 1.0 + k as f64;
            sh.faults().apply(&mut s);
            assert_eq!(s.actual_q, frozen, "frozen at cycle {k}");
        }
        let mut s = snap.clone();
        s.time_ns = t0 + 10_000_000;
        s.actual_q[0] = 9.0;
        sh.faults().apply(&mut s);
        assert_eq!(s.actual_q[0], 9.0, "live again after 10 ms");
    }

    #[test]
    fn restart_makes_the_timestamp_start_again_and_nan_poisons_q() {
        let sh = shared();
        sh.step(100);
        assert!(handle_line(&sh, "restart").starts_with("ok"));
        assert!(handle_line(&sh, "nan_q 1").starts_with("ok"));
        let mut s = sh.latest().as_ref().clone();
        s.time_ns = 300_000_000;
        sh.faults().apply(&mut s);
        assert_eq!(s.time_ns, 2_000_000);
        assert!(s.actual_q[1].is_nan());
        let mut s2 = s.clone();
        s2.time_ns = 302_000_000;
        sh.faults().apply(&mut s2);
        assert_eq!(s2.time_ns, 4_000_000, "counts on from the restart");
    }

    #[test]
    fn bad_lines_get_an_error_naming_the_commands() {
        let sh = shared();
        for l in [
            "freeze_q",
            "freeze_q x",
            "freeze_q -1",
            "flood_text 0",
            "reboot",
            "",
        ] {
            let r = handle_line(&sh, l);
            assert!(r.starts_with("error:"), "{l:?}: {r}");
        }
        assert!(handle_line(&sh, "status").starts_with("ok"));
    }

    #[test]
    fn hide_output_hides_a_name_until_clear_and_refuses_bad_names() {
        let sh = shared();
        assert!(!sh.faults().hides_output("actual_q"));
        assert!(handle_line(&sh, "hide_output actual_q").starts_with("ok"));
        assert!(sh.faults().hides_output("actual_q"));
        assert!(!sh.faults().hides_output("actual_qd"));
        for l in ["hide_output", "hide_output a;b"] {
            assert!(handle_line(&sh, l).starts_with("error:"), "{l}");
        }
        assert!(handle_line(&sh, "clear").starts_with("ok"));
        assert!(!sh.faults().hides_output("actual_q"));
    }

    #[test]
    fn truth_reports_the_true_state_that_no_fault_touches() {
        let sh = shared();
        sh.step(1);
        let true_q = sh.ctrl().arm().q_true();
        handle_line(&sh, "nan_q 1");
        sh.step(2);
        let r = handle_line(&sh, "truth");
        let v: serde_json::Value = serde_json::from_str(r.strip_prefix("ok ").unwrap()).unwrap();
        let q: Vec<f64> = v["q"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(q.len(), 6);
        assert!(
            q.iter().all(|x| x.is_finite()),
            "NaN injection reached the truth: {r}"
        );
        assert!((q[1] - true_q[1]).abs() < 1e-6, "{r}");
        assert!(v["safety_mode"].as_i64().is_some() && v["qd"].as_array().unwrap().len() == 6);
    }
}
