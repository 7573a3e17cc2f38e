//! The demo's monitor loop: polls the [`Monitor`] every 20 ms, stops the run on what fails it (Ctrl-C, the truth
//! missing, a protective stop, a planner's false goal claim, a process dying, a servo fault, out of time), injects
//! the test faults, drives the offline plan, prints the status line, and ends when the scenario is done.

use std::io::Write;
use std::time::{Duration, Instant};

use shm_types::clock::monotonic_ns;
use shm_types::ipc::{Node, Publisher};
use shm_types::signals::StopFlag;
use shm_types::{ServoState, VelocitySegment};
use sim_backend::world::Scene;

use super::Args;
use super::monitor::Monitor;
use super::offline::OfflineState;
use super::scenario::Scenario;
use super::stack::Stack;

/// How the loop ended, and what the summary needs of it (seconds since the loop's start).
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Outcome {
    /// Why the run failed, as the loop saw it (the verdict adds the truth's findings).
    pub failure: Option<String>,
    /// A goal the planner claimed that the true arm did not reach.
    pub false_claim: Option<String>,
    /// Seconds the loop ran.
    pub elapsed_s: f64,
    /// When the fault injection killed urcem-planner.
    pub planner_killed_at: Option<f64>,
    /// When it started urcem-planner again.
    pub planner_restarted_at: Option<f64>,
    /// When the servo first followed a segment (goal times count from it).
    pub motion_started_at: Option<f64>,
}

/// The test faults of `urcem demo` (`--kill-planner-at`, `--restart-planner-at`, `--kill-mocap-at`) as they happen.
#[derive(Debug, Default)]
struct Faults {
    planner_killed: bool,
    planner_restarted: bool,
    mocap_killed: bool,
}

impl Faults {
    /// The processes stopped on purpose (their exit is no failure).
    fn killed(&self) -> Vec<&'static str> {
        let mut k = Vec::new();
        if self.planner_killed && !self.planner_restarted {
            k.push("urcem-planner");
        }
        if self.mocap_killed {
            k.push("urcem-mocap");
        }
        k
    }

    /// Injects what is due at `t` (s since the start).
    fn step(
        &mut self,
        args: &Args,
        t: f64,
        stack: &mut Stack,
        out: &mut Outcome,
    ) -> anyhow::Result<()> {
        if let Some(k) = args.kill_planner_at
            && t >= k
            && !self.planner_killed
        {
            tracing::warn!(t, "fault injection: SIGKILL urcem-planner");
            stack.kill("urcem-planner");
            self.planner_killed = true;
            out.planner_killed_at = Some(t);
        }
        if let Some(r) = args.restart_planner_at
            && t >= r
            && self.planner_killed
            && !self.planner_restarted
        {
            tracing::warn!(t, "fault injection: restarting urcem-planner");
            stack.restart_planner()?;
            self.planner_restarted = true;
            out.planner_restarted_at = Some(t);
        }
        if let Some(k) = args.kill_mocap_at
            && t >= k
            && !self.mocap_killed
        {
            tracing::warn!(t, "fault injection: SIGKILL urcem-mocap");
            stack.kill("urcem-mocap");
            self.mocap_killed = true;
        }
        Ok(())
    }
}

/// Watches the run until it is done or fails (see the module's text). `started` is the instant of the monitor's
/// `t0_ns`: the loop's times and the monitor's are the same clock.
#[allow(clippy::too_many_arguments)]
pub fn watch(
    args: &Args,
    scn: &Scenario,
    scene: &Scene,
    node: &Node,
    domain: &str,
    stack: &mut Stack,
    mon: &mut Monitor,
    term: &StopFlag,
    started: Instant,
) -> anyhow::Result<Outcome> {
    let n_goals = scn.n_goals();
    let mut offline_state = OfflineState::default();
    let mut seg_pub: Option<Publisher<VelocitySegment>> = if scn.offline() {
        Some(node.publisher::<VelocitySegment>()?)
    } else {
        None
    };
    let mut out = Outcome::default();
    let mut faults = Faults::default();
    let mut last_line = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(20));
        mon.poll()?;
        let t = started.elapsed().as_secs_f64();
        if out.motion_started_at.is_none()
            && mon
                .last_js
                .is_some_and(|js| js.servo_state == ServoState::Following as u32)
        {
            out.motion_started_at = Some(t);
        }
        if term.is_set() {
            out.failure = Some("interrupted".into());
            break;
        }
        // No truth, no verdict: the run stops rather than fall back on the planner's view of itself.
        if let Some(m) = mon.truth.missing(monotonic_ns(), t, domain) {
            out.failure = Some(m);
            break;
        }
        // A goal the planner claims and the true arm did not reach fails the run.
        if let Some(c) = mon
            .goals
            .truth_time()
            .and_then(|now| mon.goals.false_claim(now))
        {
            out.false_claim = Some(c);
            break;
        }
        // Any protective stop fails the run (the verdict names its cause from the truth).
        if mon.truth.protective_stops > 0 {
            break;
        }
        if let Some(f) = stack.exited_early(&faults.killed()) {
            out.failure = Some(f);
        }
        // A latched servo fault stops the arm until an operator acknowledges: the run is over, and says why.
        if let Some(st) = mon.last_servo
            && let Some(f) =
                shm_types::Fault::from_u32(st.fault).filter(|f| *f != shm_types::Fault::None)
        {
            out.failure = Some(format!(
                "urcem-servo faulted: {} (the arm is stopped; `urcem ack --domain {domain}` resumes it once \
                 the cause is gone: {})",
                crate::operator::fault_text(f, st.fault_detail),
                f.remedy()
            ));
        }
        if out.failure.is_some() {
            break;
        }
        faults.step(args, t, stack, &mut out)?;
        if let Some(pubr) = seg_pub.as_mut() {
            offline_state.step(scene, mon, pubr, args.seed, stack.servo_period_ns)?;
            if let Some(e) = &offline_state.error {
                out.failure = Some(e.clone());
                break;
            }
        }
        if !args.headless && last_line.elapsed() > Duration::from_millis(250) {
            status_line(mon, t, n_goals);
            last_line = Instant::now();
        }
        let done = if scn.offline() {
            offline_state.reached(scene, mon)
        } else {
            scn.rules.done(&mon.goals.reached)
        };
        if done {
            if scn.offline() {
                mon.goals.offline_reached(t);
            }
            break;
        }
        if t > scn.duration_s {
            if scn.timeout_fails() {
                out.failure = Some(format!("not done within {:.0} s", scn.duration_s));
            }
            break;
        }
    }
    if !args.headless {
        eprintln!();
    }
    out.elapsed_s = started.elapsed().as_secs_f64();
    Ok(out)
}

fn status_line(m: &Monitor, t: f64, n_goals: usize) {
    let servo = m
        .last_js
        .and_then(|js| ServoState::from_u32(js.servo_state))
        .map_or("-".to_string(), |s| format!("{s:?}"));
    let (pe, re, tick) = m.last_planner.map_or((f64::NAN, f64::NAN, f64::NAN), |p| {
        (p.pos_err_m, p.rot_err_rad, p.tick_ns as f64 * 1e-6)
    });
    let clr = m.truth.clearance_series.last().map_or(f64::NAN, |s| s.1);
    eprint!(
        "\r t {t:6.1} s | goals {}/{n_goals} | pos err {pe:6.3} m rot err {re:5.2} rad | mesh clearance {clr:6.3} m | \
         servo {servo:<9} | planner tick {tick:5.2} ms   ",
        m.goals.reached.len().min(n_goals),
    );
    let _ = std::io::stderr().flush();
}
