//! Mocap bodies into the world model: obstacle poses, validity and predicted motion, pushable positions, and which
//! tracked obstacles are lost (their stream stale past the timeout, or never seen).
//!
//! A lost body that had been seen is not forgotten: the world model keeps it as the set of where it can be
//! ([`LossRule`]): its last pose swept along its last velocity estimate and grown at a bounded speed since its last
//! sample, so the planner can move the arm out of that set instead of stopping in the body's way.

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
    /// The velocity estimate at the newest valid sample (m/s, through the deadband and clamp), kept when the
    /// estimate is reset: the lost body's reachable set is swept along it.
    last_v: DVec3,
}

/// What the planner assumes of a tracked body whose stream is lost (the planner config's `mocap_loss_*` keys).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossRule {
    /// The speed bound of a lost body, m/s: its set grows at this speed in every direction since its last sample,
    /// and its last velocity estimate is capped at it. Default 1.6 m/s, the walking speed ISO 13855 (safety
    /// distances, §6) assumes for approaching bodies of unknown kind.
    pub speed_max: f64,
    /// How long after its last sample a lost body's set is planned around, ns; past it (the set then covers the
    /// whole workspace many times over) the arm is braked to rest and held, as it is at once for a body never
    /// seen. 0: every loss is a stop.
    pub evade_ns: u64,
}

impl Default for LossRule {
    /// 1.6 m/s (ISO 13855), evading for up to 2 s after the last sample.
    fn default() -> Self {
        Self {
            speed_max: 1.6,
            evade_ns: 2_000_000_000,
        }
    }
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
    /// Of the lost ones, those planned around as the set of where they can be ([`LossRule`]: seen, and lost for
    /// less than `evade_ns` since the last sample). With every lost one evadable the arm may keep moving.
    pub evadable: u32,
    /// Index (in [`MocapLinks`] order) of the first lost one.
    first_lost: Option<usize>,
}

impl MocapHealth {
    /// Whether a lost body forbids planning: one never seen, or lost past the evasion limit.
    pub fn must_stop(&self) -> bool {
        self.evadable < self.lost
    }
}

/// Obstacles and pushables of the scene that follow a mocap body.
#[derive(Debug, Clone)]
pub struct MocapLinks {
    obstacles: Vec<ObstacleLink>,
    /// (pushable index, body name)
    pushables: Vec<(usize, String)>,
    prediction: Prediction,
    loss: LossRule,
}

impl MocapLinks {
    /// The scene's links. Every linked obstacle starts invalid (inflated) and, unless the scene lets it inflate,
    /// lost until its body has been seen: conservative (a planner that never saw an obstacle does not move).
    pub fn new(
        scene: &Scene,
        planner: &mut Planner,
        prediction: Prediction,
        loss: LossRule,
    ) -> Self {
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
                    last_v: DVec3::ZERO,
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
            loss,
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
                    link.last_v = link.track.predicted(&self.prediction);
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
                        speed_max = self.loss.speed_max,
                        "mocap body lost: planning around where it can be, braking to rest where it cannot reach \
                         the arm first, holding until it returns"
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
                h.evadable += u32::from(
                    link.last_valid_ns
                        .is_some_and(|t| now.saturating_sub(t) < self.loss.evade_ns),
                );
                h.first_lost.get_or_insert(k);
            }
            h.invalid += u32::from(!link.valid);
        }
        h
    }

    /// Whether obstacle `idx` of the world model is a lost body (its pairs are the ones a stop must keep clear).
    pub fn is_lost(&self, idx: usize) -> bool {
        self.obstacles.iter().any(|l| l.obstacle == idx && l.lost)
    }

    /// Mocap body name of the first lost obstacle of `h`.
    pub fn lost_body(&self, h: &MocapHealth) -> Option<&str> {
        h.first_lost.map(|k| self.obstacles[k].body.as_str())
    }

    /// Sets each obstacle's predicted motion for a plan whose segment takes effect at `t_eff` (ns) on a grid of
    /// step `dt` (s), grid point k at `t_eff + (k + 1)·dt`. A lost body that had been seen becomes the set of where
    /// it can be (its last pose swept along its last velocity estimate, capped at [`LossRule::speed_max`], and grown
    /// at that speed since its last sample); a lost one never seen stays where the scene put it.
    pub fn predict(&self, planner: &mut Planner, t_eff: u64, dt: f64) {
        for link in &self.obstacles {
            let world = planner.world_mut();
            if link.lost
                && let Some(t) = link.last_valid_ns
            {
                let since = t_eff.saturating_sub(t) as f64 * 1e-9;
                let vmax = self.loss.speed_max;
                let v = link.last_v;
                let v = if v.length() > vmax {
                    v * (vmax / v.length())
                } else {
                    v
                };
                world.set_obstacle_reach(link.obstacle, v, vmax, since + dt, dt);
                continue;
            }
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
