//! The slow reference rollout the tests compare the kernels with: the same outputs, lane by lane, from the f64
//! scalar robot FK and [`geometry`](crate::world::geometry) distances.

use glam::DVec3;

use super::buffers::{QBlock, RolloutBlock};
use super::model::{MAX_PUSH, MIN_HORIZONTAL, ObsState, PairKind, WorldModel};
use crate::world::geometry::{self, Shape};
use crate::world::lanes::LANES;
use crate::world::robot::WorldCapsule;

impl WorldModel {
    /// The same outputs from the f64 scalar reference (robot FK and `geometry`), lane by lane. Slow; for tests.
    pub fn rollout_reference(&self, q: &QBlock, out: &mut RolloutBlock) {
        self.check_shapes(q, out);
        let dof = self.joints.len();
        let margin = self.margin as f64;
        let mut qv = vec![0.0f64; dof];
        for lane in 0..LANES {
            let mut push: Vec<DVec3> = self.pushables.iter().map(|p| p.position).collect();
            for s in 0..q.steps {
                for (j, x) in qv.iter_mut().enumerate() {
                    *x = q.q(s, j)[lane] as f64;
                }
                let k = self.robot.fk(&qv);
                let t = &mut out.tcp_pos[s];
                t.x.0[lane] = k.tcp_position.x as f32;
                t.y.0[lane] = k.tcp_position.y as f32;
                t.z.0[lane] = k.tcp_position.z as f32;
                let o = k.tcp_orientation;
                for (c, v) in out.tcp_quat[s].iter_mut().zip([o.w, o.x, o.y, o.z]) {
                    c.0[lane] = v as f32;
                }
                for (pi, p) in self.pushables.iter().enumerate() {
                    let mut c = push[pi];
                    for cap in &k.capsules {
                        c = push_step_ref(c, p.radius, cap);
                    }
                    if let Some((pose, h)) = &p.support {
                        let mut l = pose.inverse().point(c);
                        l.x = l.x.clamp(-h.x, h.x);
                        l.y = l.y.clamp(-h.y, h.y);
                        c = pose.point(l);
                    }
                    push[pi] = c;
                    let v = &mut out.push[s * self.pushables.len() + pi];
                    v.x.0[lane] = c.x as f32;
                    v.y.0[lane] = c.y as f32;
                    v.z.0[lane] = c.z as f32;
                }
                let first_self = self.n_obs_pairs + self.n_push_pairs;
                for (pi, pair) in self.pairs.iter().enumerate() {
                    let d = match pair.kind {
                        PairKind::RobotObstacle { capsule, obstacle } => {
                            let o = &self.obstacles[obstacle];
                            let cap = &k.capsules[capsule];
                            let delta = o.motion.map_or(DVec3::ZERO, |m| m.displacement(s));
                            let grown = o.motion.map_or(0.0, |m| m.growth(s));
                            reference_obstacle_distance(cap, o, delta) - self.inflation(o) - grown
                        }
                        PairKind::RobotPushable { capsule, pushable } => geometry::capsule_sphere(
                            &k.capsules[capsule],
                            push[pushable],
                            self.pushables[pushable].keep_out as f64,
                        ),
                        PairKind::SelfCollision { a, b } => {
                            geometry::capsule_capsule(&k.capsules[a], &k.capsules[b])
                                - self.self_keep[pi - first_self] as f64
                        }
                    };
                    out.dist[s * self.pairs.len() + pi].0[lane] = d.min(margin) as f32;
                }
            }
        }
    }
}

/// Distance (f64) from a robot capsule to an obstacle swept by `delta`, before inflation: the same volumes as
/// `swept` (the kernels').
fn reference_obstacle_distance(cap: &WorldCapsule, o: &ObsState, delta: DVec3) -> f64 {
    if delta == DVec3::ZERO {
        return geometry::capsule_shape(cap, &o.shape, &o.pose);
    }
    match o.shape {
        Shape::Sphere { radius } => geometry::capsule_capsule(
            cap,
            &WorldCapsule {
                a: o.pose.pos,
                b: o.pose.pos + delta,
                radius,
            },
        ),
        Shape::Plane => {
            let n = o.pose.rot.z_axis;
            let mut pose = o.pose;
            pose.pos += n * n.dot(delta).max(0.0);
            geometry::capsule_shape(cap, &o.shape, &pose)
        }
        _ => {
            let mut pose = o.pose;
            pose.pos += 0.5 * delta;
            geometry::capsule_shape(cap, &o.shape, &pose) - 0.5 * delta.length()
        }
    }
}

/// One capsule's push on a pushable sphere (reference, f64): returns the new centre.
fn push_step_ref(c: DVec3, radius: f64, cap: &WorldCapsule) -> DVec3 {
    let d = cap.b - cap.a;
    let l2 = d.length_squared().max(1e-12);
    let t = ((c - cap.a).dot(d) / l2).clamp(0.0, 1.0);
    let v = c - (cap.a + d * t);
    let dist = v.length();
    let pen = cap.radius + radius - dist;
    if pen <= 0.0 {
        return c;
    }
    let inv = 1.0 / dist.max(1e-9);
    let (nx, ny) = (v.x * inv, v.y * inv);
    let hn = (nx * nx + ny * ny).sqrt();
    let m = (pen / hn.max(MIN_HORIZONTAL)).min(MAX_PUSH);
    let ih = 1.0 / hn.max(1e-6);
    DVec3::new(c.x + nx * ih * m, c.y + ny * ih * m, c.z)
}
