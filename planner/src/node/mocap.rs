//! Mocap bodies into the world model: obstacle poses, validity and predicted motion, pushable positions, and which
//! tracked obstacles are lost (their stream stale past the timeout, or never seen).

use glam::{DQuat, DVec3};
use shm_types::{BodyRole, MocapFrame};
use sim_backend::world::{Iso, MocapLoss, Scene};

use crate::Planner;
use crate::prediction::{Prediction, Track};

/// One obstacle that follows a mocap body.
#[derive(Debug, Clone)]
struct ObstacleLink {
    obstacle: usize,
    body: String,
    /// What losing its stream does (the scene's `on_mocap_loss`).
    policy: MocapLoss,
    /// The last valid sample and the velocity fit (restarted when the body is lost).
    track: Track,
    /// Whether the world model currently has this obstacle valid (not inflated).
    valid: bool,
    /// Measurement time of the newest valid sample (CLOCK_MONOTONIC ns), never reset: staleness is judged on it.
    last_valid_ns: Option<u64>,
    /// Whether the last [`MocapLinks::expire`] found the stream lost (for logging transitions only).
    lost: bool,
}

/// What [`MocapLinks::expire`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MocapHealth {
    /// Linked obstacles the world model holds as invalid (inflated).
    pub invalid: u32,
    /// Linked obstacles with `on_mocap_loss = "stop"` whose stream is lost: the arm must come to rest.
    pub lost: u32,
    /// Of those, the ones that had been seen (a stream that went away, not one that has not started).
    pub lost_seen: u32,
    /// Index (in [`MocapLinks`] order) of the first lost one.
    first_lost: Option<usize>,
}

/// Obstacles and pushables of the scene that follow a mocap body.
#[derive(Debug, Clone)]
pub struct MocapLinks {
    obstacles: Vec<ObstacleLink>,
    /// (pushable index, body name)
    pushables: Vec<(usize, String)>,
    prediction: Prediction,
}

impl MocapLinks {
    /// The scene's links. Every linked obstacle starts invalid (inflated) and, unless the scene lets it inflate,
    /// lost until its body has been seen: conservative (a planner that never saw an obstacle does not move).
    pub fn new(scene: &Scene, planner: &mut Planner, prediction: Prediction) -> Self {
        let obstacles: Vec<ObstacleLink> = scene
            .obstacles
            .iter()
            .enumerate()
            .filter_map(|(i, o)| {
                o.mocap_body.clone().map(|body| ObstacleLink {
                    obstacle: i,
                    body,
                    policy: o.on_mocap_loss,
                    track: Track::default(),
                    valid: false,
                    last_valid_ns: None,
                    lost: false,
                })
            })
            .collect();
        for l in &obstacles {
            planner.world_mut().set_obstacle_valid(l.obstacle, false);
        }
        let pushables = scene
            .pushables
            .iter()
            .enumerate()
            .filter_map(|(i, p)| p.mocap_body.clone().map(|b| (i, b)))
            .collect();
        Self {
            obstacles,
            pushables,
            prediction,
        }
    }

    /// Folds a mocap frame into the world model: poses of valid bodies, invalid ones inflated, velocities filtered.
    pub fn apply(&mut self, planner: &mut Planner, m: &MocapFrame) {
        for b in m.bodies() {
            let name = b.name_str();
            let pos = DVec3::from_array(b.pos);
            let quat = DQuat::from_xyzw(b.quat[1], b.quat[2], b.quat[3], b.quat[0]);
            let measured = m.header.stamp_ns.saturating_sub(b.age_ns);
            if let Some(link) = self.obstacles.iter_mut().find(|l| l.body == name) {
                let world = planner.world_mut();
                if b.is_valid() && b.role != BodyRole::Goal as u32 {
                    // The velocity is timed on the mocap system's clock (its exposure time, by the same age),
                    // which receive jitter does not disturb; a source without one is timed on receipt.
                    let clock = match m.header.source_stamp_ns {
                        0 => measured,
                        s => s.saturating_sub(b.age_ns),
                    };
                    if !link
                        .track
                        .update_timed(measured, clock, pos, &self.prediction)
                    {
                        continue; // the same sample again, or an older one
                    }
                    link.last_valid_ns =
                        Some(link.last_valid_ns.map_or(measured, |t| t.max(measured)));
                    world.set_obstacle_pose(
                        link.obstacle,
                        &Iso::from_pos_quat(pos, quat.normalize()),
                    );
                    if !link.valid {
                        world.set_obstacle_valid(link.obstacle, true);
                        link.valid = true;
                    }
                } else if link.valid {
                    world.set_obstacle_valid(link.obstacle, false);
                    link.valid = false;
                    // Lost: its motion is unknown from here (the inflation covers it); restart the estimate.
                    link.track.reset();
                }
            }
            if let Some(p) = self.pushables.iter().find(|l| l.1 == name)
                && b.is_valid()
            {
                planner.world_mut().set_pushable(p.0, pos);
            }
        }
    }

    /// Judges every linked obstacle at `now` (ns): one whose body has had no valid sample within `timeout_ns` is
    /// marked invalid (inflated, static), and counted as lost unless the scene lets it inflate and continue.
    pub fn expire(&mut self, planner: &mut Planner, now: u64, timeout_ns: u64) -> MocapHealth {
        let mut h = MocapHealth::default();
        for (k, link) in self.obstacles.iter_mut().enumerate() {
            let fresh = link
                .last_valid_ns
                .is_some_and(|t| now.saturating_sub(t) <= timeout_ns);
            if link.valid && !fresh {
                if link.policy == MocapLoss::Inflate {
                    tracing::warn!(
                        obstacle = link.obstacle, body = %link.body,
                        "mocap body stale: treating its obstacle as invalid (inflated), as the scene allows"
                    );
                }
                planner.world_mut().set_obstacle_valid(link.obstacle, false);
                link.valid = false;
                link.track.reset();
            }
            let lost = !fresh && link.policy == MocapLoss::Stop;
            if lost != link.lost {
                match (lost, link.last_valid_ns) {
                    (true, None) => tracing::info!(
                        obstacle = link.obstacle, body = %link.body,
                        "mocap body not seen yet: holding the arm at rest until it is"
                    ),
                    (true, Some(t)) => tracing::warn!(
                        obstacle = link.obstacle, body = %link.body,
                        stale_ms = now.saturating_sub(t) as f64 * 1e-6,
                        "mocap body lost: bringing the arm to rest until it returns"
                    ),
                    (false, _) => tracing::info!(
                        obstacle = link.obstacle, body = %link.body, "mocap body back: planning again"
                    ),
                }
                link.lost = lost;
            }
            if lost {
                h.lost += 1;
                h.lost_seen += u32::from(link.last_valid_ns.is_some());
                h.first_lost.get_or_insert(k);
            }
            h.invalid += u32::from(!link.valid);
        }
        h
    }

    /// Mocap body name of the first lost obstacle of `h`.
    pub fn lost_body(&self, h: &MocapHealth) -> Option<&str> {
        h.first_lost.map(|k| self.obstacles[k].body.as_str())
    }

    /// Sets each obstacle's predicted motion for a plan whose segment takes effect at `t_eff` (ns) on a grid of
    /// step `dt` (s), grid point k at `t_eff + (k + 1)·dt`.
    pub fn predict(&self, planner: &mut Planner, t_eff: u64, dt: f64) {
        for link in &self.obstacles {
            let world = planner.world_mut();
            match link.track.last() {
                Some((t, _)) if self.prediction.enabled && link.valid => {
                    let ahead = t_eff.saturating_sub(t) as f64 * 1e-9;
                    let v = link.track.predicted(&self.prediction);
                    world.set_obstacle_motion(link.obstacle, v, ahead + dt, dt);
                }
                _ => {
                    world.clear_obstacle_motion(link.obstacle);
                }
            }
        }
    }
}

/// A mocap frame that reports every tracked obstacle and pushable of `scene` valid at its scene pose, measured at
/// `stamp_ns` (for benchmarks and tests that drive a node without a mocap system; `header.seq` is `seq`).
pub fn scene_frame(scene: &Scene, seq: u64, stamp_ns: u64) -> MocapFrame {
    let mut f = MocapFrame::default();
    f.header.seq = seq;
    f.header.stamp_ns = stamp_ns;
    let obstacles = scene.obstacles.iter().filter_map(|o| {
        o.mocap_body
            .as_deref()
            .map(|n| (n, BodyRole::Obstacle, o.pose.pos, o.pose.quat()))
    });
    let pushables = scene.pushables.iter().filter_map(|p| {
        p.mocap_body
            .as_deref()
            .map(|n| (n, BodyRole::Pushable, p.position, DQuat::IDENTITY))
    });
    let mut n = 0;
    for ((name, role, pos, q), slot) in obstacles.chain(pushables).zip(f.bodies.iter_mut()) {
        slot.set_name(name);
        slot.role = role as u32;
        slot.flags = shm_types::BODY_VALID;
        slot.pos = pos.to_array();
        slot.quat = [q.w, q.x, q.y, q.z];
        slot.age_ns = 0;
        n += 1;
    }
    f.n_bodies = n;
    f
}
