//! The planner's world in f32 kernel form ([`WorldModel`]): the robot's joints and capsules, the obstacles
//! (inflated, optionally swept along a predicted motion) and the pushables, the distance pairs the rollout outputs,
//! and the setters mocap and prediction update it with.

use glam::DVec3;

use super::buffers::{QBlock, RolloutBlock};
use super::kernels::{Isa, Rot, detect_isa};
use crate::world::geometry::Shape;
use crate::world::robot::{Iso, JointKind, Robot};
use crate::world::scene::{CollisionConfig, Obstacle, Pushable, Scene};

/// What a distance pair measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PairKind {
    /// Robot capsule (index into `Robot::capsules`) vs scene obstacle (index into `Scene::obstacles`).
    RobotObstacle {
        /// capsule index
        capsule: usize,
        /// obstacle index
        obstacle: usize,
    },
    /// Robot capsule vs pushable object (index into `Scene::pushables`).
    RobotPushable {
        /// capsule index
        capsule: usize,
        /// pushable index
        pushable: usize,
    },
    /// Two robot capsules on non-adjacent bodies.
    SelfCollision {
        /// capsule index
        a: usize,
        /// capsule index
        b: usize,
    },
}

/// One distance pair of the rollout output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PairInfo {
    /// What it measures.
    pub kind: PairKind,
    /// Leave this pair out of the collision cost (robot contact with a pushable whose contact is the task).
    pub excluded: bool,
}

pub(super) fn rot_f32(m: &glam::DMat3) -> Rot {
    // row-major
    let c = [m.x_axis, m.y_axis, m.z_axis];
    std::array::from_fn(|i| std::array::from_fn(|j| c[j][i] as f32))
}

pub(super) fn v_f32(v: DVec3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

#[derive(Clone, Copy, Debug)]
pub(super) struct JointK {
    pub(super) rot: Rot,
    pub(super) p: [f32; 3],
    pub(super) prismatic: bool,
}

#[derive(Clone, Copy, Debug)]
pub(super) struct CapK {
    pub(super) body: usize,
    pub(super) a: [f32; 3],
    pub(super) b: [f32; 3],
    pub(super) r: f32,
    /// Half the segment length, m (for the cheap lower bounds).
    pub(super) hl: f32,
}

/// Kernel form of an obstacle (world frame), including the current inflation.
#[derive(Clone, Copy, Debug)]
pub(super) enum ObsK {
    Sphere {
        c: [f32; 3],
        r: f32,
    },
    /// `rt` is world→box rotation (row-major), `inflate` subtracted from the distance.
    Box {
        c: [f32; 3],
        rt: Rot,
        h: [f32; 3],
        inflate: f32,
    },
    Capsule {
        a: [f32; 3],
        b: [f32; 3],
        r: f32,
    },
    Plane {
        n: [f32; 3],
        d: f32,
        inflate: f32,
    },
}

#[derive(Clone, Debug)]
pub(super) struct ObsState {
    pub(super) shape: Shape,
    pub(super) pose: Iso,
    pub(super) valid: bool,
    /// Followed by mocap: inflated by the padding too.
    pub(super) tracked: bool,
    pub(super) k: ObsK,
    pub(super) motion: Option<ObsMotion>,
}

/// A predicted constant-velocity motion of an obstacle over the rollout: at step `s` the obstacle may be anywhere
/// between its pose and its pose translated by `v·(t_first + s·dt)`, grown by `grow·(t_first + s·dt)` (the
/// reachable set of a body whose mocap stream is lost: [`WorldModel::set_obstacle_reach`]; 0 for a tracked one).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct ObsMotion {
    pub(super) v: DVec3,
    pub(super) grow: f64,
    pub(super) t_first: f64,
    pub(super) dt: f64,
}

impl ObsMotion {
    pub(super) fn displacement(&self, step: usize) -> DVec3 {
        self.v * (self.t_first + step as f64 * self.dt)
    }

    /// How much the obstacle has grown at step `step`, m.
    pub(super) fn growth(&self, step: usize) -> f64 {
        self.grow * (self.t_first + step as f64 * self.dt)
    }
}

#[derive(Clone, Copy, Debug)]
pub(super) struct SupportK {
    pub(super) c: [f32; 3],
    pub(super) rt: Rot,
    pub(super) rot: Rot,
    pub(super) hx: f32,
    pub(super) hy: f32,
}

#[derive(Clone, Debug)]
pub(super) struct PushState {
    pub(super) radius: f64,
    /// Radius plus the safety distance when contact counts as a collision (the distance pairs'), m.
    pub(super) keep_out: f32,
    pub(super) position: DVec3,
    pub(super) support: Option<(Iso, DVec3)>,
    pub(super) supk: Option<SupportK>,
}

/// Maximum horizontal displacement of a pushable by one capsule in one step, m.
pub(super) const MAX_PUSH: f64 = 0.05;
/// Lower bound on the horizontal part of the contact normal used to convert depth into displacement.
pub(super) const MIN_HORIZONTAL: f64 = 0.3;

/// How much closer than at a plan's start a self pair already inside `self_safety_distance` may come, m
/// ([`WorldModel::hold_self_pairs`]): the plan's first grid point is one step ahead of the start, and without a
/// little room a pair exactly at its latched distance would read as contact at once.
pub const SELF_HOLD_SLACK: f64 = 0.001;

/// The planner's world: robot kinematics, obstacles and pushables in f32 kernel form. Clone one per thread.
#[derive(Clone, Debug)]
pub struct WorldModel {
    pub(super) robot: Robot,
    pub(super) root: (Rot, [f32; 3]),
    pub(super) joints: Vec<JointK>,
    pub(super) caps: Vec<CapK>,
    pub(super) tcp: (Rot, [f32; 3]),
    pub(super) obstacles: Vec<ObsState>,
    pub(super) obstacle_names: Vec<(String, Option<String>)>,
    pub(super) pushables: Vec<PushState>,
    pub(super) pairs: Vec<PairInfo>,
    pub(super) n_obs_pairs: usize,
    pub(super) n_push_pairs: usize,
    pub(super) margin: f32,
    pub(super) invalid_inflation: f64,
    pub(super) padding: f64,
    pub(super) safety: f64,
    /// Self-collision keep-out distance, m (f32 for the kernel).
    pub(super) self_safety: f32,
    /// Each checked self pair's keep-out in force, m, in [`Robot::self_pairs`] order: `self_safety`, or less for a
    /// pair the arm started closer than that (see [`WorldModel::hold_self_pairs`]).
    pub(super) self_keep: Vec<f32>,
    /// Whether `self_keep` is latched from a start state.
    pub(super) self_keep_set: bool,
    pub(super) isa: Isa,
}

impl WorldModel {
    /// The world model of a scene (robot, obstacles at their scene poses, pushables at their start positions).
    pub fn new(scene: &Scene) -> WorldModel {
        Self::from_parts(
            &scene.robot,
            &scene.obstacles,
            &scene.pushables,
            &scene.collision,
        )
    }

    /// From a robot, obstacles and pushables.
    pub fn from_parts(
        robot: &Robot,
        obstacles: &[Obstacle],
        pushables: &[Pushable],
        collision: &CollisionConfig,
    ) -> WorldModel {
        let root = robot.root();
        let joints = robot
            .joints()
            .iter()
            .map(|j| JointK {
                rot: rot_f32(&j.origin.rot),
                p: v_f32(j.origin.pos),
                prismatic: j.kind == JointKind::Prismatic,
            })
            .collect();
        let caps: Vec<CapK> = robot
            .capsules()
            .iter()
            .map(|c| CapK {
                body: c.body,
                a: v_f32(c.a),
                b: v_f32(c.b),
                r: c.radius as f32,
                // rounded up so the bound stays a bound in f32
                hl: (0.5 * (c.b - c.a).length()) as f32 * (1.0 + 1e-6) + 1e-7,
            })
            .collect();
        let tcp = robot.tcp_in_body();
        let mut wm = WorldModel {
            robot: robot.clone(),
            root: (rot_f32(&root.rot), v_f32(root.pos)),
            joints,
            caps,
            tcp: (rot_f32(&tcp.rot), v_f32(tcp.pos)),
            obstacles: Vec::new(),
            obstacle_names: obstacles
                .iter()
                .map(|o| (o.name.clone(), o.mocap_body.clone()))
                .collect(),
            pushables: Vec::new(),
            pairs: Vec::new(),
            n_obs_pairs: 0,
            n_push_pairs: 0,
            margin: collision.margin as f32,
            invalid_inflation: collision.invalid_inflation,
            padding: collision.padding,
            safety: collision.safety_distance,
            self_safety: collision.self_safety_distance as f32,
            self_keep: vec![collision.self_safety_distance as f32; robot.self_pairs().len()],
            self_keep_set: false,
            isa: detect_isa(),
        };
        for o in obstacles {
            let mut s = ObsState {
                shape: o.shape,
                pose: o.pose,
                valid: true,
                tracked: o.mocap_body.is_some(),
                k: ObsK::Sphere {
                    c: [0.0; 3],
                    r: 0.0,
                },
                motion: None,
            };
            s.k = wm.kernel_obstacle(&s);
            wm.obstacles.push(s);
        }
        for p in pushables {
            let support = p
                .support
                .and_then(|i| match obstacles.get(i).map(|o| o.shape) {
                    Some(Shape::Box { half_extents }) => Some((obstacles[i].pose, half_extents)),
                    _ => None,
                });
            let supk = support.map(|(pose, h)| SupportK {
                c: v_f32(pose.pos),
                rt: rot_f32(&pose.rot.transpose()),
                rot: rot_f32(&pose.rot),
                hx: h.x as f32,
                hy: h.y as f32,
            });
            wm.pushables.push(PushState {
                radius: p.radius,
                keep_out: (p.radius
                    + if p.collision_cost {
                        collision.safety_distance
                    } else {
                        0.0
                    }) as f32,
                position: p.position,
                support,
                supk,
            });
        }
        // moving capsules only: a capsule on the fixed base never changes its distance to anything fixed
        let moving: Vec<usize> = (0..wm.caps.len())
            .filter(|&i| wm.caps[i].body > 0)
            .collect();
        for oi in 0..obstacles.len() {
            for &ci in &moving {
                wm.pairs.push(PairInfo {
                    kind: PairKind::RobotObstacle {
                        capsule: ci,
                        obstacle: oi,
                    },
                    excluded: false,
                });
            }
        }
        wm.n_obs_pairs = wm.pairs.len();
        for (pi, p) in pushables.iter().enumerate() {
            for &ci in &moving {
                wm.pairs.push(PairInfo {
                    kind: PairKind::RobotPushable {
                        capsule: ci,
                        pushable: pi,
                    },
                    excluded: !p.collision_cost,
                });
            }
        }
        wm.n_push_pairs = wm.pairs.len() - wm.n_obs_pairs;
        for &(a, b) in robot.self_pairs() {
            wm.pairs.push(PairInfo {
                kind: PairKind::SelfCollision { a, b },
                excluded: false,
            });
        }
        wm
    }

    /// How much obstacle `s` is inflated: the safety distance, the padding if tracked, the invalid inflation if
    /// its mocap body is invalid.
    pub(super) fn inflation(&self, s: &ObsState) -> f64 {
        self.safety
            + if s.tracked { self.padding } else { 0.0 }
            + if s.valid { 0.0 } else { self.invalid_inflation }
    }

    /// The safety distance obstacles and counted pushables are inflated by, m.
    pub fn safety_distance(&self) -> f64 {
        self.safety
    }

    /// The self-collision keep-out distance, m.
    pub fn self_safety_distance(&self) -> f64 {
        self.self_safety as f64
    }

    /// The keep-out in force for each checked self pair, m, in [`Robot::self_pairs`] order.
    pub fn self_keep_out(&self) -> &[f32] {
        &self.self_keep
    }

    /// Sets each checked self pair's keep-out from the start state `q` of a plan: a pair whose capsules are at
    /// least `self_safety_distance` + [`SELF_HOLD_SLACK`] apart keeps `self_safety_distance`; a pair the arm is
    /// already closer than that (a scenario's or an operator's start pose: the arm is where it is) may not get
    /// closer than it was when first seen, less [`SELF_HOLD_SLACK`], and never below capsule contact (0). The
    /// keep-out only rises again, as the pair separates, back to `self_safety_distance`: it is latched at the first
    /// call (after construction or [`WorldModel::release_self_pairs`]), so ticks cannot walk a pair closer by the
    /// slack each.
    ///
    /// `probe` and `out` are the caller's scratch (one step, this model's shapes), so a planner tick stays
    /// allocation-free; the distances are the kernel's, the ones the plan is judged by.
    pub fn hold_self_pairs(&mut self, q: &[f64], probe: &mut QBlock, out: &mut RolloutBlock) {
        probe.fill(q);
        self.rollout(probe, out);
        let ss = self.self_safety as f64;
        let first_self = self.n_obs_pairs + self.n_push_pairs;
        for (i, keep) in self.self_keep.iter_mut().enumerate() {
            // the kernel's clearance plus the keep-out it subtracted: the capsules' distance (capped at the margin,
            // which is beyond any keep-out)
            let d = out.dist(0, first_self + i)[0] as f64 + *keep as f64;
            let now = (d - SELF_HOLD_SLACK).clamp(0.0, ss);
            let held = if self.self_keep_set {
                (*keep as f64).max(now)
            } else {
                now
            };
            *keep = held.min(ss) as f32;
        }
        self.self_keep_set = true;
    }

    /// Forgets the latched self-pair keep-outs: the next [`WorldModel::hold_self_pairs`] latches from its state
    /// (after a pause or a jump in state, where the arm may have been moved by hand).
    pub fn release_self_pairs(&mut self) {
        self.self_keep_set = false;
        self.self_keep.fill(self.self_safety);
    }

    fn kernel_obstacle(&self, s: &ObsState) -> ObsK {
        let inf = self.inflation(s);
        let p = &s.pose;
        match s.shape {
            Shape::Sphere { radius } => ObsK::Sphere {
                c: v_f32(p.pos),
                r: (radius + inf) as f32,
            },
            Shape::Box { half_extents } => ObsK::Box {
                c: v_f32(p.pos),
                rt: rot_f32(&p.rot.transpose()),
                h: v_f32(half_extents),
                inflate: inf as f32,
            },
            Shape::Capsule {
                half_length,
                radius,
            } => ObsK::Capsule {
                a: v_f32(p.point(DVec3::new(0.0, 0.0, -half_length))),
                b: v_f32(p.point(DVec3::new(0.0, 0.0, half_length))),
                r: (radius + inf) as f32,
            },
            Shape::Plane => {
                let n = p.rot.z_axis;
                ObsK::Plane {
                    n: v_f32(n),
                    d: n.dot(p.pos) as f32,
                    inflate: inf as f32,
                }
            }
        }
    }

    /// The robot model.
    pub fn robot(&self) -> &Robot {
        &self.robot
    }
    /// Degrees of freedom.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }
    /// The distance pairs, in output order.
    pub fn pairs(&self) -> &[PairInfo] {
        &self.pairs
    }
    /// Number of distance pairs.
    pub fn n_pairs(&self) -> usize {
        self.pairs.len()
    }
    /// Number of obstacles.
    pub fn n_obstacles(&self) -> usize {
        self.obstacles.len()
    }
    /// Number of pushable objects.
    pub fn n_pushables(&self) -> usize {
        self.pushables.len()
    }
    /// Distance cap, m.
    pub fn margin(&self) -> f64 {
        self.margin as f64
    }
    /// The scene name of obstacle `idx`.
    pub fn obstacle_name(&self, idx: usize) -> Option<&str> {
        self.obstacle_names.get(idx).map(|(n, _)| n.as_str())
    }
    /// Index of the obstacle with this scene name.
    pub fn obstacle_by_name(&self, name: &str) -> Option<usize> {
        self.obstacle_names.iter().position(|(n, _)| n == name)
    }
    /// Index of the obstacle tracked as this mocap body.
    pub fn obstacle_by_mocap(&self, body: &str) -> Option<usize> {
        self.obstacle_names
            .iter()
            .position(|(_, m)| m.as_deref() == Some(body))
    }
    /// Current pose of obstacle `idx`.
    pub fn obstacle_pose(&self, idx: usize) -> Option<Iso> {
        self.obstacles.get(idx).map(|o| o.pose)
    }

    /// Moves obstacle `idx` (e.g. from a mocap update). Returns false (and changes nothing) for an unknown index
    /// or a non-finite pose.
    pub fn set_obstacle_pose(&mut self, idx: usize, pose: &Iso) -> bool {
        let finite = pose.pos.is_finite() && pose.rot.is_finite();
        if idx >= self.obstacles.len() || !finite {
            return false;
        }
        self.obstacles[idx].pose = *pose;
        self.obstacles[idx].k = self.kernel_obstacle(&self.obstacles[idx]);
        true
    }

    /// Marks obstacle `idx` valid or not; an invalid obstacle is inflated by `collision.invalid_inflation`.
    pub fn set_obstacle_valid(&mut self, idx: usize, valid: bool) -> bool {
        if idx >= self.obstacles.len() {
            return false;
        }
        self.obstacles[idx].valid = valid;
        self.obstacles[idx].k = self.kernel_obstacle(&self.obstacles[idx]);
        true
    }

    /// Predicts obstacle `idx` to move at constant velocity `v` (m/s) over the next rollouts: rollout step `s`
    /// (grid point `s`, t = t_first + s·dt seconds after the obstacle's pose was measured) sees the volume the
    /// obstacle sweeps from its pose to its pose moved by `v·(t_first + s·dt)`. So the current position stays
    /// occupied (a wrong velocity can only make the model more cautious), and the barrier sees an approaching
    /// obstacle before it arrives. `v = 0` (or [`WorldModel::clear_obstacle_motion`]) is a static obstacle.
    /// Returns false (and changes nothing) for an unknown index or non-finite or negative times.
    pub fn set_obstacle_motion(&mut self, idx: usize, v: DVec3, t_first: f64, dt: f64) -> bool {
        let ok =
            v.is_finite() && t_first.is_finite() && dt.is_finite() && t_first >= 0.0 && dt >= 0.0;
        if idx >= self.obstacles.len() || !ok {
            return false;
        }
        self.obstacles[idx].motion = (v != DVec3::ZERO).then_some(ObsMotion {
            v,
            grow: 0.0,
            t_first,
            dt,
        });
        true
    }

    /// Makes obstacle `idx` the set of where a body may be whose mocap stream was lost `t_first − dt` seconds before
    /// the rollout's start: rollout step `s` (t = t_first + s·dt seconds after the last sample) sees the obstacle
    /// swept from its last pose along its last velocity estimate `v` (m/s) to `v·t`, and grown by `grow·t` (m/s,
    /// the speed bound of a body of unknown motion) in every direction. Returns false (and changes nothing) for an
    /// unknown index, non-finite values or negative times and rates.
    pub fn set_obstacle_reach(
        &mut self,
        idx: usize,
        v: DVec3,
        grow: f64,
        t_first: f64,
        dt: f64,
    ) -> bool {
        let ok = v.is_finite()
            && [grow, t_first, dt]
                .iter()
                .all(|x| x.is_finite() && *x >= 0.0);
        if idx >= self.obstacles.len() || !ok {
            return false;
        }
        self.obstacles[idx].motion = Some(ObsMotion {
            v,
            grow,
            t_first,
            dt,
        });
        true
    }

    /// Makes obstacle `idx` static again.
    pub fn clear_obstacle_motion(&mut self, idx: usize) -> bool {
        match self.obstacles.get_mut(idx) {
            Some(o) => {
                o.motion = None;
                true
            }
            None => false,
        }
    }

    /// The predicted velocity of obstacle `idx` (m/s), zero when static.
    pub fn obstacle_velocity(&self, idx: usize) -> Option<DVec3> {
        self.obstacles
            .get(idx)
            .map(|o| o.motion.map_or(DVec3::ZERO, |m| m.v))
    }

    /// Sets the position pushable `idx` starts from in the next rollouts, m.
    pub fn set_pushable(&mut self, idx: usize, position: DVec3) -> bool {
        if idx >= self.pushables.len() || !position.is_finite() {
            return false;
        }
        self.pushables[idx].position = position;
        true
    }

    /// Current start position of pushable `idx`.
    pub fn pushable(&self, idx: usize) -> Option<DVec3> {
        self.pushables.get(idx).map(|p| p.position)
    }

    pub(super) fn check_shapes(&self, q: &QBlock, out: &RolloutBlock) {
        assert_eq!(
            q.dof,
            self.joints.len(),
            "QBlock has {} joints, the robot {}",
            q.dof,
            self.joints.len()
        );
        assert_eq!(
            q.steps, out.steps,
            "QBlock has {} steps, RolloutBlock {}",
            q.steps, out.steps
        );
        assert!(
            out.n_pairs == self.pairs.len()
                && out.n_push == self.pushables.len()
                && out.caps.len() == self.caps.len()
                && out.obs.len() == self.obstacles.len(),
            "RolloutBlock was made for another world model"
        );
    }
}
