//! Mocap bodies into the world model: obstacle poses, validity and predicted motion, pushable positions.

use glam::{DQuat, DVec3};
use planner::Planner;
use shm_types::{BodyRole, MocapFrame};
use sim_backend::world::{Iso, Scene};

use planner::prediction::{Prediction, Track};

/// One obstacle that follows a mocap body.
#[derive(Debug, Clone)]
struct ObstacleLink {
    obstacle: usize,
    body: String,
    /// The last valid sample and the filtered velocity.
    track: Track,
    /// Whether the world model currently has this obstacle valid (not inflated).
    valid: bool,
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
    /// The scene's links. Every linked obstacle starts invalid (inflated) until its body has been seen: conservative.
    pub fn new(scene: &Scene, planner: &mut Planner, prediction: Prediction) -> Self {
        let obstacles: Vec<ObstacleLink> = scene
            .obstacles
            .iter()
            .enumerate()
            .filter_map(|(i, o)| {
                o.mocap_body.clone().map(|body| ObstacleLink {
                    obstacle: i,
                    body,
                    track: Track::default(),
                    valid: false,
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
                    if !link.track.update(measured, pos, &self.prediction) {
                        continue; // the same sample again, or an older one
                    }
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

    /// Marks obstacles whose body has not been valid within `timeout_ns` of `now` invalid (inflated, static).
    /// Returns how many linked obstacles are invalid.
    pub fn expire(&mut self, planner: &mut Planner, now: u64, timeout_ns: u64) -> u32 {
        let mut invalid = 0;
        for link in &mut self.obstacles {
            let fresh = link
                .track
                .last()
                .is_some_and(|(t, _)| now.saturating_sub(t) <= timeout_ns);
            if link.valid && !fresh {
                tracing::warn!(
                    obstacle = link.obstacle,
                    body = %link.body,
                    "mocap body stale: treating its obstacle as invalid (inflated)"
                );
                planner.world_mut().set_obstacle_valid(link.obstacle, false);
                link.valid = false;
                link.track.reset();
            }
            invalid += u32::from(!link.valid);
        }
        invalid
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
