//! What a fault case's recording tells: each scenario of `urcem bench faults` runs `urcem record` in its own
//! iceoryx2 domain (urcem-sim publishes its `WorldTruth` there), and afterwards the file is opened with the reader
//! `urcem report` uses ([`crate::ops::reader`], [`crate::report::analyze`]) and checked to tell the case's story
//! on its own: read to its end (finalised, not truncated), the arm moving before the injection (truth), the
//! servo's fault state and fault code in the recorded servo status, the stop in the recorded truth and joint
//! states, the arm still until the acknowledgement (or the planner's return), then the acknowledgement in the
//! recorded operator commands followed by Following and motion again.
//!
//! The checks are on the decoded frames ([`Frames`]), so they can be tested without a run.

use std::path::Path;

use serde::Serialize;
use shm_types::{
    DOF, Fault, Frame, JointState, OperatorCommand, OperatorKind, ServoState, ServoStatus,
    WorldTruth,
};

use crate::ops::codec::{self, from_bytes};
use crate::ops::reader::{self, Recording};

use super::{HOLD_TOL, PROTECTIVE_STOP, REST_SPEED};

/// The true joint-0 speed above which the arm counts as moving at the stand-in planner's speed, rad/s.
const AT_SPEED: f64 = 0.4;
/// The true joint-0 speed above which the arm counts as moving again, rad/s.
pub(super) const MOVING: f64 = 0.1;
/// A gap in the servo status longer than this is a dead servo, ns.
const STATUS_GAP_NS: u64 = 100_000_000;

/// What the servo's status must show after the injection.
#[derive(Debug, Clone, Copy)]
pub(super) enum ServoStory {
    /// It latched one of these faults (state Faulted or Stopped).
    Fault(&'static [Fault]),
    /// It stayed in Connect naming this blocking cause.
    Blocking(Fault),
    /// Its status stopped (killed), then a restarted servo latched "servo started".
    Restarted,
    /// No fault: it stopped following (the planner's last segment ran out) and stayed unfaulted.
    NoFault,
}

/// How the arm must get going again.
#[derive(Debug, Clone, Copy)]
pub(super) enum Resume {
    /// An operator's acknowledgement (recorded as an `OperatorCommand`), then Following.
    Ack,
    /// The planner continued at this time (CLOCK_MONOTONIC ns): Following again without an acknowledgement.
    Continue(u64),
}

/// What a scenario's recording must tell.
#[derive(Debug, Clone, Copy)]
pub(super) struct Expect {
    /// When the fault was injected (CLOCK_MONOTONIC ns, the frames' stamp clock).
    pub t_inj_ns: u64,
    /// The arm moved at speed before the injection.
    pub moving: bool,
    /// The servo's side of the story.
    pub servo: ServoStory,
    /// The truth shows a protective stop of the simulated controller after the injection.
    pub protective_stop: bool,
    /// How the run resumed.
    pub resume: Resume,
}

/// The recording's verdict, for the table and `--json`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RecordingCheck {
    /// The file.
    pub file: String,
    /// Finalised and read to its end (not truncated).
    pub readable: bool,
    /// Recorded frames: servo status, joint states, truth, operator commands.
    pub servo_status: usize,
    /// See `servo_status`.
    pub joint_states: usize,
    /// See `servo_status`.
    pub truth: usize,
    /// See `servo_status`.
    pub operator: usize,
    /// What the recording tells, in order (e.g. `moving 0.47 rad/s → Faulted: ... (code 5) +40 ms → ...`).
    pub story: String,
    /// From the injection to rest in the recorded truth, ms.
    pub stop_ms: Option<f64>,
    /// What the recording does not tell; empty when it tells the whole story.
    pub missing: Vec<String>,
    /// `missing` is empty.
    pub ok: bool,
}

impl RecordingCheck {
    /// `ok`, or `missing: ...` (the table's column).
    pub fn cell(&self) -> String {
        if self.ok {
            "ok".into()
        } else {
            format!("missing: {}", self.missing.join("; "))
        }
    }
}

/// The decoded raw frames of a recording, in recorded order.
#[derive(Debug, Default)]
pub(super) struct Frames {
    pub servo: Vec<ServoStatus>,
    pub joints: Vec<JointState>,
    pub truth: Vec<WorldTruth>,
    pub operator: Vec<OperatorCommand>,
}

fn decode<F: Frame>(rec: &Recording) -> Vec<F> {
    let topic = codec::topic::<F>();
    rec.topic(&topic)
        .filter_map(|m| from_bytes::<F>(&m.data).ok())
        .collect()
}

impl Frames {
    fn of(rec: &Recording) -> Self {
        Self {
            servo: decode(rec),
            joints: decode(rec),
            truth: decode(rec),
            operator: decode(rec),
        }
    }
}

/// Opens `path` as `urcem report` does and checks it tells the story `e`.
pub(super) fn check(path: &Path, e: &Expect) -> RecordingCheck {
    let mut out = RecordingCheck {
        file: path.display().to_string(),
        ..Default::default()
    };
    let rec = match reader::read(path) {
        Ok(r) => r,
        Err(err) => {
            out.missing.push(format!("unreadable: {err:#}"));
            return out;
        }
    };
    // The report's own analysis must run on it (what an engineer opens first).
    let (summary, _) = crate::report::analyze(&rec, path, None, None);
    let mut missing = Vec::new();
    if summary.truncated || rec.tail_error.is_some() {
        missing.push(format!(
            "read to its end (truncated{})",
            rec.tail_error
                .as_deref()
                .map(|e| format!(": {e}"))
                .unwrap_or_default()
        ));
    }
    if !rec.metadata.contains_key("urcem.recorder_stats") {
        missing.push("the recorder's final statistics (not finalised)".into());
    }
    out.readable = missing.is_empty();
    let f = Frames::of(&rec);
    out.servo_status = f.servo.len();
    out.joint_states = f.joints.len();
    out.truth = f.truth.len();
    out.operator = f.operator.len();
    let (story, stop_ms, mut m) = tell(&f, e);
    missing.append(&mut m);
    out.story = story.join(" → ");
    out.stop_ms = stop_ms;
    out.ok = missing.is_empty();
    out.missing = missing;
    out
}

fn at_rest(qd: &[f64; DOF]) -> bool {
    qd.iter().all(|v| v.abs() < REST_SPEED)
}

fn travel(a: &[f64; DOF], b: &[f64; DOF]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn state_name(v: u32) -> String {
    ServoState::from_u32(v).map_or_else(|| format!("state {v}"), |s| format!("{s:?}"))
}

fn fault_str(code: u32, detail: i32) -> String {
    match Fault::from_u32(code) {
        Some(f) => format!("{} (code {code})", crate::operator::fault_text(f, detail)),
        None => format!("unknown fault code {code}"),
    }
}

/// The story the frames tell against `e`: its steps, the recorded stop time (ms after the injection) and what is
/// missing.
pub(super) fn tell(f: &Frames, e: &Expect) -> (Vec<String>, Option<f64>, Vec<String>) {
    let mut story = Vec::new();
    let mut missing = Vec::new();
    let ms = |t: u64| t.saturating_sub(e.t_inj_ns) as f64 * 1e-6;
    for (n, what) in [
        (f.servo.len(), "servo status"),
        (f.joints.len(), "joint states"),
        (f.truth.len(), "truth (urcem/truth)"),
    ] {
        if n == 0 {
            missing.push(format!("no {what} recorded"));
        }
    }
    if matches!(e.resume, Resume::Ack) && f.operator.is_empty() {
        missing.push("no operator command recorded".into());
    }
    if !missing.is_empty() {
        return (story, None, missing);
    }
    let t_inj = e.t_inj_ns;

    // Before: the arm at speed in the truth.
    if e.moving {
        match f
            .truth
            .iter()
            .filter(|t| t.header.stamp_ns < t_inj)
            .map(|t| t.qd[0].abs())
            .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))))
        {
            Some(v) if v > AT_SPEED => story.push(format!("moving {v:.2} rad/s")),
            Some(v) => missing.push(format!(
                "the arm at speed before the injection (truth: at most {v:.2} rad/s)"
            )),
            None => missing.push("truth before the injection".into()),
        }
    }

    // The servo's side. `fault_at`: when the recording shows the servo reacting.
    let after: Vec<&ServoStatus> = f
        .servo
        .iter()
        .filter(|s| s.header.stamp_ns >= t_inj)
        .collect();
    let fault_at = match e.servo {
        ServoStory::Fault(expected) => {
            let hit = after.iter().find(|s| {
                expected.iter().any(|x| s.fault == *x as u32)
                    && s.fault_since_ns >= t_inj
                    && (s.state == ServoState::Faulted as u32
                        || s.state == ServoState::Stopped as u32)
            });
            match hit {
                Some(s) => {
                    story.push(format!(
                        "{}: {} +{:.0} ms",
                        state_name(s.state),
                        fault_str(s.fault, s.fault_detail),
                        ms(s.fault_since_ns)
                    ));
                    Some(s.header.stamp_ns)
                }
                None => {
                    let seen: Vec<String> = after
                        .iter()
                        .filter(|s| s.fault != Fault::None as u32)
                        .map(|s| fault_str(s.fault, s.fault_detail))
                        .take(1)
                        .collect();
                    let names: Vec<String> = expected
                        .iter()
                        .map(|x| format!("{x:?} (code {})", *x as u32))
                        .collect();
                    missing.push(format!(
                        "the servo's fault {} in the servo status after the injection (recorded: {})",
                        names.join(" or "),
                        seen.first().map_or("no fault", |s| s.as_str())
                    ));
                    None
                }
            }
        }
        ServoStory::Blocking(b) => {
            match after
                .iter()
                .find(|s| s.blocking == b as u32 && s.state == ServoState::Connect as u32)
            {
                Some(s) => {
                    story.push(format!(
                        "Connect, blocked: {} +{:.0} ms",
                        crate::operator::fault_text(b, s.blocking_detail),
                        ms(s.header.stamp_ns)
                    ));
                    Some(s.header.stamp_ns)
                }
                None => {
                    missing.push(format!(
                        "the servo in Connect naming {b:?} (code {}) in the servo status",
                        b as u32
                    ));
                    None
                }
            }
        }
        ServoStory::Restarted => {
            // The killed servo's status ends; a new process (its tick count starts again) latches "started".
            let last_old = f
                .servo
                .iter()
                .rev()
                .find(|s| s.header.stamp_ns < t_inj)
                .copied();
            let restarted = last_old.and_then(|old| {
                after
                    .iter()
                    .find(|s| s.ticks < old.ticks && s.fault == Fault::Started as u32)
                    .map(|s| (old, **s))
            });
            match restarted {
                Some((old, new)) => {
                    let gap = new.header.stamp_ns.saturating_sub(old.header.stamp_ns);
                    if gap < STATUS_GAP_NS {
                        missing.push(format!(
                            "a gap in the servo status at the kill (only {:.0} ms)",
                            gap as f64 * 1e-6
                        ));
                    }
                    story.push(format!("servo status silent {:.0} ms", gap as f64 * 1e-6));
                    story.push(format!(
                        "restarted servo {}: {}",
                        state_name(new.state),
                        fault_str(new.fault, new.fault_detail)
                    ));
                    Some(old.header.stamp_ns)
                }
                None => {
                    missing.push(format!(
                        "the restarted servo latching {:?} (code {}) after the kill",
                        Fault::Started,
                        Fault::Started as u32
                    ));
                    None
                }
            }
        }
        ServoStory::NoFault => {
            if let Some(s) = after.iter().find(|s| s.fault != Fault::None as u32) {
                missing.push(format!(
                    "no servo fault (recorded: {})",
                    fault_str(s.fault, s.fault_detail)
                ));
            }
            match after
                .iter()
                .find(|s| s.state != ServoState::Following as u32)
            {
                Some(s) => {
                    story.push(format!(
                        "{}, no fault +{:.0} ms",
                        state_name(s.state),
                        ms(s.header.stamp_ns)
                    ));
                    Some(s.header.stamp_ns)
                }
                None => {
                    missing.push("the servo leaving Following after the injection".into());
                    None
                }
            }
        }
    };

    if e.protective_stop {
        let before = f
            .truth
            .iter()
            .filter(|t| t.header.stamp_ns < t_inj)
            .map(|t| t.protective_stops)
            .max()
            .unwrap_or(0);
        match f.truth.iter().find(|t| {
            t.header.stamp_ns >= t_inj
                && t.safety_mode == PROTECTIVE_STOP
                && t.protective_stops > before
        }) {
            Some(t) => story.push(format!(
                "truth: protective stop (safety_mode {}) +{:.0} ms",
                t.safety_mode,
                ms(t.header.stamp_ns)
            )),
            None => missing.push("the protective stop in the truth (safety_mode 3)".into()),
        }
    }

    // The stop: the first truth frame at rest after the injection (after the arm was moving), and a joint state at
    // rest after it.
    let rest = f
        .truth
        .iter()
        .find(|t| t.header.stamp_ns >= t_inj && at_rest(&t.qd))
        .copied();
    let stop_ms = rest.map(|t| ms(t.header.stamp_ns));
    match rest {
        Some(t) => {
            story.push(format!("truth at rest +{:.0} ms", ms(t.header.stamp_ns)));
            if !f
                .joints
                .iter()
                .any(|j| j.header.stamp_ns >= t_inj && at_rest(&j.qd))
            {
                missing.push("the stop in the recorded joint states".into());
            }
        }
        None => missing.push("the stop in the truth (no frame at rest after the injection)".into()),
    }

    // The resumption, and nothing moving before it.
    let (resume_ns, what) = match e.resume {
        Resume::Ack => {
            let from = rest
                .map_or(t_inj, |t| t.header.stamp_ns)
                .max(fault_at.unwrap_or(0));
            match f
                .operator
                .iter()
                .find(|c| c.header.stamp_ns >= from && c.kind == OperatorKind::Ack as u32)
            {
                Some(c) => (Some(c.header.stamp_ns), "ack"),
                None => {
                    missing.push("the acknowledgement (urcem ack) after the stop".into());
                    (None, "ack")
                }
            }
        }
        Resume::Continue(t) => (Some(t), "planner continued"),
    };
    if let (Some(r), Some(t_res)) = (rest, resume_ns) {
        let moved = f
            .truth
            .iter()
            .filter(|t| t.header.stamp_ns >= r.header.stamp_ns && t.header.stamp_ns < t_res)
            .map(|t| travel(&t.q, &r.q))
            .fold(0.0, f64::max);
        if moved > HOLD_TOL {
            missing.push(format!(
                "the arm still until the {what} (truth: moved {moved:.4} rad)"
            ));
        } else {
            story.push(format!("still until the {what} +{:.0} ms", ms(t_res)));
        }
    }
    if let Some(t_res) = resume_ns {
        let following = f
            .servo
            .iter()
            .find(|s| s.header.stamp_ns >= t_res && s.state == ServoState::Following as u32);
        match following {
            Some(s) => {
                story.push(format!("Following +{:.0} ms", ms(s.header.stamp_ns)));
                if !f
                    .truth
                    .iter()
                    .any(|t| t.header.stamp_ns >= s.header.stamp_ns && t.qd[0].abs() > MOVING)
                {
                    missing.push(format!("the arm moving again after the {what} (truth)"));
                }
            }
            None => missing.push(format!("Following in the servo status after the {what}")),
        }
    }
    (story, stop_ms, missing)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const T_INJ: u64 = 10_000 * MS;

    fn status(t_ms: u64, state: ServoState, fault: Fault, ticks: u64) -> ServoStatus {
        let mut s = ServoStatus::default();
        s.header.stamp_ns = t_ms * MS;
        s.state = state as u32;
        s.fault = fault as u32;
        if fault != Fault::None {
            s.fault_since_ns = T_INJ + 40 * MS;
        }
        s.ticks = ticks;
        s
    }

    fn truth(t_ms: u64, q0: f64, qd0: f64) -> WorldTruth {
        let mut t = WorldTruth::default();
        t.header.stamp_ns = t_ms * MS;
        t.q[0] = q0;
        t.qd[0] = qd0;
        t.safety_mode = 1;
        t
    }

    fn joints(t_ms: u64, qd0: f64) -> JointState {
        let mut j = JointState::default();
        j.header.stamp_ns = t_ms * MS;
        j.qd[0] = qd0;
        j
    }

    fn ack(t_ms: u64) -> OperatorCommand {
        let mut c = OperatorCommand::default();
        c.header.stamp_ns = t_ms * MS;
        c.kind = OperatorKind::Ack as u32;
        c.token = 7;
        c
    }

    /// A frozen-q story: moving, Faulted with the code at +40 ms, at rest at +300 ms, still, ack at 12 s, Following.
    fn frozen() -> Frames {
        Frames {
            servo: vec![
                status(9_000, ServoState::Following, Fault::None, 100),
                status(10_050, ServoState::Faulted, Fault::PositionVsVelocity, 200),
                status(11_000, ServoState::Stopped, Fault::PositionVsVelocity, 300),
                status(12_050, ServoState::Following, Fault::None, 400),
            ],
            joints: vec![joints(9_000, 0.47), joints(10_400, 0.0)],
            truth: vec![
                truth(9_000, 1.0, 0.47),
                truth(10_100, 1.05, 0.2),
                truth(10_300, 1.07, 0.0),
                truth(11_500, 1.07, 0.0),
                truth(12_200, 1.1, 0.3),
            ],
            operator: vec![ack(5_000), ack(12_000)],
        }
    }

    fn expect() -> Expect {
        Expect {
            t_inj_ns: T_INJ,
            moving: true,
            servo: ServoStory::Fault(&[Fault::PositionVsVelocity, Fault::PositionVsCommand]),
            protective_stop: false,
            resume: Resume::Ack,
        }
    }

    #[test]
    fn a_recording_with_fault_code_stop_ack_and_following_tells_the_whole_story() {
        let (story, stop_ms, missing) = tell(&frozen(), &expect());
        assert!(missing.is_empty(), "{missing:?}");
        assert_eq!(stop_ms, Some(300.0));
        let s = story.join(" → ");
        assert!(s.contains("Faulted") && s.contains("(code "), "{s}");
        assert!(
            s.contains("still until the ack") && s.ends_with("Following +2050 ms"),
            "{s}"
        );
    }

    #[test]
    fn a_recording_without_the_fault_code_says_the_fault_is_missing() {
        let mut f = frozen();
        for s in &mut f.servo {
            s.fault = Fault::None as u32;
        }
        let (_, _, missing) = tell(&f, &expect());
        assert!(
            missing.iter().any(|m| m.contains("PositionVsVelocity")),
            "{missing:?}"
        );
    }

    #[test]
    fn a_recording_without_following_after_the_ack_says_so() {
        let mut f = frozen();
        f.servo.pop();
        let (_, _, missing) = tell(&f, &expect());
        assert!(
            missing
                .iter()
                .any(|m| m.contains("Following") && m.contains("ack")),
            "{missing:?}"
        );
    }

    #[test]
    fn motion_between_the_stop_and_the_ack_is_reported() {
        let mut f = frozen();
        f.truth[3].q[0] = 1.2;
        let (_, _, missing) = tell(&f, &expect());
        assert!(
            missing.iter().any(|m| m.contains("still until the ack")),
            "{missing:?}"
        );
    }

    #[test]
    fn a_recording_whose_arm_never_stops_or_lacks_the_ack_says_both() {
        let mut f = frozen();
        for t in &mut f.truth {
            t.qd[0] = 0.47;
        }
        f.operator.truncate(1);
        let (_, stop, missing) = tell(&f, &expect());
        assert_eq!(stop, None);
        assert!(
            missing.iter().any(|m| m.contains("stop in the truth")),
            "{missing:?}"
        );
        assert!(
            missing.iter().any(|m| m.contains("acknowledgement")),
            "{missing:?}"
        );
    }

    #[test]
    fn a_killed_servo_is_told_by_the_status_gap_and_the_restarted_servo() {
        let mut f = frozen();
        f.servo = vec![
            status(9_990, ServoState::Following, Fault::None, 1000),
            status(11_500, ServoState::Stopped, Fault::Started, 5),
            status(12_050, ServoState::Following, Fault::None, 80),
        ];
        let e = Expect {
            servo: ServoStory::Restarted,
            ..expect()
        };
        let (story, _, missing) = tell(&f, &e);
        assert!(missing.is_empty(), "{missing:?}");
        assert!(
            story.iter().any(|s| s.contains("silent 1510 ms")),
            "{story:?}"
        );
        // Without the restart (same process, ticks go on) it is not the story.
        f.servo[1].ticks = 2000;
        let (_, _, missing) = tell(&f, &e);
        assert!(
            missing.iter().any(|m| m.contains("restarted")),
            "{missing:?}"
        );
    }

    #[test]
    fn an_empty_recording_names_every_missing_topic() {
        let (_, _, missing) = tell(&Frames::default(), &expect());
        assert_eq!(missing.len(), 4, "{missing:?}");
    }

    #[test]
    fn a_file_that_is_not_a_recording_is_unreadable() {
        let p = std::env::temp_dir().join(format!("urcem-faults-not-mcap-{}", std::process::id()));
        std::fs::write(&p, b"not an mcap file").unwrap();
        let c = check(&p, &expect());
        std::fs::remove_file(&p).ok();
        assert!(!c.ok && !c.readable);
        assert!(c.cell().contains("unreadable"), "{}", c.cell());
    }
}
