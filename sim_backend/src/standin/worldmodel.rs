//! The simulated arm in a scene from the planner's TOML files (`sim_backend::world`): URDF kinematics for the TCP
//! pose; contact decided by the truth (`world::truth`: UR's official collision meshes as convex hulls plus the
//! tool's shapes, not the planner's capsules) against the scene's obstacles and against itself; obstacles moving
//! along their scripted waypoints; and the push ball's own dynamics (pushed out of penetration by the arm's true
//! geometry, sliding on its support and stopped by Coulomb friction).
//!
//! This is deliberately not the planner's rollout: the geometry is the official one, and the ball has momentum
//! and friction here, while the planner's model is quasi-static.

use std::sync::Arc;

use glam::{DQuat, DVec3};

use super::arm::Joints;
use super::model::{ArmModel, Clearance, Pose};
pub use super::model::{TrackedBody, TrueBody, TruthSample};
use crate::world::truth::{FAR, Placed, TruthError, TruthModel};
use crate::world::truth_advance::{TruthSchedule, TruthTracker};
use crate::world::{Iso, Scene, Shape};

/// Gravity (m/s²).
const G: f64 = 9.81;

#[derive(Debug, Clone)]
struct Ball {
    pos: DVec3,
    vel: DVec3,
}

/// The moving parts of a scene: obstacle poses along their scripts, the balls.
#[derive(Debug, Clone)]
struct SceneState {
    poses: Vec<Iso>,
    velocities: Vec<DVec3>,
    balls: Vec<Ball>,
    /// Coulomb friction coefficient between ball and table.
    friction: f64,
    /// Scene time offset: scripted motion runs on simulated time plus this (s).
    time_offset_s: f64,
    last_ns: Option<u64>,
}

/// The scene as the stand-in simulates it.
#[derive(Debug, Clone)]
pub struct SceneModel {
    scene: Scene,
    truth: TruthModel,
    tracker: TruthTracker,
    st: SceneState,
    last: Option<TruthSample>,
    part_names: Arc<[String]>,
    body_names: Arc<[String]>,
}

impl SceneModel {
    /// Simulate `scene` (friction 0.3); its robot's official meshes are loaded for the truth, which is exact every
    /// cycle ([`TruthSchedule::EveryCycle`]).
    pub fn new(scene: Scene) -> Result<Self, TruthError> {
        let truth = TruthModel::new(&scene)?;
        let poses = scene.obstacles.iter().map(|o| o.pose).collect();
        let balls = scene
            .pushables
            .iter()
            .map(|p| Ball {
                pos: p.position,
                vel: DVec3::ZERO,
            })
            .collect();
        let part_names: Arc<[String]> = truth.parts().iter().map(|p| p.name.clone()).collect();
        let body_names: Arc<[String]> = scene
            .obstacles
            .iter()
            .map(|o| o.name.clone())
            .chain(scene.pushables.iter().map(|p| p.name.clone()))
            .collect();
        Ok(Self {
            st: SceneState {
                velocities: vec![DVec3::ZERO; scene.obstacles.len()],
                poses,
                balls,
                friction: 0.3,
                time_offset_s: 0.0,
                last_ns: None,
            },
            scene,
            tracker: TruthTracker::new(&truth, TruthSchedule::EveryCycle),
            truth,
            last: None,
            part_names,
            body_names,
        })
    }

    /// The same on `schedule`: [`TruthSchedule::Conservative`] reports lower bounds where no contact and no
    /// minimum over the run can depend on the exact distance (for a consumer that folds every sample from the
    /// first, as the in-process episode does; urcem-sim's published truth stays exact every cycle).
    pub fn with_truth_schedule(mut self, schedule: TruthSchedule) -> Self {
        self.tracker = TruthTracker::new(&self.truth, schedule);
        self
    }

    /// The truth's schedule and how many of its evaluations were exact.
    pub fn truth_tracker(&self) -> &TruthTracker {
        &self.tracker
    }

    /// The scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The truth model (official meshes and tool shapes).
    pub fn truth_model(&self) -> &TruthModel {
        &self.truth
    }

    /// Current position of pushable `i` (m).
    pub fn pushable_position(&self, i: usize) -> Option<DVec3> {
        self.st.balls.get(i).map(|b| b.pos)
    }

    /// Current pose of obstacle `i`.
    pub fn obstacle_pose(&self, i: usize) -> Option<Iso> {
        self.st.poses.get(i).copied()
    }

    /// Bodies with a mocap name: obstacles and pushables.
    pub fn bodies(&self) -> Vec<TrackedBody> {
        let mut out = Vec::new();
        for (o, p) in self.scene.obstacles.iter().zip(&self.st.poses) {
            if let Some(name) = &o.mocap_body {
                out.push(TrackedBody {
                    name: name.clone(),
                    pose: Pose {
                        pos: p.pos,
                        rot: p.quat(),
                    },
                });
            }
        }
        for (o, b) in self.scene.pushables.iter().zip(&self.st.balls) {
            if let Some(name) = &o.mocap_body {
                out.push(TrackedBody {
                    name: name.clone(),
                    pose: Pose {
                        pos: b.pos,
                        rot: DQuat::IDENTITY,
                    },
                });
            }
        }
        out
    }

    fn sample(&mut self, q: &Joints, placed: &Placed, now_ns: u64) -> TruthSample {
        let centres: Vec<DVec3> = self.st.balls.iter().map(|b| b.pos).collect();
        let report = self
            .tracker
            .evaluate(&self.truth, q, placed, &self.st.poses, &centres);
        let mut bodies: Vec<TrueBody> = self
            .st
            .poses
            .iter()
            .zip(&self.st.velocities)
            .enumerate()
            .map(|(i, (p, v))| TrueBody {
                obstacle: true,
                index: i,
                pose: *p,
                vel: *v,
                clearance: report.per_obstacle.get(i).copied().unwrap_or(FAR),
            })
            .collect();
        for (i, b) in self.st.balls.iter().enumerate() {
            let clearance = report.per_pushable.get(i).copied().unwrap_or(FAR);
            bodies.push(TrueBody {
                obstacle: false,
                index: i,
                pose: Iso::from_pos_quat(b.pos, DQuat::IDENTITY),
                vel: b.vel,
                clearance,
            });
        }
        TruthSample {
            time_ns: now_ns,
            report,
            bodies,
            part_names: self.part_names.clone(),
            body_names: self.body_names.clone(),
            counts: self.tracker.counts(),
        }
    }
}

impl SceneState {
    /// Moves the scripted obstacles to time `now_ns` and advances the balls, pushed wherever `contacts` (for a
    /// ball centre and radius: every (depth, unit normal from the robot into the ball) of the robot's geometry)
    /// reports penetration.
    fn advance(
        &mut self,
        scene: &Scene,
        contacts: &dyn Fn(DVec3, f64) -> Vec<(f64, DVec3)>,
        now_ns: u64,
    ) {
        let t = now_ns as f64 * 1e-9 + self.time_offset_s;
        let dt = match self.last_ns {
            Some(l) if now_ns > l => (now_ns - l) as f64 * 1e-9,
            _ => 0.0,
        };
        for ((o, pose), vel) in scene
            .obstacles
            .iter()
            .zip(self.poses.iter_mut())
            .zip(self.velocities.iter_mut())
        {
            if let Some(m) = &o.motion {
                let p = m.position_at(t);
                *vel = if dt > 0.0 {
                    (p - pose.pos) / dt
                } else {
                    DVec3::ZERO
                };
                pose.pos = p;
            }
        }
        self.last_ns = Some(now_ns);
        if dt <= 0.0 {
            return;
        }
        for (bi, ball) in self.balls.iter_mut().enumerate() {
            let spec = &scene.pushables[bi];
            let r = spec.radius;
            let mut push = DVec3::ZERO;
            for (depth, n) in contacts(ball.pos, r) {
                let nh = DVec3::new(n.x, n.y, 0.0);
                if nh.length() > 1e-9 {
                    push += nh.normalize() * depth;
                }
            }
            if push.length() > 0.0 {
                ball.pos += push;
                // The contact gives the ball the pushing speed (capped: a fast swipe does not launch it).
                let v = push / dt;
                ball.vel = if v.length() > 2.0 {
                    v.normalize() * 2.0
                } else {
                    v
                };
            } else {
                let speed = ball.vel.length();
                let dv = self.friction * G * dt;
                ball.vel = if speed <= dv {
                    DVec3::ZERO
                } else {
                    ball.vel * (1.0 - dv / speed)
                };
                ball.pos += ball.vel * dt;
            }
            if let Some(si) = spec.support
                && let (Some(o), Some(p)) = (scene.obstacles.get(si), self.poses.get(si))
                && let Shape::Box { half_extents } = o.shape
            {
                let lo = p.pos - half_extents;
                let hi = p.pos + half_extents;
                let x = ball.pos.x.clamp(lo.x, hi.x);
                let y = ball.pos.y.clamp(lo.y, hi.y);
                if x != ball.pos.x || y != ball.pos.y {
                    ball.vel = DVec3::ZERO;
                }
                ball.pos = DVec3::new(x, y, hi.z + r);
            }
        }
    }
}

impl ArmModel for SceneModel {
    fn tcp_pose(&self, q: &Joints) -> Pose {
        let k = self.scene.robot.fk(q);
        Pose {
            pos: k.tcp_position,
            rot: k.tcp_orientation,
        }
    }

    fn elbow_position(&self, q: &Joints) -> DVec3 {
        self.scene
            .robot
            .link_pose(q, "forearm_link")
            .map(|p| p.pos)
            .unwrap_or(DVec3::ZERO)
    }

    fn clearance(&mut self, q: &Joints, now_ns: u64) -> Option<Clearance> {
        let placed = self.truth.place(q);
        let truth = &self.truth;
        let contacts = |c: DVec3, r: f64| -> Vec<(f64, DVec3)> {
            (0..truth.parts().len())
                .filter_map(|k| truth.sphere_contact(&placed, k, c, r))
                .collect()
        };
        self.st.advance(&self.scene, &contacts, now_ns);
        let sample = self.sample(q, &placed, now_ns);
        let parts = &sample.part_names;
        let obstacle = sample.report.obstacle.map(|n| Clearance {
            pair: format!(
                "{} vs obstacle '{}'",
                parts[n.part], self.scene.obstacles[n.other].name
            ),
            distance: n.distance,
        });
        let selfc = sample.report.self_contact.map(|n| Clearance {
            pair: format!("{} vs {} (self)", parts[n.part], parts[n.other]),
            distance: n.distance,
        });
        self.last = Some(sample);
        match (obstacle, selfc) {
            (Some(a), Some(b)) => Some(if b.distance < a.distance { b } else { a }),
            (a, b) => a.or(b),
        }
    }

    fn tracked_bodies(&self) -> Vec<TrackedBody> {
        self.bodies()
    }

    fn truth(&self) -> Option<TruthSample> {
        self.last.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::geometry::point_segment;
    use std::path::Path;

    fn push_scene() -> SceneModel {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/scenes/push.toml"
        ));
        SceneModel::new(Scene::load(path).unwrap()).unwrap()
    }

    /// Contacts of a vertical capsule (segment `a`–`b`, radius `rc`) with a ball.
    fn capsule_contacts(a: DVec3, b: DVec3, rc: f64) -> impl Fn(DVec3, f64) -> Vec<(f64, DVec3)> {
        move |c: DVec3, r: f64| {
            let d = point_segment(c, a, b);
            let ab = b - a;
            let t = ((c - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0);
            let n = (c - (a + ab * t)).normalize_or(DVec3::X);
            if d < rc + r {
                vec![(rc + r - d, n)]
            } else {
                vec![]
            }
        }
    }

    #[test]
    fn ball_is_pushed_out_of_penetration_then_friction_stops_it() {
        let mut m = push_scene();
        let b0 = m.pushable_position(0).unwrap();
        let r = m.scene().pushables[0].radius;
        let scene = m.scene.clone();
        let none = |_: DVec3, _: f64| Vec::new();
        m.st.advance(&scene, &none, 0);
        // A vertical capsule sweeping along +x through the ball at 0.2 m/s.
        let mut t = 0u64;
        let mut x = b0.x - r - 0.05;
        for _ in 0..250 {
            t += 2_000_000;
            x += 0.2 * 0.002;
            let c = capsule_contacts(
                DVec3::new(x, b0.y, b0.z - 0.05),
                DVec3::new(x, b0.y, b0.z + 0.05),
                0.02,
            );
            m.st.advance(&scene, &c, t);
        }
        let pushed = m.pushable_position(0).unwrap();
        assert!(pushed.x > b0.x + 0.01, "pushed along +x: {pushed:?}");
        assert!(
            (pushed.y - b0.y).abs() < 1e-9 && (pushed.z - b0.z).abs() < 1e-9,
            "in the plane, on the table"
        );
        // Arm gone: the ball slides on and stops within v²/(2μg).
        let mut last = pushed;
        for _ in 0..1000 {
            t += 2_000_000;
            m.st.advance(&scene, &none, t);
            last = m.pushable_position(0).unwrap();
        }
        let slide = last.x - pushed.x;
        assert!(
            (0.0..=0.2f64.powi(2) / (2.0 * 0.3 * G) + 1e-3).contains(&slide),
            "slide {slide}"
        );
        t += 2_000_000;
        m.st.advance(&scene, &none, t);
        assert_eq!(m.pushable_position(0).unwrap(), last, "at rest");
    }

    #[test]
    fn contact_is_decided_on_the_true_geometry_not_the_capsules() {
        // The start pose of the push scene, the ball moved to touch nothing: the clearance the controller sees is
        // the truth's (meshes and tool shapes), which is larger than the capsules' (they enclose the meshes).
        let mut m = push_scene();
        let q = m.scene().start_q.clone();
        let q: Joints = std::array::from_fn(|j| q[j]);
        m.clearance(&q, 0)
            .expect("a scene with obstacles has a clearance");
        let s = m.truth().expect("a sample after a step");
        let near = s.report.obstacle.expect("the table is an obstacle");
        let k = m.scene().robot.fk(&q);
        let table = m.scene().obstacle_by_name("table").unwrap();
        let o = &m.scene().obstacles[table];
        let capsules = k
            .capsules
            .iter()
            .map(|cap| crate::world::geometry::capsule_shape(cap, &o.shape, &o.pose))
            .fold(f64::INFINITY, f64::min);
        assert_eq!(near.other, table, "nearest obstacle: {near:?}");
        assert!(
            near.distance > capsules,
            "truth {} vs capsules {capsules}",
            near.distance
        );
        assert_eq!(
            s.bodies.len(),
            m.scene().obstacles.len() + m.scene().pushables.len()
        );
        assert!((s.bodies[table].clearance - near.distance).abs() < 1e-12);
    }
}
