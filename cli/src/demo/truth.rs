//! The demo's verdict from the simulated world: every `WorldTruth` frame urcem-sim publishes on `urcem/truth`
//! (UR's official collision meshes against the scene's true bodies, the arm's true state, the protective stops
//! the simulated controller made), folded into what the summary reports. Nothing here looks at the planner's
//! capsules or the mocap stream.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use shm_types::ipc::Domain;
use shm_types::{CONTACT_OBSTACLE, CONTACT_SELF, NO_BODY, StopCauseCode, WorldTruth};

/// How long the demo waits for the first truth frame after starting urcem-sim, s.
pub const FIRST_FRAME_TIMEOUT_S: f64 = 5.0;

/// A truth frame older than this (monotonic) while the demo runs means the truth was lost, s.
pub const STALE_AFTER_S: f64 = 1.0;

/// The truth's frames, taken off `urcem/truth` by a thread of their own: at 500 Hz the subscriber's buffer
/// (`MAX_BUFFER` frames, ~0.5 s) would overflow whenever the demo's loop is late on a loaded machine, and a
/// minimum could be lost with the frames. The thread only copies frames; [`TruthFeed::take`] hands them over.
pub struct TruthFeed {
    frames: Arc<Mutex<Vec<WorldTruth>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for TruthFeed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TruthFeed").finish_non_exhaustive()
    }
}

impl TruthFeed {
    /// Subscribes to `urcem/truth` in `domain` (errors opening it are returned at once).
    pub fn start(domain: &str) -> anyhow::Result<Self> {
        let frames = Arc::new(Mutex::new(Vec::with_capacity(256)));
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let (f, st, d) = (frames.clone(), stop.clone(), domain.to_string());
        let thread = std::thread::Builder::new()
            .name("demo-truth".into())
            .spawn(move || {
                let open = || -> anyhow::Result<_> {
                    let node = Domain::new(&d)?.node("urcem-demo-truth")?;
                    let sub =
                        node.subscriber_with_buffer::<WorldTruth>(shm_types::ipc::MAX_BUFFER)?;
                    Ok((node, sub))
                };
                let (_node, mut sub) = match open() {
                    Ok(x) => {
                        let _ = tx.send(Ok(()));
                        x
                    }
                    Err(e) => {
                        let _ = tx.send(Err(format!("{e:#}")));
                        return;
                    }
                };
                while !st.load(Ordering::Relaxed) {
                    // Polled every 10 ms (5 frames; the buffer holds 64): waking on every frame would cost 500
                    // wake-ups a second on a machine the servo shares.
                    std::thread::sleep(Duration::from_millis(10));
                    let mut got = Vec::new();
                    loop {
                        match sub.next_frame() {
                            Ok(Some(t)) => got.push(t),
                            Ok(None) => break,
                            Err(e) => {
                                tracing::warn!(error = %e, "receiving WorldTruth");
                                break;
                            }
                        }
                    }
                    if !got.is_empty()
                        && let Ok(mut v) = f.lock()
                    {
                        v.extend_from_slice(&got);
                    }
                }
            })?;
        match rx.recv_timeout(Duration::from_secs(10)) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => anyhow::bail!("subscribing to urcem/truth in domain {domain}: {e}"),
            Err(_) => {
                anyhow::bail!("subscribing to urcem/truth in domain {domain}: no answer in 10 s")
            }
        }
        Ok(Self {
            frames,
            stop,
            thread: Some(thread),
        })
    }

    /// The frames received since the last call, in order.
    pub fn take(&self) -> Vec<WorldTruth> {
        self.frames
            .lock()
            .map(|mut v| std::mem::take(&mut *v))
            .unwrap_or_default()
    }
}

impl Drop for TruthFeed {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A protective stop of the simulated controller, as the truth reports it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ProtectiveStop {
    /// Seconds since the demo's start (monotonic) at which the simulated controller stopped.
    pub t_s: f64,
    /// Why: `collision`, `self_collision`, `joint_position_limit`, `joint_speed_limit`, `other`.
    pub cause: String,
    /// For a collision: the scene body hit.
    pub body: Option<String>,
    /// For a collision: the robot part nearest the body in the frame that reported the stop.
    pub part: Option<String>,
    /// For a collision: the signed distance at the stop, m.
    pub distance_m: Option<f64>,
}

impl ProtectiveStop {
    /// One line for people: "6.60 s: collision of gripper with 'intruder' (-0.0004 m)".
    pub fn describe(&self) -> String {
        let mut s = format!("{:.2} s: {}", self.t_s, self.cause.replace('_', " "));
        if let Some(b) = &self.body {
            match &self.part {
                Some(p) => s.push_str(&format!(" of {p} with '{b}'")),
                None => s.push_str(&format!(" with '{b}'")),
            }
        }
        if let Some(d) = self.distance_m {
            s.push_str(&format!(" ({d:.4} m)"));
        }
        s
    }
}

/// The name of a stop cause code.
pub fn cause_name(code: u32) -> &'static str {
    match StopCauseCode::from_u32(code) {
        Some(StopCauseCode::None) => "none",
        Some(StopCauseCode::Collision) => "collision",
        Some(StopCauseCode::SelfCollision) => "self_collision",
        Some(StopCauseCode::JointPositionLimit) => "joint_position_limit",
        Some(StopCauseCode::JointSpeedLimit) => "joint_speed_limit",
        Some(StopCauseCode::Other) | None => "other",
    }
}

/// What the truth said over the run.
#[derive(Debug, Clone)]
pub struct TruthWatch {
    /// Monotonic ns the demo's times count from.
    t0_ns: u64,
    /// Frames received.
    pub frames: u64,
    /// Controller steps between the first and the last frame that no frame reported (the subscriber's buffer
    /// overflowed, or the simulator's publisher fell behind): a minimum may lie in them.
    pub steps_missed: u64,
    /// The simulator step of the first and of the newest frame received.
    pub first_step: Option<u64>,
    /// See `first_step`.
    pub last_step: Option<u64>,
    /// Monotonic ns of the newest frame's publication.
    pub last_stamp_ns: Option<u64>,
    /// Smallest mesh clearance robot–obstacles, m (+∞ before any frame).
    pub min_clearance_m: f64,
    /// The robot part and scene body of `min_clearance_m`.
    pub min_clearance_at: Option<(String, String)>,
    /// Seconds since the demo's start of `min_clearance_m`.
    pub min_clearance_t_s: Option<f64>,
    /// Smallest self clearance (mesh vs mesh of links without a common joint), m.
    pub min_self_clearance_m: f64,
    /// The two parts of `min_self_clearance_m`.
    pub min_self_clearance_parts: Option<(String, String)>,
    /// Smallest clearance robot–pushables, m (pushing touches them by design).
    pub min_pushable_clearance_m: f64,
    /// Transitions into contact with an obstacle or with itself (signed distance < 0 on the meshes).
    pub collisions: u32,
    /// Frames in such contact.
    pub contact_frames: u64,
    in_contact: bool,
    /// The simulated controller's protective stops since it started.
    pub protective_stops: u32,
    /// The stops seen (one per increase of the counter; when several happened between two frames received, the
    /// newest one's cause stands for them).
    pub stops: Vec<ProtectiveStop>,
    /// Per frame: (seconds since the demo's start, mesh clearance robot–obstacles), for the plot.
    pub clearance_series: Vec<(f64, f64)>,
    /// Log contacts and stops as they are seen (a live run); off when reading a recording.
    pub log: bool,
}

impl TruthWatch {
    /// Nothing seen yet; times count from `t0_ns` (CLOCK_MONOTONIC).
    pub fn new(t0_ns: u64) -> Self {
        Self {
            t0_ns,
            frames: 0,
            steps_missed: 0,
            first_step: None,
            last_step: None,
            last_stamp_ns: None,
            min_clearance_m: f64::INFINITY,
            min_clearance_at: None,
            min_clearance_t_s: None,
            min_self_clearance_m: f64::INFINITY,
            min_self_clearance_parts: None,
            min_pushable_clearance_m: f64::INFINITY,
            collisions: 0,
            contact_frames: 0,
            in_contact: false,
            protective_stops: 0,
            stops: Vec::new(),
            clearance_series: Vec::new(),
            log: true,
        }
    }

    fn secs(&self, ns: u64) -> f64 {
        (ns as i128 - self.t0_ns as i128) as f64 * 1e-9
    }

    /// Folds in one frame (frames in the order published).
    pub fn on_frame(&mut self, f: &WorldTruth) {
        self.frames += 1;
        if let Some(prev) = self.last_step
            && f.step > prev + 1
        {
            self.steps_missed += f.step - prev - 1;
        }
        self.first_step.get_or_insert(f.step);
        self.last_step = Some(f.step);
        self.last_stamp_ns = Some(f.header.stamp_ns);
        let t = self.secs(f.header.stamp_ns);
        let bodies = f.bodies();
        let body_name = |i: i32| -> Option<String> {
            (i != NO_BODY)
                .then(|| bodies.get(i as usize).map(|b| b.name_str().to_string()))
                .flatten()
        };
        if f.min_clearance_m < self.min_clearance_m {
            self.min_clearance_m = f.min_clearance_m;
            self.min_clearance_t_s = Some(t);
            self.min_clearance_at =
                body_name(f.nearest_body).map(|b| (f.nearest_part_str().to_string(), b));
        }
        if f.min_self_clearance_m < self.min_self_clearance_m {
            self.min_self_clearance_m = f.min_self_clearance_m;
            self.min_self_clearance_parts = Some((
                shm_types::name_from_bytes(&f.self_parts[0]).to_string(),
                shm_types::name_from_bytes(&f.self_parts[1]).to_string(),
            ));
        }
        self.min_pushable_clearance_m = self
            .min_pushable_clearance_m
            .min(f.min_pushable_clearance_m);
        let contact = f.contact & (CONTACT_OBSTACLE | CONTACT_SELF) != 0;
        if contact {
            self.contact_frames += 1;
            if !self.in_contact {
                self.collisions += 1;
            }
            if !self.in_contact && self.log {
                tracing::warn!(
                    t,
                    clearance = f.min_clearance_m,
                    self_clearance = f.min_self_clearance_m,
                    part = f.nearest_part_str(),
                    "contact on the official meshes (truth)"
                );
            }
        }
        self.in_contact = contact;
        if f.protective_stops > self.protective_stops {
            // The stop's simulated time, on the demo's monotonic clock: the frame's publication minus how long
            // before this step (simulated) the stop happened.
            let ago_ns = f.header.source_stamp_ns.saturating_sub(f.stop_time_ns);
            let at = self.secs(f.header.stamp_ns.saturating_sub(ago_ns));
            let code = StopCauseCode::from_u32(f.stop_cause);
            let collision = code == Some(StopCauseCode::Collision);
            let body = body_name(f.stop_body);
            let stop = ProtectiveStop {
                t_s: at,
                cause: cause_name(f.stop_cause).to_string(),
                part: (collision && f.stop_body == f.nearest_body && body.is_some())
                    .then(|| f.nearest_part_str().to_string()),
                body,
                distance_m: matches!(
                    code,
                    Some(StopCauseCode::Collision | StopCauseCode::SelfCollision)
                )
                .then_some(f.stop_distance_m),
            };
            if self.log {
                tracing::warn!(stop = %stop.describe(), "protective stop (truth)");
            }
            for _ in self.protective_stops..f.protective_stops {
                self.stops.push(stop.clone());
            }
            self.protective_stops = f.protective_stops;
        }
        self.clearance_series.push((t, f.min_clearance_m));
    }

    /// Why the truth cannot judge the run at monotonic `now_ns`, `elapsed_s` after the demo started: no frame
    /// within [`FIRST_FRAME_TIMEOUT_S`], or none for [`STALE_AFTER_S`]. `where_` names the domain for the message.
    pub fn missing(&self, now_ns: u64, elapsed_s: f64, domain: &str) -> Option<String> {
        match self.last_stamp_ns {
            None if elapsed_s > FIRST_FRAME_TIMEOUT_S => Some(format!(
                "no WorldTruth from urcem-sim on urcem/truth in domain {domain} within \
                 {FIRST_FRAME_TIMEOUT_S:.0} s (urcem-sim must run with --domain {domain}): without the simulated \
                 world's truth the run cannot be judged"
            )),
            Some(t) if now_ns.saturating_sub(t) as f64 * 1e-9 > STALE_AFTER_S => Some(format!(
                "the truth stopped: no WorldTruth on urcem/truth for {:.1} s (is urcem-sim alive?)",
                now_ns.saturating_sub(t) as f64 * 1e-9
            )),
            _ => None,
        }
    }
}

/// The demo's verdict: why the run failed (every reason, most important first), or `None`.
///
/// The truth's safety findings come first: any protective stop fails the run and names its cause, body and part;
/// so does any contact on the meshes; so does `false_claim`, a goal the planner claimed that the true arm did not
/// reach ([`super::goals::GoalJudge::false_claim`]). Then `earlier`, a failure the run already had (a process died, a servo
/// fault, out of time, the truth missing); without one, a run the truth never saw, a goal not reached, or no
/// JointState fail it. `goals_reached` is the truth's (every goal reached by the true arm).
pub fn verdict(
    earlier: Option<String>,
    truth: &TruthWatch,
    false_claim: Option<String>,
    goals_reached: bool,
    joint_states: usize,
) -> Option<String> {
    let mut reasons = Vec::new();
    if truth.protective_stops > 0 {
        let causes: Vec<String> = truth.stops.iter().map(ProtectiveStop::describe).collect();
        reasons.push(format!(
            "{} protective stop(s): {}",
            truth.protective_stops,
            causes.join("; ")
        ));
    }
    if truth.collisions > 0 {
        reasons.push(format!(
            "{} collision(s) on the official meshes (min clearance {:.4} m)",
            truth.collisions,
            truth.min_clearance_m.min(truth.min_self_clearance_m)
        ));
    }
    if let Some(c) = false_claim {
        reasons.push(c);
    }
    if let Some(e) = earlier {
        reasons.push(e);
    } else if truth.frames == 0 {
        reasons.push("no WorldTruth was received from urcem-sim: the run cannot be judged".into());
    } else if !goals_reached {
        reasons.push("not every goal was reached".into());
    } else if joint_states == 0 {
        reasons.push("no JointState was ever received from urcem-servo".into());
    }
    (!reasons.is_empty()).then(|| reasons.join("; "))
}

#[cfg(test)]
mod tests {
    use super::*;

    const T0: u64 = 1_000_000_000;

    /// A frame of step `k` (2 ms apart) with one obstacle `intruder` at `clearance` from the gripper.
    fn frame(k: u64, clearance: f64) -> WorldTruth {
        test_support::truth::frame(k, T0 + k * 2_000_000, "intruder", clearance)
    }

    #[test]
    fn a_protective_stop_in_the_truth_fails_the_run_naming_its_cause_body_and_part() {
        let mut w = TruthWatch::new(T0);
        for k in 0..100 {
            w.on_frame(&frame(k, 0.2 - 0.002 * k as f64));
        }
        // Step 100: the gripper is 0.4 mm inside the intruder and the controller protective-stopped at step 100.
        let mut f = frame(100, -0.0004);
        f.safety_mode = 3;
        f.protective_stops = 1;
        f.stop_cause = StopCauseCode::Collision as u32;
        f.stop_body = 0;
        f.stop_time_ns = 100 * 2_000_000;
        f.stop_distance_m = -0.0004;
        w.on_frame(&f);
        assert_eq!(w.protective_stops, 1);
        assert_eq!(w.stops.len(), 1);
        let s = &w.stops[0];
        assert_eq!(s.cause, "collision");
        assert_eq!(s.body.as_deref(), Some("intruder"));
        assert_eq!(s.part.as_deref(), Some("gripper"));
        assert!((s.t_s - 0.2).abs() < 1e-9, "stop at 0.2 s: {}", s.t_s);
        // Everything the planner or the servo might say is fine: goals reached, joint states seen.
        let v = verdict(None, &w, None, true, 1000).expect("a protective stop fails the run");
        assert!(v.contains("1 protective stop"), "{v}");
        assert!(v.contains("collision of gripper with 'intruder'"), "{v}");
        assert!(v.contains("-0.0004 m"), "{v}");
    }

    #[test]
    fn a_stop_for_another_cause_is_named_and_fails_the_run_too() {
        let mut w = TruthWatch::new(T0);
        w.on_frame(&frame(0, 0.3));
        let mut f = frame(1, 0.3);
        f.protective_stops = 1;
        f.stop_cause = StopCauseCode::JointSpeedLimit as u32;
        f.stop_time_ns = 2_000_000;
        w.on_frame(&f);
        let v = verdict(None, &w, None, true, 10).unwrap();
        assert!(v.contains("joint speed limit"), "{v}");
        assert_eq!(w.stops[0].body, None);
        assert_eq!(w.stops[0].distance_m, None);
    }

    #[test]
    fn contact_on_the_meshes_counts_transitions_and_fails_the_run() {
        let mut w = TruthWatch::new(T0);
        let clearances = [0.05, 0.01, -0.001, -0.002, 0.003, -0.0005, 0.02];
        for (k, c) in clearances.iter().enumerate() {
            w.on_frame(&frame(k as u64, *c));
        }
        assert_eq!(w.collisions, 2, "two entries into contact");
        assert_eq!(w.contact_frames, 3);
        assert_eq!(w.min_clearance_m, -0.002);
        assert_eq!(
            w.min_clearance_at,
            Some(("gripper".to_string(), "intruder".to_string()))
        );
        let v = verdict(None, &w, None, true, 10).unwrap();
        assert!(v.contains("2 collision(s) on the official meshes"), "{v}");
    }

    #[test]
    fn a_clean_run_passes_and_reports_the_smallest_mesh_clearance_seen() {
        let mut w = TruthWatch::new(T0);
        for k in 0..50 {
            w.on_frame(&frame(k, 0.1 + 0.001 * (k as f64 - 20.0).abs()));
        }
        assert_eq!(verdict(None, &w, None, true, 10), None);
        assert_eq!(w.min_clearance_m, 0.1);
        assert!((w.min_clearance_t_s.unwrap() - 0.04).abs() < 1e-9);
        assert_eq!(w.min_self_clearance_m, 0.017);
        assert_eq!(w.steps_missed, 0);
        // The goals still matter.
        assert_eq!(
            verdict(None, &w, None, false, 10).as_deref(),
            Some("not every goal was reached")
        );
    }

    #[test]
    fn without_truth_the_run_fails_instead_of_falling_back_to_the_planners_model() {
        let w = TruthWatch::new(T0);
        assert!(
            w.missing(T0 + 1_000_000_000, 1.0, "d").is_none(),
            "still waiting"
        );
        let m = w.missing(T0 + 6_000_000_000, 6.0, "demo42").unwrap();
        assert!(m.contains("--domain demo42"), "{m}");
        let v = verdict(None, &w, None, true, 1000).unwrap();
        assert!(v.contains("no WorldTruth"), "{v}");
    }

    #[test]
    fn a_truth_that_stops_arriving_is_a_failure_and_missed_steps_are_counted() {
        let mut w = TruthWatch::new(T0);
        w.on_frame(&frame(0, 0.3));
        w.on_frame(&frame(5, 0.3));
        assert_eq!(w.steps_missed, 4);
        let last = T0 + 5 * 2_000_000;
        assert!(w.missing(last + 500_000_000, 10.0, "d").is_none());
        let m = w.missing(last + 1_500_000_000, 10.0, "d").unwrap();
        assert!(m.contains("the truth stopped"), "{m}");
    }

    #[test]
    fn the_truths_protective_stop_comes_before_an_earlier_failure_which_is_kept() {
        let mut w = TruthWatch::new(T0);
        let mut f = frame(0, 0.3);
        f.protective_stops = 1;
        f.stop_cause = StopCauseCode::Other as u32;
        w.on_frame(&f);
        let v = verdict(
            Some("urcem-servo faulted: protective stop".into()),
            &w,
            None,
            true,
            1,
        )
        .unwrap();
        assert!(v.starts_with("1 protective stop(s): 0.00 s: other"), "{v}");
        assert!(v.ends_with("; urcem-servo faulted: protective stop"), "{v}");
        let clean = TruthWatch::new(T0);
        assert_eq!(
            verdict(
                Some("urcem-planner exited early".into()),
                &clean,
                None,
                true,
                1
            )
            .as_deref(),
            Some("urcem-planner exited early")
        );
    }
}
