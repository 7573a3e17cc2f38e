//! The tick allocates nothing: a counting global allocator over 10 000 ticks with segments arriving, being sampled,
//! finished, rejected (stale, invalid, not fresh), the arm going off plan, the ramp, robot-mode gating, connection
//! loss, implausible state (a jump, a frozen q), latched faults, operator acknowledgements and an operator stop. This file is its own test binary so no other test's allocations are counted.

use drivers::rtde::codes::{RobotModeCode, RuntimeState, SafetyModeCode};
use rt_loop::filter::Limits;
use rt_loop::{RobotState, Servo, TickConfig, TickInput, TickOutput};
use shm_types::{DOF, Frame, OperatorCommand, OperatorKind, ServoState, VelocitySegment};
use test_support::alloc::{Counting, count_on_this_thread};

#[global_allocator]
static GLOBAL: Counting = Counting::new();

const PERIOD: u64 = 8_000_000;

fn cfg() -> TickConfig {
    TickConfig::new(
        PERIOD,
        Limits {
            v_max: [1.0; DOF],
            a_max: [2.0; DOF],
            j_max: [40.0; DOF],
            q_min: [-3.0; DOF],
            q_max: [3.0; DOF],
        },
    )
}

/// Fills `seg` (already allocated) with a rest-to-rest plan from `q0` planned at `planned_from`.
fn plan(seg: &mut VelocitySegment, q0: &[f64; DOF], qd0: &[f64; DOF], now: u64, planned_from: u64) {
    let n = 41;
    let t_total = 1.2;
    let h = t_total / (n - 1) as f64;
    seg.n = n as u32;
    seg.dt_ns = (h * 1e9) as u64;
    seg.t0_ns = now;
    seg.planned_from_stamp_ns = planned_from;
    seg.header.seq += 1;
    seg.header.layout = VelocitySegment::LAYOUT;
    // Linear fall from the current velocity to zero over the first half (continuous), then a small bump.
    let w = std::f64::consts::PI / t_total;
    for k in 0..n {
        let t = k as f64 * h;
        for j in 0..DOF {
            let fall = qd0[j] * (1.0 - (t / 0.6).min(1.0));
            let bump = 0.3 * (w * t).sin().powi(2);
            seg.qd[k][j] = if k + 1 == n { 0.0 } else { fall + bump };
            seg.qdd[k][j] = 0.0; // let the sampler derive slopes (exercises that path too)
            let fall_q = if t < 0.6 {
                qd0[j] * (t - t * t / 1.2)
            } else {
                qd0[j] * 0.3
            };
            seg.q[k][j] = q0[j] + fall_q + 0.3 * (t / 2.0 - (2.0 * w * t).sin() / (4.0 * w));
        }
    }
}

#[test]
fn ten_thousand_ticks_allocate_nothing() {
    let mut servo = Servo::new(cfg());
    let mut out = TickOutput::default();
    let mut seg = Box::new(VelocitySegment::zeroed());
    let mut robot = RobotState {
        robot_mode: RobotModeCode::Running as i32,
        safety_mode: SafetyModeCode::Normal as i32,
        runtime_state: RuntimeState::Playing as i32,
        connected: true,
        ..RobotState::default()
    };
    let mut op = Box::new(OperatorCommand::zeroed());
    op.header.layout = OperatorCommand::LAYOUT;
    let mut frozen: Option<[f64; DOF]> = None;
    let mut now = 1_000_000_000u64;
    let mut seen = [0u64; 6];
    let mut accepted = 0u64;
    let mut rejected = 0u64;
    let mut acks = 0u64;

    count_on_this_thread(true);
    for i in 0..10_000u64 {
        robot.received_ns = now;
        robot.controller_time_ns = now;
        let phase = i % 1000;
        // Events of the scenario, every 1000 ticks: fresh segments at 40 Hz for 300 ticks, then silence (finish
        // the last one), stale ones, an invalid one, a plan the arm drifts off, a protective stop, a dropped
        // connection, a NaN, a jump and a frozen q, each fault acknowledged once its cause is gone, and an
        // operator stop.
        let mut send = false;
        let mut ack = None;
        match phase {
            0..=300 if phase % 3 == 0 => {
                plan(
                    &mut seg,
                    &robot.q,
                    &servo.command_state().qd,
                    now,
                    now - 2_000_000,
                );
                send = true;
            }
            400..=450 if phase % 5 == 0 => {
                plan(
                    &mut seg,
                    &robot.q,
                    &servo.command_state().qd,
                    now,
                    now - 80_000_000,
                );
                send = true;
            }
            500 => {
                plan(&mut seg, &robot.q, &servo.command_state().qd, now, now);
                send = true;
            }
            510 => {
                // Positions that do not follow from the velocities: the arm drifts off the plan.
                plan(&mut seg, &robot.q, &servo.command_state().qd, now, now);
                let q0 = robot.q;
                seg.q.iter_mut().for_each(|r| *r = q0);
                send = true;
            }
            530 => {
                plan(&mut seg, &robot.q, &servo.command_state().qd, now, now);
                seg.qd[5][2] = 5.0;
                send = true;
            }
            575 => ack = Some(OperatorKind::Stop),
            590 => ack = Some(OperatorKind::Ack),
            600 => robot.safety_mode = SafetyModeCode::ProtectiveStop as i32,
            610 => ack = Some(OperatorKind::Ack), // pending: waits for the unlock
            650 => robot.safety_mode = SafetyModeCode::Normal as i32,
            700 => robot.connected = false,
            720 => robot.connected = true,
            740 => ack = Some(OperatorKind::Ack),
            800 => robot.qd[0] = f64::NAN,
            801 => robot.qd[0] = 0.0,
            820 => ack = Some(OperatorKind::Ack),
            850 => robot.q[2] += 0.1,
            900 => ack = Some(OperatorKind::Ack),
            905 => {
                plan(&mut seg, &robot.q, &servo.command_state().qd, now, now);
                send = true;
                frozen = Some(robot.q);
            }
            950 => frozen = None,
            990 => ack = Some(OperatorKind::Ack),
            _ => {}
        }
        if let Some(k) = ack {
            op.kind = k as u32;
            op.token = i + 1;
            op.header.stamp_ns = now;
        }
        let true_q = robot.q;
        if let Some(f) = frozen {
            robot.q = f;
        }
        let input = TickInput {
            now_ns: now,
            robot,
            newest_segment: if send { Some(&*seg) } else { None },
            operator: if ack.is_some() { Some(&*op) } else { None },
        };
        servo.tick(&input, &mut out);
        seen[servo.state() as usize] += 1;
        accepted += out.accepted.is_some() as u64;
        rejected += out.rejected.is_some() as u64;
        acks += out.operator.is_some() as u64;
        // The arm does what it is told.
        robot.q = true_q;
        for j in 0..DOF {
            let v = if out.command.mode == rt_loop::CommandMode::Follow {
                out.command.qd[j]
            } else {
                0.0
            };
            let v_old = if robot.qd[j].is_finite() {
                robot.qd[j]
            } else {
                0.0
            };
            if robot.qd[j].is_finite() {
                robot.qd[j] = v;
            }
            robot.q[j] += 0.5 * (v_old + v) * 0.008;
        }
        now += PERIOD;
    }
    count_on_this_thread(false);

    assert_eq!(GLOBAL.allocs(), 0, "allocations in the tick");
    assert_eq!(GLOBAL.deallocs(), 0, "deallocations in the tick");
    // The scenario really exercised every path.
    for s in [
        ServoState::Ready,
        ServoState::Following,
        ServoState::Stopping,
        ServoState::Stopped,
        ServoState::Faulted,
    ] {
        assert!(seen[s as usize] > 0, "state {s:?} never visited: {seen:?}");
    }
    assert!(accepted > 500, "accepted {accepted}");
    assert!(rejected > 50, "rejected {rejected}");
    assert!(out.status.segments_stale > 0 && out.status.segments_invalid > 0);
    assert!(out.status.off_plan > 0 && out.status.watchdog_trips > 0);
    assert!(acks >= 60, "operator commands handled: {acks}");
    assert!(
        out.status.faults >= 40,
        "faults latched: {}",
        out.status.faults
    );
    assert!(
        out.status.acks >= 40,
        "faults acknowledged: {}",
        out.status.acks
    );
}
