//! Unit tests of the planner node, without processes: folding mocap by stamp, staleness and mocap loss, goal
//! sequencing and progress, task commands, the segment contract, determinism.

use super::*;
use shm_types::{BODY_VALID, BodyRole, MocapBody};
use std::path::{Path, PathBuf};

const MS: u64 = 1_000_000;
/// Stamps start here (CLOCK_MONOTONIC-like, never 0).
const T0: u64 = 10_000 * MS;

fn scene_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../config/scenes")
        .join(format!("{name}.toml"))
}

fn scene(name: &str) -> Scene {
    Scene::load(&scene_path(name)).unwrap()
}

fn node(scene: &Scene) -> PlannerNode {
    let cfg = NodeConfig {
        advance_goals: NodeConfig::advances_goals(scene),
        ..NodeConfig::default()
    };
    PlannerNode::new(scene, &cfg).unwrap()
}

fn start_q(s: &Scene) -> [f64; DOF] {
    s.start_q.as_slice().try_into().unwrap()
}

/// A state at rest at `q`, the servo Ready.
fn ready(seq: u64, stamp: u64, q: [f64; DOF]) -> JointState {
    JointState {
        q,
        servo_state: ServoState::Ready as u32,
        robot_mode: 7,
        safety_mode: 1,
        runtime_state: 2,
        header: shm_types::Header {
            seq,
            stamp_ns: stamp,
            ..Default::default()
        },
        ..Default::default()
    }
}

/// The state of a servo that follows the node's last segment perfectly at `stamp`.
fn following(n: &PlannerNode, seq: u64, stamp: u64) -> JointState {
    let lp = n.last.expect("a segment was published");
    let (q, qd, qdd) = lp.sample(stamp);
    let mut js = ready(seq, stamp, q);
    js.qd = qd;
    js.qd_cmd = qd;
    js.qdd_cmd = qdd;
    js.segment_seq = lp.seq;
    js.servo_state = ServoState::Following as u32;
    js
}

/// A mocap frame with one body `name` at `pos`, measured at `stamp`.
fn frame(seq: u64, stamp: u64, name: &str, pos: [f64; 3], valid: bool) -> MocapFrame {
    let mut f = MocapFrame {
        n_bodies: 1,
        ..Default::default()
    };
    f.header.seq = seq;
    f.header.stamp_ns = stamp;
    let mut b = MocapBody {
        role: BodyRole::Obstacle as u32,
        flags: if valid { BODY_VALID } else { 0 },
        pos,
        quat: [1.0, 0.0, 0.0, 0.0],
        age_ns: 0,
        ..f.bodies[0]
    };
    b.set_name(name);
    f.bodies[0] = b;
    f
}

const INTRUDER_START: [f64; 3] = [0.4, -0.586, 0.339];

fn intruder_pose(n: &PlannerNode) -> DVec3 {
    let w = n.planner().world();
    w.obstacle_pose(w.obstacle_by_name("intruder").unwrap())
        .unwrap()
        .pos
}

#[test]
fn segments_meet_the_servo_contract_and_continue_the_last_one() {
    let s = scene("collision_avoidance");
    let mut n = node(&s);
    let q0 = start_q(&s);
    let a = n.tick(&ready(3, T0, q0), &[], None).unwrap();
    let seg = &a.segment;
    assert_eq!(a.kind, SegmentKind::Plan);
    assert_eq!(seg.header.seq, 0, "the node numbers its segments from 0");
    assert_eq!(seg.header.layout, VelocitySegment::LAYOUT);
    assert_eq!(
        seg.t0_ns,
        T0 + n.config().lead_ns,
        "takes effect one lead after the state"
    );
    assert_eq!((seg.planned_from, seg.planned_from_stamp_ns), (3, T0));
    assert_eq!(seg.n as usize, NodeConfig::default().segment_points);
    let horizon = n.planner().plan().dt * n.planner().steps() as f64;
    assert_eq!(
        seg.dt_ns,
        (horizon / (seg.n - 1) as f64 * 1e9).round() as u64,
        "rounded, not truncated"
    );
    let last = seg.n as usize - 1;
    assert_eq!(seg.qd[last], [0.0; DOF], "ends at rest");
    assert_eq!(seg.qdd[last], [0.0; DOF]);
    for j in 0..DOF {
        assert!(
            (seg.q[0][j] - q0[j]).abs() < 1e-12,
            "starts where the arm is at rest"
        );
        assert!(seg.qd[0][j].abs() < 1e-12);
    }
    assert!(seg.validate().is_ok());
    assert_eq!(a.status.planned_from, 3);
    assert_eq!(a.status.ticks, 1);
    assert!(a.status.best_cost.is_finite() && a.status.best_cost > 0.0);
    // The servo follows it; the next segment starts from the first one's state at its own time of effect.
    let first = n.last.unwrap();
    let js = following(&n, 4, T0 + 8 * MS);
    let b = n.tick(&js, &[], None).unwrap();
    assert_eq!(b.segment.header.seq, 1);
    let (_, qd, _) = first.sample(b.segment.t0_ns);
    for j in 0..DOF {
        assert!(
            (b.segment.qd[0][j] - qd[j]).abs() < 1e-9,
            "joint {j}: velocity {} where the last segment commands {}",
            b.segment.qd[0][j],
            qd[j]
        );
    }
}

#[test]
fn mocap_frames_are_folded_by_stamp_not_by_arrival() {
    let s = scene("moving_obstacle");
    let mut n = node(&s);
    let q0 = start_q(&s);
    let early = frame(10, T0 - MS, "obstacle", [0.4, -0.5, 0.3], true);
    let late = frame(11, T0 + MS, "obstacle", [0.41, -0.5, 0.3], true);
    let a = n.tick(&ready(1, T0, q0), &[early, late], None).unwrap();
    assert_eq!(
        a.segment.mocap_seq,
        mocap_tag(&early),
        "only the frame stamped before the state"
    );
    assert!((intruder_pose(&n) - DVec3::new(0.4, -0.5, 0.3)).length() < 1e-12);
    let b = n.tick(&following(&n, 2, T0 + 8 * MS), &[], None).unwrap();
    assert_eq!(
        b.segment.mocap_seq,
        mocap_tag(&late),
        "the later frame at the next state"
    );
    assert!((intruder_pose(&n) - DVec3::new(0.41, -0.5, 0.3)).length() < 1e-12);
}

#[test]
fn an_unseen_tracked_obstacle_holds_the_arm_at_rest_from_the_start() {
    let s = scene("moving_obstacle");
    let mut n = node(&s);
    let q0 = start_q(&s);
    let a = n.tick(&ready(1, T0, q0), &[], None).unwrap();
    assert_eq!(a.kind, SegmentKind::MocapLost);
    assert_eq!(a.status.mocap_lost, 1);
    assert_eq!(a.status.mocap_lost_body_str(), "obstacle");
    assert_eq!(
        a.status.mocap_stops, 0,
        "a stream that has not started is not a loss"
    );
    for k in 0..a.segment.n as usize {
        assert_eq!(
            a.segment.qd[k], [0.0; DOF],
            "at rest it holds: zero velocity at step {k}"
        );
        for j in 0..DOF {
            assert!((a.segment.q[k][j] - q0[j]).abs() < 1e-12);
        }
    }
    assert!(a.segment.validate().is_ok());
    // Seen: it plans.
    let f = frame(0, T0 + 2 * MS, "obstacle", INTRUDER_START, true);
    let b = n.tick(&following(&n, 2, T0 + 8 * MS), &[f], None).unwrap();
    assert_eq!(b.kind, SegmentKind::Plan);
    assert_eq!(
        (b.status.mocap_lost, b.status.mocap_lost_body_str()),
        (0, "")
    );
}

#[test]
fn with_evasion_off_a_stale_obstacle_brings_the_arm_to_rest_and_fresh_data_resumes_planning() {
    // mocap_loss_evade_ms = 0: every loss is a stop at once (the rule before issue 28, still the fallback).
    let s = scene("moving_obstacle");
    let cfg = NodeConfig {
        advance_goals: NodeConfig::advances_goals(&s),
        mocap_loss: LossRule {
            evade_ns: 0,
            ..LossRule::default()
        },
        ..NodeConfig::default()
    };
    let mut n = PlannerNode::new(&s, &cfg).unwrap();
    let q0 = start_q(&s);
    let mut fseq = 0;
    let mut t = T0;
    let mut js = ready(0, t, q0);
    // 0.5 s with mocap at 250 Hz: the arm heads for the goal.
    let mut speed = 0.0f64;
    for k in 0..62 {
        let frames: Vec<MocapFrame> = (0..2)
            .map(|i| {
                fseq += 1;
                frame(
                    fseq,
                    t - 4 * MS + i * 4 * MS,
                    "obstacle",
                    INTRUDER_START,
                    true,
                )
            })
            .collect();
        let out = n.tick(&js, &frames, None).unwrap();
        assert_eq!(out.kind, SegmentKind::Plan, "tick {k}");
        t += 8 * MS;
        js = following(&n, k + 1, t);
        speed = js.qd_cmd.iter().fold(0.0, |m, v| m.max(v.abs()));
    }
    assert!(speed > 0.05, "moving before the loss: {speed} rad/s");
    // Mocap stops (the last frame was stamped at the last state). Within the timeout it plans; after it, it brakes.
    let last_frame = t - 8 * MS;
    let timeout = n.config().mocap_timeout_ns;
    let mut braking_at = None;
    let mut prev = n.last.unwrap();
    for k in 62..400u64 {
        let out = n.tick(&js, &[], None).unwrap();
        let stale = t - last_frame > timeout;
        assert_eq!(
            out.kind == SegmentKind::MocapLost,
            stale,
            "tick {k}: {} ms after the last frame",
            (t - last_frame) / MS
        );
        if stale {
            braking_at.get_or_insert(t);
            assert_eq!(out.status.mocap_lost_body_str(), "obstacle");
            assert_eq!(out.status.mocap_stops, 1, "one stop, however long it holds");
            let last = out.segment.n as usize - 1;
            assert_eq!(
                out.segment.qd[last], [0.0; DOF],
                "every braking segment ends at rest"
            );
            // Continuous: it starts with what the previous segment commands at its time of effect.
            let (_, qd, _) = prev.sample(out.segment.t0_ns);
            for j in 0..DOF {
                assert!(
                    (out.segment.qd[0][j] - qd[j]).abs() < 1e-9,
                    "tick {k} joint {j}"
                );
            }
        }
        prev = n.last.unwrap();
        t += 8 * MS;
        js = following(&n, k + 1, t);
    }
    let at = braking_at.expect("it braked");
    assert!(
        js.qd_cmd.iter().all(|v| *v == 0.0),
        "at rest {} s after braking began",
        (t - at) as f64 * 1e-9
    );
    // Fresh data: planning again.
    let f = frame(fseq + 1, t - MS, "obstacle", INTRUDER_START, true);
    let out = n.tick(&js, &[f], None).unwrap();
    assert_eq!(out.kind, SegmentKind::Plan);
    assert_eq!(out.status.mocap_lost, 0);
    assert_eq!(out.status.mocap_stops, 1);
}

#[test]
fn a_frame_that_marks_the_body_invalid_inflates_it_until_the_timeout_then_it_is_lost() {
    let s = scene("moving_obstacle");
    let mut n = node(&s);
    let q0 = start_q(&s);
    let ok = frame(0, T0 - MS, "obstacle", INTRUDER_START, true);
    let a = n.tick(&ready(0, T0, q0), &[ok], None).unwrap();
    assert_eq!((a.kind, a.status.invalid_obstacles), (SegmentKind::Plan, 0));
    let bad = frame(1, T0 + MS, "obstacle", INTRUDER_START, false);
    let b = n
        .tick(&following(&n, 1, T0 + 8 * MS), &[bad], None)
        .unwrap();
    assert_eq!(
        (b.kind, b.status.invalid_obstacles),
        (SegmentKind::Plan, 1),
        "inflated, still planning"
    );
    let c = n.tick(&following(&n, 2, T0 + 300 * MS), &[], None).unwrap();
    // Lost: 0.38 m from the TCP, its set (grown at 1.6 m/s for 300 ms) reaches the arm: it is evaded, not ignored.
    assert_eq!(
        c.kind,
        SegmentKind::MocapEvade,
        "no valid sample for 300 ms"
    );
    assert_eq!(c.status.mocap_lost, 1);
}

#[test]
fn a_static_obstacle_may_inflate_and_continue_when_the_scene_says_so() {
    let text = std::fs::read_to_string(scene_path("moving_obstacle")).unwrap();
    let start = text.find("[obstacles.motion]").unwrap();
    let end = text.find("[[goals]]").unwrap();
    let text = format!(
        "{}{}",
        &text[..start].replace(
            "mocap_body = \"obstacle\"",
            "mocap_body = \"obstacle\"\non_mocap_loss = \"inflate\""
        ),
        &text[end..]
    );
    let s = Scene::from_toml_str(&text, &scene_path("__node_inflate")).unwrap();
    let mut n = node(&s);
    let a = n.tick(&ready(0, T0, start_q(&s)), &[], None).unwrap();
    assert_eq!(a.kind, SegmentKind::Plan, "unseen, inflated, planning");
    assert_eq!((a.status.invalid_obstacles, a.status.mocap_lost), (1, 0));
}

#[test]
fn goals_are_reached_in_turn_and_a_restored_node_resumes_the_sequence() {
    let s = scene("collision_avoidance");
    let q0 = start_q(&s);
    let mut fresh = node(&s);
    let a = fresh.tick(&ready(0, T0, q0), &[], None).unwrap();
    assert_eq!(
        (a.status.goal_index, a.status.goals_reached),
        (0, 0),
        "goal 1 is elsewhere"
    );
    // The last goal is the start pose: a node resumed at goal 5 reaches it at once, and the task is done.
    let mut resumed = node(&s);
    let saved = progress::Saved {
        task: None,
        progress: Progress {
            index: 4,
            reached: 4,
            within: false,
        },
        command: None,
    };
    resumed.restore(&saved);
    assert_eq!(resumed.sequencer().index(), 4);
    let b = resumed.tick(&ready(0, T0, q0), &[], None).unwrap();
    assert_eq!((b.status.goal_index, b.status.goals_reached), (5, 5));
    assert!(resumed.sequencer().done());
    assert_eq!(resumed.progress().progress.index, 5);
    assert!(b.status.pos_err_m < 1e-9, "holds the last goal");
}

#[test]
fn a_task_command_replaces_the_goals_and_its_progress_resumes_only_for_that_command() {
    let s = scene("collision_avoidance");
    let q0 = start_q(&s);
    let kin = s.robot.fk(&q0);
    let mut t = TaskCommand {
        kind: TaskKind::Reach as u32,
        n_targets: 2,
        ..Default::default()
    };
    t.header.stamp_ns = T0 - MS;
    let p = kin.tcp_position;
    let o = kin.tcp_orientation;
    t.targets[0] = [p.x + 0.2, p.y, p.z, o.w, o.x, o.y, o.z];
    t.targets[1] = [p.x, p.y, p.z, o.w, o.x, o.y, o.z];
    let mut n = node(&s);
    n.tick(&ready(0, T0, q0), &[], Some(&t)).unwrap();
    assert_eq!(n.sequencer().len(), 2);
    let saved = progress::Saved {
        task: Some(TaskId::of(&t)),
        progress: Progress {
            index: 1,
            reached: 1,
            within: false,
        },
        command: None,
    };
    // The same command again (iceoryx2 hands a restarted planner the last one): the saved progress applies.
    let mut r = node(&s);
    r.restore(&saved);
    let out = r.tick(&ready(0, T0, q0), &[], Some(&t)).unwrap();
    assert_eq!(
        (out.status.goal_index, out.status.goals_reached),
        (2, 2),
        "goal 2 is where the arm is"
    );
    // Another command: it starts from its first goal.
    let mut other = t;
    other.header.stamp_ns = T0;
    let mut r = node(&s);
    r.restore(&saved);
    let out = r.tick(&ready(0, T0, q0), &[], Some(&other)).unwrap();
    assert_eq!((out.status.goal_index, out.status.goals_reached), (0, 0));

    // The progress carries the command: a restarted node takes it up without anybody sending it again (the CLI that
    // sent it has exited, and iceoryx2's copy went with its publisher).
    let carried = n.progress();
    assert_eq!(
        carried.command,
        Some(t),
        "the accepted command is in the progress"
    );
    let mut r = node(&s);
    r.restore(&progress::Saved {
        command: Some(t),
        ..saved
    });
    let out = r.tick(&ready(0, T0, q0), &[], None).unwrap();
    assert_eq!(
        (out.status.goal_index, out.status.goals_reached),
        (2, 2),
        "resumed at goal 2 from the saved command alone"
    );
    assert_eq!(r.task_status().current.id, t.id);
    // A saved command that is not the saved task's is not taken up.
    let mut r = node(&s);
    r.restore(&progress::Saved {
        command: Some(other),
        ..saved
    });
    let out = r.tick(&ready(0, T0, q0), &[], None).unwrap();
    assert_eq!((out.status.goal_index, out.status.goals_reached), (0, 0));
}

#[test]
fn a_task_command_stamped_after_the_state_waits_for_a_later_state() {
    let s = scene("collision_avoidance");
    let q0 = start_q(&s);
    let mut t = TaskCommand {
        kind: TaskKind::Reach as u32,
        n_targets: 1,
        ..Default::default()
    };
    t.header.stamp_ns = T0 + MS;
    t.targets[0] = [0.0, -0.5, 0.3, 1.0, 0.0, 0.0, 0.0];
    let mut n = node(&s);
    n.tick(&ready(0, T0, q0), &[], Some(&t)).unwrap();
    assert_eq!(n.sequencer().len(), 5, "still the scene's goals");
    n.tick(&following(&n, 1, T0 + 8 * MS), &[], None).unwrap();
    assert_eq!(n.sequencer().len(), 1, "the command's goal");
}

#[test]
fn the_same_inputs_give_the_same_segments_bit_for_bit() {
    let s = scene("moving_obstacle");
    let run = || {
        let mut n = node(&s);
        let mut js = ready(0, T0, start_q(&s));
        let mut out = Vec::new();
        for k in 0..20u64 {
            let t = T0 + k * 8 * MS;
            let f = frame(
                k,
                t - MS,
                "obstacle",
                [0.4 - 0.01 * k as f64, -0.586, 0.339],
                true,
            );
            out.push(n.tick(&js, &[f], None).unwrap().segment);
            js = following(&n, k + 1, t + 8 * MS);
        }
        out
    };
    let (a, b) = (run(), run());
    for (x, y) in a.iter().zip(&b) {
        let bits = |s: &VelocitySegment| {
            s.q.iter()
                .chain(&s.qd)
                .chain(&s.qdd)
                .flatten()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(x), bits(y));
        assert_eq!(
            (x.t0_ns, x.dt_ns, x.cost.to_bits()),
            (y.t0_ns, y.dt_ns, y.cost.to_bits())
        );
    }
}

#[test]
fn a_state_outside_the_limits_gives_no_segment() {
    let s = scene("collision_avoidance");
    let mut n = node(&s);
    let mut q = start_q(&s);
    q[2] = 4.0; // the elbow is limited to ±π
    assert!(matches!(
        n.tick(&ready(0, T0, q), &[], None),
        Err(NoSegment::Planner(PlannerError::Start(_)))
    ));
}

// ----------------------------------------------------------------------------------------------------------------
// The task lifecycle (TaskStatus)

/// A reach command with id `id` to `targets` (x, y, z, w, x, y, z), stamped before `T0`.
fn reach(id: u64, targets: &[[f64; 7]]) -> TaskCommand {
    let mut t = TaskCommand {
        kind: TaskKind::Reach as u32,
        n_targets: targets.len() as u32,
        id,
        ..Default::default()
    };
    t.targets[..targets.len()].copy_from_slice(targets);
    t.header.stamp_ns = T0 - MS;
    t
}

/// The TCP pose of `q` as a target row, moved by `d` (m).
fn pose_of(s: &Scene, q: &[f64; DOF], d: [f64; 3]) -> [f64; 7] {
    let k = s.robot.fk(q);
    let (p, o) = (k.tcp_position, k.tcp_orientation);
    [p.x + d[0], p.y + d[1], p.z + d[2], o.w, o.x, o.y, o.z]
}

fn outcome(n: &PlannerNode, id: u64) -> shm_types::TaskOutcome {
    *n.task_status()
        .find(id)
        .unwrap_or_else(|| panic!("task {id} not in the status: {:?}", n.task_status().current))
}

#[test]
fn the_scene_task_is_the_current_task_until_a_command_arrives() {
    let s = scene("collision_avoidance");
    let mut n = node(&s);
    n.tick(&ready(0, T0, start_q(&s)), &[], None).unwrap();
    let c = n.task_status().current;
    assert_eq!(
        (c.id, c.kind(), c.state()),
        (0, TaskKind::SceneDefault, TaskState::Active)
    );
    assert_eq!(c.n_goals, 5);
    assert_eq!(n.task_status().n_recent, 0);
}

#[test]
fn a_target_out_of_reach_inside_an_obstacle_or_not_finite_is_rejected_and_the_current_task_goes_on()
{
    let s = scene("collision_avoidance");
    let q0 = start_q(&s);
    let o = pose_of(&s, &q0, [0.0; 3]);
    let cases: [(u64, [f64; 7], shm_types::TaskReason, &str); 4] = [
        (
            11,
            [5.0, 0.0, 0.3, o[3], o[4], o[5], o[6]],
            shm_types::TaskReason::OutOfReach,
            "inverse kinematics",
        ),
        (
            12,
            // the centre of sphere_large
            [-0.15, -0.486, 0.309, o[3], o[4], o[5], o[6]],
            shm_types::TaskReason::InsideObstacle,
            "sphere_large",
        ),
        (
            13,
            [f64::NAN, -0.5, 0.3, 1.0, 0.0, 0.0, 0.0],
            shm_types::TaskReason::NotFinite,
            "NaN",
        ),
        (
            14,
            [0.1, -0.5, 0.3, 0.0, 0.0, 0.0, 0.0],
            shm_types::TaskReason::BadQuaternion,
            "unit quaternion",
        ),
    ];
    let mut n = node(&s);
    let mut seq = 0;
    for (id, target, reason, words) in cases {
        let t = reach(id, &[target]);
        n.tick(&ready(seq, T0 + seq * 8 * MS, q0), &[], Some(&t))
            .unwrap();
        seq += 1;
        let o = outcome(&n, id);
        assert_eq!(
            (o.state(), o.reason()),
            (TaskState::Rejected, reason),
            "task {id}: {}",
            o.detail_str()
        );
        assert!(
            o.detail_str().contains(words),
            "task {id}: {}",
            o.detail_str()
        );
        assert_eq!(n.sequencer().len(), 5, "task {id}: the scene's goals stay");
        assert_eq!(n.task_status().current.kind(), TaskKind::SceneDefault);
    }
    // A tolerance out of range, a speed out of range.
    let mut t = reach(15, &[pose_of(&s, &q0, [0.05, 0.0, 0.0])]);
    t.pos_tolerance_m = 2.0;
    n.tick(&ready(seq, T0 + seq * 8 * MS, q0), &[], Some(&t))
        .unwrap();
    seq += 1;
    assert_eq!(
        outcome(&n, 15).reason(),
        shm_types::TaskReason::ToleranceOutOfRange
    );
    let mut t = reach(16, &[pose_of(&s, &q0, [0.05, 0.0, 0.0])]);
    t.speed = 1.5;
    n.tick(&ready(seq, T0 + seq * 8 * MS, q0), &[], Some(&t))
        .unwrap();
    assert_eq!(
        outcome(&n, 16).reason(),
        shm_types::TaskReason::SpeedOutOfRange
    );
    assert_eq!(n.task_status().n_recent, 6);
}

#[test]
fn a_new_task_preempts_the_current_one_and_a_cancel_cancels_it() {
    let s = scene("collision_avoidance");
    let q0 = start_q(&s);
    let mut n = node(&s);
    let a = reach(21, &[pose_of(&s, &q0, [0.1, 0.0, 0.0])]);
    n.tick(&ready(0, T0, q0), &[], Some(&a)).unwrap();
    assert_eq!(outcome(&n, 21).state(), TaskState::Active);
    let scene_task = n.task_status().recent()[0];
    assert_eq!(
        (scene_task.id, scene_task.state()),
        (0, TaskState::Preempted)
    );
    let mut b = reach(22, &[pose_of(&s, &q0, [0.0, 0.1, 0.0])]);
    b.header.stamp_ns = T0;
    n.tick(&following(&n, 1, T0 + 8 * MS), &[], Some(&b))
        .unwrap();
    assert_eq!(outcome(&n, 21).state(), TaskState::Preempted);
    assert_eq!(n.task_status().current.id, 22);
    let mut c = TaskCommand {
        kind: TaskKind::Cancel as u32,
        id: 23,
        ..Default::default()
    };
    c.header.stamp_ns = T0 + 8 * MS;
    n.tick(&following(&n, 2, T0 + 16 * MS), &[], Some(&c))
        .unwrap();
    assert_eq!(outcome(&n, 22).state(), TaskState::Cancelled);
    let cur = n.task_status().current;
    assert_eq!(
        (cur.id, cur.kind(), cur.state()),
        (23, TaskKind::Cancel, TaskState::Active)
    );
}

#[test]
fn a_task_at_the_arms_pose_is_reached_with_its_errors_and_one_out_of_time_fails() {
    let s = scene("collision_avoidance");
    let q0 = start_q(&s);
    let mut n = node(&s);
    let t = reach(31, &[pose_of(&s, &q0, [0.0; 3])]);
    n.tick(&ready(0, T0, q0), &[], Some(&t)).unwrap();
    n.tick(&ready(1, T0 + 8 * MS, q0), &[], None).unwrap();
    let o = outcome(&n, 31);
    assert_eq!(o.state(), TaskState::Reached, "{}", o.detail_str());
    assert!(o.pos_err_m < 1e-6 && o.rot_err_rad < 1e-3, "{o:?}");
    assert_eq!(
        (o.pos_tolerance_m, o.rot_tolerance_rad),
        (0.001, 0.02),
        "the task defaults"
    );

    // 20 cm away with a 50 ms timeout, the state held at rest: it fails by timeout and the node holds.
    let mut t = reach(32, &[pose_of(&s, &q0, [0.2, 0.0, 0.0])]);
    t.timeout_s = 0.05;
    t.header.stamp_ns = T0 + 8 * MS;
    for k in 2..12 {
        n.tick(&ready(k, T0 + k * 8 * MS, q0), &[], (k == 2).then_some(&t))
            .unwrap();
    }
    let o = outcome(&n, 32);
    assert_eq!(
        (o.state(), o.reason()),
        (TaskState::Failed, shm_types::TaskReason::Timeout)
    );
    assert!(
        n.status().pos_err_m < 1e-6,
        "holds where the arm is: {}",
        n.status().pos_err_m
    );
}

#[test]
fn joint_targets_outside_the_limits_are_rejected_and_inside_become_their_pose() {
    let s = scene("collision_avoidance");
    let q0 = start_q(&s);
    let mut n = node(&s);
    let mut t = TaskCommand {
        kind: TaskKind::Joints as u32,
        n_targets: 1,
        id: 41,
        ..Default::default()
    };
    t.header.stamp_ns = T0 - MS;
    t.targets[0] = [9.0, -1.8, 1.75, -1.25, -1.6, 0.0, 0.0];
    n.tick(&ready(0, T0, q0), &[], Some(&t)).unwrap();
    let o = outcome(&n, 41);
    assert_eq!(
        o.reason(),
        shm_types::TaskReason::OutsideJointLimits,
        "{}",
        o.detail_str()
    );
    assert!(o.detail_str().contains("joint 0"), "{}", o.detail_str());
    t.id = 42;
    t.targets[0] = [1.4, -1.8, 1.75, -1.25, -1.6, 0.0, 0.0];
    n.tick(&ready(1, T0 + 8 * MS, q0), &[], Some(&t)).unwrap();
    assert_eq!(outcome(&n, 42).state(), TaskState::Active);
    let want = s
        .robot
        .fk(&[1.4, -1.8, 1.75, -1.25, -1.6, 0.0])
        .tcp_position;
    match n.sequencer().target() {
        Some(task::Target::Pose(p, _)) => assert!((p - want).length() < 1e-9),
        other => panic!("{other:?}"),
    }
}

/// A node heading for the goal of moving_obstacle for 0.5 s with the intruder seen at `at` (250 Hz), then no more
/// frames: (node, the state after the lead-in, its stamp, the last frame's stamp, the frame count).
fn moving_then_mocap_stops(
    cfg: &NodeConfig,
    at: [f64; 3],
) -> (PlannerNode, JointState, u64, u64, u64) {
    let s = scene("moving_obstacle");
    let mut n = PlannerNode::new(&s, cfg).unwrap();
    let q0 = start_q(&s);
    let mut fseq = 0;
    let mut t = T0;
    let mut js = ready(0, t, q0);
    for k in 0..62 {
        let frames: Vec<MocapFrame> = (0..2)
            .map(|i| {
                fseq += 1;
                frame(fseq, t - 4 * MS + i * 4 * MS, "obstacle", at, true)
            })
            .collect();
        let out = n.tick(&js, &frames, None).unwrap();
        assert_eq!(out.kind, SegmentKind::Plan, "tick {k}");
        t += 8 * MS;
        js = following(&n, k + 1, t);
    }
    let speed = js.qd_cmd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(speed > 0.05, "moving before the loss: {speed} rad/s");
    (n, js, t, t - 8 * MS, fseq)
}

fn tcp_of(n: &PlannerNode, q: &[f64; DOF]) -> DVec3 {
    n.planner.world().robot().fk(q).tcp_position
}

#[test]
fn a_lost_body_near_the_arm_is_evaded_as_a_growing_set_then_the_arm_stops_and_holds() {
    let cfg = NodeConfig {
        advance_goals: false,
        ..NodeConfig::default()
    };
    let (mut n, mut js, mut t, last_frame, fseq) = moving_then_mocap_stops(&cfg, INTRUDER_START);
    let timeout = cfg.mocap_timeout_ns;
    let evade = cfg.mocap_loss.evade_ns;
    let body = DVec3::from_array(INTRUDER_START);
    let mut prev = n.last.unwrap();
    let (mut evading_from, mut stop_at) = (None, None);
    let mut d_loss = 0.0;
    for k in 62..500u64 {
        let out = n.tick(&js, &[], None).unwrap();
        let stale = t - last_frame > timeout;
        if !stale {
            assert_eq!(
                out.kind,
                SegmentKind::Plan,
                "tick {k}: within the timeout it plans"
            );
        } else {
            assert_eq!(out.status.mocap_lost, 1);
            assert_eq!(out.status.mocap_lost_body_str(), "obstacle");
            assert_eq!(out.status.mocap_stops, 1, "one loss, however long it lasts");
            match out.kind {
                SegmentKind::MocapEvade => {
                    assert!(
                        stop_at.is_none(),
                        "tick {k}: a stop is held, never left for an evasion"
                    );
                    if evading_from.is_none() {
                        evading_from = Some(t);
                        d_loss = (tcp_of(&n, &js.q) - body).length();
                    }
                    assert!(n.evading_lost_mocap() && !n.holding_for_mocap());
                }
                SegmentKind::MocapLost => {
                    stop_at.get_or_insert(t);
                    assert!(n.holding_for_mocap());
                    let last = out.segment.n as usize - 1;
                    assert_eq!(
                        out.segment.qd[last], [0.0; DOF],
                        "every braking segment ends at rest"
                    );
                }
                SegmentKind::Plan | SegmentKind::Settled => {
                    panic!("tick {k}: a plan that ignores the lost body")
                }
            }
            // Continuous: each segment starts with what the previous one commands at its time of effect.
            let (_, qd, _) = prev.sample(out.segment.t0_ns);
            for j in 0..DOF {
                assert!(
                    (out.segment.qd[0][j] - qd[j]).abs() < 1e-9,
                    "tick {k} joint {j}"
                );
            }
        }
        prev = n.last.unwrap();
        t += 8 * MS;
        js = following(&n, k + 1, t);
    }
    // The set (0.05 m sphere grown at 1.6 m/s since its last sample) reaches the arm before a brake could stop it:
    // the arm evades first, moving away from where the body was.
    let from = evading_from.expect("it evaded the lost body");
    assert!(
        from - last_frame <= timeout + 8 * MS,
        "evading from the loss on"
    );
    let stop = stop_at.expect("it stopped");
    assert!(
        stop - last_frame <= evade + 8 * MS,
        "stopped at the latest at the evasion limit: {} ms after the last frame",
        (stop - last_frame) / MS
    );
    let d_stop = (tcp_of(&n, &js.q) - body).length();
    assert!(
        d_stop > d_loss + 0.05,
        "the TCP moved away from the lost body: {d_loss} m at the loss, {d_stop} m at rest"
    );
    assert!(js.qd_cmd.iter().all(|v| *v == 0.0), "at rest and held");
    // Fresh data: planning again.
    let f = frame(fseq + 1, t - MS, "obstacle", INTRUDER_START, true);
    let out = n.tick(&js, &[f], None).unwrap();
    assert_eq!(out.kind, SegmentKind::Plan);
    assert_eq!(out.status.mocap_lost, 0);
    assert_eq!(out.status.mocap_stops, 1);
    assert!(!n.evading_lost_mocap() && !n.holding_for_mocap());
}

#[test]
fn a_lost_body_that_cannot_reach_the_arm_before_it_is_at_rest_is_a_stop_at_once() {
    // 2.5 m from the TCP: at 1.6 m/s its set cannot reach the arm before the brake has it at rest.
    let cfg = NodeConfig {
        advance_goals: false,
        ..NodeConfig::default()
    };
    let (mut n, mut js, mut t, last_frame, _) = moving_then_mocap_stops(&cfg, [-1.5, 1.6, 0.3]);
    let mut stopped = false;
    for k in 62..200u64 {
        let out = n.tick(&js, &[], None).unwrap();
        if t - last_frame > cfg.mocap_timeout_ns {
            assert_eq!(
                out.kind,
                SegmentKind::MocapLost,
                "tick {k}: braking from the first lost tick"
            );
            stopped = true;
        }
        t += 8 * MS;
        js = following(&n, k + 1, t);
    }
    assert!(
        stopped && js.qd_cmd.iter().all(|v| *v == 0.0),
        "at rest and held"
    );
}

// Settling at the last goal

#[test]
fn at_its_last_goal_the_arm_settles_still_and_plans_again_when_an_obstacle_closes_in() {
    let s = scene("moving_obstacle");
    let cfg = NodeConfig {
        advance_goals: true,
        ..NodeConfig::default()
    };
    let mut n = PlannerNode::new(&s, &cfg).unwrap();
    let q0 = start_q(&s);
    let task = reach(1, &[pose_of(&s, &q0, [0.0, 0.0, 0.0])]);
    let tcp = tcp_of(&n, &q0);
    let (mut t, mut fseq, mut js) = (T0, 0, ready(0, T0, q0));
    let mut body = DVec3::from_array(INTRUDER_START);
    let mut settled_ticks = 0;
    let mut replanned_at = None;
    for k in 0..400u64 {
        // Still for 1 s, then the intruder heads for the TCP at 0.5 m/s.
        if k >= 125 {
            body += (tcp - body).normalize() * 0.5 * 0.008;
        }
        fseq += 1;
        let f = frame(fseq, t - MS, "obstacle", body.to_array(), true);
        let out = n.tick(&js, &[f], (k == 0).then_some(&task)).unwrap();
        if k < 125 {
            if k > 0 {
                assert_eq!(
                    out.kind,
                    SegmentKind::Settled,
                    "tick {k}: at the goal, the world still"
                );
                settled_ticks += 1;
                let seg = &out.segment;
                for i in 0..seg.n as usize {
                    assert_eq!(seg.qd[i], [0.0; DOF], "tick {k}: at rest");
                }
                let (q, _, _) = n.last.unwrap().sample(t + 50 * MS);
                for j in 0..DOF {
                    assert!(
                        (q[j] - q0[j]).abs() < 1e-12,
                        "tick {k} joint {j}: held where it is"
                    );
                }
            }
        } else if out.kind == SegmentKind::Plan {
            replanned_at = Some((k, (body - tcp).length()));
            break;
        } else {
            assert_eq!(out.kind, SegmentKind::Settled, "tick {k}");
        }
        t += 8 * MS;
        js = following(&n, k + 1, t);
    }
    assert_eq!(settled_ticks, 124);
    let (k, d) = replanned_at.expect("the arm plans again as the intruder closes in");
    // Radius 0.05 m, padding 0.02 m: the barrier hands over to the CEM well before the body reaches the TCP's
    // safety distance (the TCP is not the only link, so only a bound: it must not wait until contact).
    assert!(d > 0.1, "tick {k}: planning again only {d} m from the TCP");
    eprintln!("the CEM took over at tick {k}, the intruder {d:.3} m from the TCP");
}

// Speed scaling

/// The largest |qd| of each joint over a segment's points.
fn segment_speed(seg: &VelocitySegment) -> [f64; DOF] {
    let mut m = [0.0f64; DOF];
    for qd in &seg.qd[..seg.n as usize] {
        for j in 0..DOF {
            m[j] = m[j].max(qd[j].abs());
        }
    }
    m
}

#[test]
fn a_slower_task_keeps_every_joint_under_its_fraction_and_a_preempting_one_slows_the_arm_without_speeding_it_up()
 {
    let s = scene("collision_avoidance");
    let q0 = start_q(&s);
    let mut n = node(&s);
    let full = *n.planner().full_speed();
    let slow = |id, d| {
        let mut t = reach(id, &[pose_of(&s, &q0, d)]);
        t.speed = 0.25;
        t
    };
    // From rest: 20 cm at a quarter of the joint speed limits, every segment within the cap, the goal reached.
    let t = slow(41, [0.2, 0.0, 0.0]);
    let mut js = ready(0, T0, q0);
    let mut fastest = [0.0f64; DOF];
    let mut k = 0u64;
    while n.sequencer().index() == 0 && k < 2000 {
        let out = n.tick(&js, &[], (k == 0).then_some(&t)).unwrap();
        let v = segment_speed(&out.segment);
        for j in 0..DOF {
            assert!(
                v[j] <= 0.25 * full[j] * (1.0 + 1e-6),
                "tick {k} joint {j}: {} rad/s",
                v[j]
            );
            fastest[j] = fastest[j].max(v[j] / full[j]);
        }
        k += 1;
        js = following(&n, k, T0 + k * 8 * MS);
    }
    assert_eq!(
        outcome(&n, 41).state(),
        TaskState::Reached,
        "at a quarter speed, in {k} ticks"
    );
    let top = fastest.iter().fold(0.0f64, |a, b| a.max(*b));
    assert!(
        top > 0.2,
        "the cap was used, not a slow crawl: {top} of the limit"
    );

    // Full speed back, then the quarter-speed task preempts it mid-motion: no joint ever faster than at the
    // preemption, and the arm under the cap within a few seconds, then staying there.
    let back = reach(42, &[pose_of(&s, &q0, [0.0, 0.0, 0.0])]);
    let mut at_preemption: Option<[f64; DOF]> = None;
    let mut preempting = false;
    let mut under_cap_at = None;
    let t2 = {
        let mut t = slow(43, [0.2, 0.0, 0.05]);
        t.header.stamp_ns = T0;
        t
    };
    for i in 0..1500u64 {
        let cmd = match (i, at_preemption) {
            (0, _) => Some(&back),
            (_, None) if js.qd_cmd.iter().zip(&full).any(|(v, f)| v.abs() > 0.5 * f) => {
                preempting = true;
                Some(&t2)
            }
            _ => None,
        };
        let out = n.tick(&js, &[], cmd).unwrap();
        let v = segment_speed(&out.segment);
        if std::mem::take(&mut preempting) {
            // The speed at the time the first slow segment takes effect (where it starts).
            at_preemption = Some(out.segment.qd[0].map(f64::abs));
        }
        if let Some(v0) = at_preemption {
            for j in 0..DOF {
                let bound = v0[j].max(0.25 * full[j]) * (1.0 + 1e-6) + 1e-9;
                assert!(v[j] <= bound, "tick {i} joint {j}: {} over {bound}", v[j]);
            }
            let under = (0..DOF).all(|j| v[j] <= 0.25 * full[j] * (1.0 + 1e-6));
            match under_cap_at {
                None if under => under_cap_at = Some(i),
                Some(_) => assert!(under, "tick {i}: above the cap again: {v:?}"),
                None => {}
            }
        }
        k += 1;
        js = following(&n, k, T0 + k * 8 * MS);
        if n.task_status()
            .find(43)
            .is_some_and(|o| o.state() == TaskState::Reached)
        {
            break;
        }
    }
    assert!(
        at_preemption.is_some(),
        "the full-speed task got above half speed"
    );
    assert!(under_cap_at.is_some(), "the arm came down to the cap");
    assert_eq!(outcome(&n, 43).state(), TaskState::Reached);
    eprintln!(
        "preempted at {:?} rad/s, under the cap {} ticks later",
        at_preemption.unwrap(),
        under_cap_at.unwrap()
    );
}

// Mocap-triggered ticks

#[test]
fn a_mocap_frame_that_moves_the_obstacle_into_the_followed_plan_starts_a_tick_at_once_and_one_that_does_not_only_folds()
 {
    let s = scene("moving_obstacle");
    let mut n = node(&s);
    let q0 = start_q(&s);
    let far = [1.2, 1.2, 1.5];
    let mut t = T0;
    let mut f = frame(1, t - MS, "obstacle", far, true);
    n.tick(&ready(0, t, q0), &[f], None).unwrap();
    let mut js = ready(0, t, q0);
    for k in 1..20u64 {
        t += 8 * MS;
        js = following(&n, k, t);
        f = frame(k + 1, t - MS, "obstacle", far, true);
        n.tick(&js, &[f], None).unwrap();
    }
    let mut out = NodeTick {
        segment: VelocitySegment::default(),
        status: PlannerStatus::default(),
        kind: SegmentKind::Plan,
    };
    let before = n.last.unwrap();

    // Stamped after the state, far from the arm: folded at once, no tick.
    let quiet = frame(30, t + 2 * MS, "obstacle", [1.2, 1.19, 1.5], true);
    assert!(!n.react_into(&quiet, &mut out).unwrap());
    assert!((intruder_pose(&n) - DVec3::new(1.2, 1.19, 1.5)).length() < 1e-12);
    assert_eq!(n.last.unwrap().seq, before.seq, "nothing published");
    assert_eq!(n.mocap_ticks(), 0);

    // On the TCP: a tick now, from the newest state, at the frame's stamp.
    let tcp = tcp_of(&n, &js.q);
    let t_m = t + 3 * MS;
    let hit = frame(31, t_m, "obstacle", tcp.to_array(), true);
    assert!(n.react_into(&hit, &mut out).unwrap());
    assert_eq!(n.mocap_ticks(), 1);
    let seg = out.segment;
    assert_eq!(seg.header.seq, before.seq + 1);
    assert_eq!(
        seg.planned_from, js.header.seq,
        "planned from the newest state"
    );
    assert_eq!(seg.planned_from_stamp_ns, js.header.stamp_ns);
    assert_eq!(
        seg.t0_ns,
        t_m + n.config().lead_ns,
        "takes effect a lead after the frame"
    );
    assert_eq!(seg.mocap_seq, mocap_tag(&hit));
    assert!(seg.validate().is_ok());
    // It starts where the followed plan is then: continuous commands.
    let (_, qd_then, _) = before.sample(seg.t0_ns);
    for j in 0..DOF {
        assert!(
            (seg.qd[0][j] - qd_then[j]).abs() < 1e-9,
            "joint {j}: starts at {} where the followed plan commands {}",
            seg.qd[0][j],
            qd_then[j]
        );
    }

    // The next state still reports the segment before (the servo takes the new one at its next tick): the plan
    // continues from the newest segment, not from the one the state names.
    let reacted = n.last.unwrap();
    t += 8 * MS;
    let mut next = ready(20, t, js.q);
    let (q_b, qd_b, qdd_b) = before.sample(t);
    next.q = q_b;
    next.qd = qd_b;
    next.qd_cmd = qd_b;
    next.qdd_cmd = qdd_b;
    next.segment_seq = before.seq;
    next.servo_state = ServoState::Following as u32;
    let b = n.tick(&next, &[], None).unwrap();
    let (_, qd_new, _) = reacted.sample(t + n.config().lead_ns);
    for j in 0..DOF {
        assert!(
            (b.segment.qd[0][j] - qd_new[j]).abs() < 1e-9,
            "joint {j}: the next plan starts at {} where the reacting segment commands {}",
            b.segment.qd[0][j],
            qd_new[j]
        );
    }
}

#[test]
fn no_mocap_tick_before_the_first_state_or_while_the_servo_does_not_follow() {
    let s = scene("moving_obstacle");
    let mut n = node(&s);
    let q0 = start_q(&s);
    let mut out = NodeTick {
        segment: VelocitySegment::default(),
        status: PlannerStatus::default(),
        kind: SegmentKind::Plan,
    };
    let tcp = tcp_of(&n, &q0);
    let hit = frame(1, T0, "obstacle", tcp.to_array(), true);
    assert!(
        !n.react_into(&hit, &mut out).unwrap(),
        "no state yet: nothing to plan from"
    );
    n.tick(&ready(0, T0 + MS, q0), &[], None).unwrap();
    let hit = frame(2, T0 + 3 * MS, "obstacle", tcp.to_array(), true);
    assert!(
        !n.react_into(&hit, &mut out).unwrap(),
        "the servo is Ready, not following: the next state's tick plans"
    );
    assert_eq!(n.mocap_ticks(), 0);
}

/// (q, qd) of plan `p` at `t` as the servo samples a segment (before its start, extrapolated back).
fn servo_sample(p: &LastPlan, t: u64) -> ([f64; DOF], [f64; DOF]) {
    let (q, qd, _) = p.sample(t);
    (q, qd)
}

#[test]
fn with_mocap_ticks_between_states_a_servo_that_takes_the_newest_segment_moves_on_without_a_jump() {
    let s = scene("moving_obstacle");
    let mut n = node(&s);
    let q0 = start_q(&s);
    let mut out = NodeTick {
        segment: VelocitySegment::default(),
        status: PlannerStatus::default(),
        kind: SegmentKind::Plan,
    };
    // The intruder sweeps through in front of the arm at 0.5 m/s, a frame every 4 ms; the servo ticks every 8 ms
    // and takes the newest segment; each state's tick comes after the servo's.
    let mut body = DVec3::new(0.55, -0.9, 0.35);
    let (mut t, mut fseq) = (T0, 0u64);
    n.tick(
        &ready(0, t, q0),
        &[frame(0, t - MS, "obstacle", body.to_array(), true)],
        None,
    )
    .unwrap();
    let mut followed = n.last.unwrap();
    let mut worst = 0.0f64;
    for k in 1..300u64 {
        // Two frames in this servo period, each perhaps starting a tick.
        for off in [2 * MS, 6 * MS] {
            body.y += 0.5 * 0.004;
            fseq += 1;
            n.react_into(
                &frame(fseq, t + off, "obstacle", body.to_array(), true),
                &mut out,
            )
            .unwrap();
        }
        t += 8 * MS;
        // The servo's tick: it switches to the newest segment; where it was going and where that one says must agree.
        let newest = n.last.unwrap();
        let (q_was, _) = servo_sample(&followed, t);
        if newest.seq != followed.seq {
            let (q_new, _) = servo_sample(&newest, t);
            for j in 0..DOF {
                worst = worst.max((q_new[j] - q_was[j]).abs());
            }
            followed = newest;
        }
        let (q, qd) = servo_sample(&followed, t);
        let mut js = ready(k, t, q);
        js.qd = qd;
        js.qd_cmd = qd;
        js.segment_seq = followed.seq;
        js.servo_state = ServoState::Following as u32;
        n.tick(&js, &[], None).unwrap();
    }
    assert!(n.mocap_ticks() > 0, "the sweep started ticks");
    eprintln!(
        "{} mocap ticks; largest jump {worst:.2e} rad",
        n.mocap_ticks()
    );
    assert!(
        worst < 1e-3,
        "the newest segment jumps {worst} rad from the followed one"
    );
}
