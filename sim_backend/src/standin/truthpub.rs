//! Publishing the truth: every controller cycle's [`Snapshot`] as a [`WorldTruth`] frame on `urcem/truth`, from a
//! thread of its own (the tick never waits for shared memory), so a run's verdicts can come from the simulated world.

use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use shm_types::clock::monotonic_ns;
use shm_types::ipc::Domain;
use shm_types::{
    CONTACT_OBSTACLE, CONTACT_PUSHABLE, CONTACT_SELF, MAX_BODIES, NO_BODY, StopCauseCode,
    TruthBody, TruthBodyKind, WorldTruth, name_to_bytes,
};
use tracing::{info, warn};

use super::arm::StopCause;
use super::controller::Snapshot;
use super::sim::Shared;
use crate::world::truth::FAR;

/// The frame of one controller cycle.
pub fn frame(s: &Snapshot) -> WorldTruth {
    let mut f = WorldTruth::default();
    f.header.stamp_ns = monotonic_ns();
    f.header.source_stamp_ns = s.time_ns;
    f.step = s.tick;
    f.q = s.q_true;
    f.qd = s.qd_true;
    f.safety_mode = s.safety_mode;
    f.robot_mode = s.robot_mode;
    f.protective_stops = s.protective_stops.min(u32::MAX as u64) as u32;
    f.min_clearance_m = FAR;
    f.min_self_clearance_m = FAR;
    f.min_pushable_clearance_m = FAR;
    f.nearest_body = NO_BODY;
    f.stop_body = NO_BODY;
    if let Some(t) = &s.truth {
        let n = t.bodies.len().min(MAX_BODIES);
        f.n_bodies = n as u32;
        for (slot, (b, name)) in f
            .bodies
            .iter_mut()
            .zip(t.bodies.iter().zip(t.body_names.iter()))
            .take(n)
        {
            let q = b.pose.quat();
            *slot = TruthBody {
                kind: if b.obstacle {
                    TruthBodyKind::Obstacle
                } else {
                    TruthBodyKind::Pushable
                } as u32,
                index: b.index as u32,
                name: name_to_bytes(name),
                pos: b.pose.pos.to_array(),
                quat: [q.w, q.x, q.y, q.z],
                vel: b.vel.to_array(),
                clearance_m: b.clearance,
            };
        }
        if let Some(o) = t.report.obstacle {
            f.min_clearance_m = o.distance;
            f.nearest_body = if o.other < n { o.other as i32 } else { NO_BODY };
            f.nearest_part = name_to_bytes(&t.part_names[o.part]);
            if o.distance < 0.0 {
                f.contact |= CONTACT_OBSTACLE;
            }
        }
        if let Some(c) = t.report.self_contact {
            f.min_self_clearance_m = c.distance;
            f.self_parts = [
                name_to_bytes(&t.part_names[c.part]),
                name_to_bytes(&t.part_names[c.other]),
            ];
            if c.distance < 0.0 {
                f.contact |= CONTACT_SELF;
            }
        }
        if let Some(p) = t.report.pushable {
            f.min_pushable_clearance_m = p.distance;
            if p.distance < 0.0 {
                f.contact |= CONTACT_PUSHABLE;
            }
        }
    }
    if let Some(g) = &s.gripper {
        // the parts follow the scene's bodies, as bodies of kind Part (no clearance measured: 1 m)
        let first = f.n_bodies as usize;
        let n = g.parts.len().min(MAX_BODIES - first);
        for (k, (slot, (name, pose))) in f.bodies[first..]
            .iter_mut()
            .zip(g.parts.iter())
            .take(n)
            .enumerate()
        {
            let q = pose.quat();
            *slot = TruthBody {
                kind: TruthBodyKind::Part as u32,
                index: k as u32,
                name: name_to_bytes(name),
                pos: pose.pos.to_array(),
                quat: [q.w, q.x, q.y, q.z],
                vel: [0.0; 3],
                clearance_m: FAR,
            };
        }
        f.n_bodies = (first + n) as u32;
        f.gripper_present = 1;
        f.gripper_opening_m = g.opening_m;
        f.gripper_sta = g.sta as u32;
        f.gripper_pos = g.pos as u32;
        f.gripper_obj = g.obj as u32;
        f.held_body = match g.held {
            Some(i) if i < n => (first + i) as i32,
            _ => NO_BODY,
        };
    } else {
        f.held_body = NO_BODY;
    }
    if let Some((cause, at)) = &s.last_stop {
        f.stop_time_ns = *at;
        f.stop_cause = match cause {
            StopCause::JointPositionLimit { .. } => StopCauseCode::JointPositionLimit,
            StopCause::JointSpeedLimit { .. } => StopCauseCode::JointSpeedLimit,
            StopCause::Program { .. } => StopCauseCode::Other,
            StopCause::Collision { pair, distance } => {
                f.stop_distance_m = *distance;
                if pair.ends_with("(self)") {
                    StopCauseCode::SelfCollision
                } else {
                    // which body: the one named in the pair ("part vs obstacle 'name'")
                    f.stop_body = f
                        .bodies()
                        .iter()
                        .position(|b| pair.ends_with(&format!("'{}'", b.name_str())))
                        .map_or(NO_BODY, |i| i as i32);
                    StopCauseCode::Collision
                }
            }
        } as u32;
    }
    f
}

/// Starts the publisher thread: it opens `urcem/truth` in `domain` and publishes every cycle the tick produces
/// until shutdown. An error opening the service is returned at once.
pub fn spawn(shared: Arc<Shared>, domain: &str) -> anyhow::Result<JoinHandle<()>> {
    let domain = domain.to_string();
    let (tx, rx) = std::sync::mpsc::channel::<Result<(), String>>();
    let h = std::thread::Builder::new()
        .name("urcem-sim-truth".into())
        .spawn(move || {
            let open = || -> Result<_, shm_types::ipc::IpcError> {
                let d = Domain::new(&domain)?;
                let node = d.node("urcem-sim-truth")?;
                let p = node.publisher::<WorldTruth>()?;
                Ok((node, p))
            };
            let (_node, mut publisher) = match open() {
                Ok(x) => {
                    let _ = tx.send(Ok(()));
                    x
                }
                Err(e) => {
                    let _ = tx.send(Err(e.to_string()));
                    return;
                }
            };
            info!(domain = %domain, "publishing the truth on urcem/truth");
            let mut last_tick = shared.latest().tick;
            let mut buf = Vec::new();
            let mut failures = 0u64;
            while !shared.is_shutdown() {
                buf.clear();
                shared.wait_newer(last_tick, Duration::from_millis(100), &mut buf);
                for s in &buf {
                    last_tick = last_tick.max(s.tick);
                    if let Err(e) = publisher.publish(&frame(s)) {
                        failures += 1;
                        if failures == 1 || failures.is_power_of_two() {
                            warn!(error = %e, failures, "publishing WorldTruth failed");
                        }
                    }
                }
            }
        })?;
    match rx.recv_timeout(Duration::from_secs(10)) {
        Ok(Ok(())) => Ok(h),
        Ok(Err(e)) => anyhow::bail!("opening urcem/truth: {e}"),
        Err(_) => anyhow::bail!("opening urcem/truth: no answer within 10 s"),
    }
}
