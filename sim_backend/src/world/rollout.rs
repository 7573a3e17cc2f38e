//! The batch rollout: for a block of [`LANES`] samples and every step, the TCP pose, the signed distance of every
//! collision pair (capped at the margin), and the pushable objects' positions.
//!
//! Layout is structure-of-arrays across samples: every quantity is an [`L`] (one f32 per lane), so every
//! arithmetic line is a SIMD instruction. `rollout` allocates nothing, reads no clock and keeps no state between
//! calls (pushables start from their `set_pushable` position on every call); the same inputs give bit-identical
//! outputs on every thread and on every dispatched instruction set (no FMA contraction, no fast-math).
//!
//! Pushables (a sphere resting on a support box) move quasi-statically: at every step each robot capsule that
//! penetrates the object pushes it horizontally out of contact (penetration depth divided by the horizontal part
//! of the contact normal, at most 5 cm per capsule and step); friction is taken to stop the object within the
//! step (no momentum carried over); the object stays on its support's top face. The mass is not used.

use glam::DVec3;

use super::geometry::{self, Shape};
use super::lanes::{Frame, L, LANES, V3, sincos};
use super::robot::{Iso, JointKind, Robot, WorldCapsule};
use super::scene::{CollisionConfig, Obstacle, Pushable, Scene};

/// Joint positions of one block: `q[step][joint][lane]`, rad (m for prismatic joints).
#[derive(Clone, Debug)]
pub struct QBlock {
    steps: usize,
    dof: usize,
    q: Vec<L>,
}

impl QBlock {
    /// A zeroed block.
    pub fn new(steps: usize, dof: usize) -> QBlock {
        QBlock {
            steps,
            dof,
            q: vec![L::splat(0.0); steps * dof],
        }
    }
    /// Steps.
    pub fn steps(&self) -> usize {
        self.steps
    }
    /// Joints.
    pub fn dof(&self) -> usize {
        self.dof
    }
    /// Joint `joint` at step `step`, all lanes.
    #[inline]
    pub fn q(&self, step: usize, joint: usize) -> &[f32; LANES] {
        &self.q[step * self.dof + joint].0
    }
    /// Mutable access to joint `joint` at step `step`, all lanes.
    #[inline]
    pub fn q_mut(&mut self, step: usize, joint: usize) -> &mut [f32; LANES] {
        &mut self.q[step * self.dof + joint].0
    }
    /// Sets every step and lane to the same configuration (missing joints 0).
    pub fn fill(&mut self, q: &[f64]) {
        for s in 0..self.steps {
            for j in 0..self.dof {
                let v = q.get(j).copied().unwrap_or(0.0);
                *self.q_mut(s, j) = [v as f32; LANES];
            }
        }
    }
}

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

/// Outputs of one block rollout, preallocated for a given world model and step count.
#[derive(Clone, Debug)]
pub struct RolloutBlock {
    steps: usize,
    n_pairs: usize,
    n_push: usize,
    tcp_pos: Vec<V3>,
    tcp_quat: Vec<[L; 4]>,
    dist: Vec<L>,
    push: Vec<V3>,
    // scratch
    frames: Vec<Frame>,
    caps: Vec<(V3, V3)>,
    push_state: Vec<V3>,
    /// Obstacles in kernel form at the current step.
    obs: Vec<ObsK>,
}

impl RolloutBlock {
    /// Buffers for `steps` steps of `wm`'s rollouts.
    pub fn new(wm: &WorldModel, steps: usize) -> RolloutBlock {
        let z = V3::splat([0.0; 3]);
        RolloutBlock {
            steps,
            n_pairs: wm.pairs.len(),
            n_push: wm.pushables.len(),
            tcp_pos: vec![z; steps],
            tcp_quat: vec![[L::splat(0.0); 4]; steps],
            dist: vec![L::splat(0.0); steps * wm.pairs.len()],
            push: vec![z; steps * wm.pushables.len()],
            frames: vec![
                Frame::splat(
                    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                    [0.0; 3]
                );
                wm.joints.len() + 1
            ],
            caps: vec![(z, z); wm.caps.len()],
            push_state: vec![z; wm.pushables.len()],
            obs: wm.obstacles.iter().map(|o| o.k).collect(),
        }
    }
    /// Steps.
    pub fn steps(&self) -> usize {
        self.steps
    }
    /// Number of distance pairs.
    pub fn n_pairs(&self) -> usize {
        self.n_pairs
    }
    /// TCP position at `step`: x, y, z per lane, m.
    #[inline]
    pub fn tcp_pos(&self, step: usize) -> [&[f32; LANES]; 3] {
        let v = &self.tcp_pos[step];
        [&v.x.0, &v.y.0, &v.z.0]
    }
    /// TCP orientation at `step`: unit quaternion w, x, y, z per lane (sign arbitrary).
    #[inline]
    pub fn tcp_quat(&self, step: usize) -> [&[f32; LANES]; 4] {
        let q = &self.tcp_quat[step];
        [&q[0].0, &q[1].0, &q[2].0, &q[3].0]
    }
    /// Signed distance of `pair` at `step`, per lane, m, capped at the margin.
    #[inline]
    pub fn dist(&self, step: usize, pair: usize) -> &[f32; LANES] {
        &self.dist[step * self.n_pairs + pair].0
    }
    /// All pair distances at `step`: `[pair][lane]`.
    #[inline]
    pub fn dists_at(&self, step: usize) -> &[L] {
        &self.dist[step * self.n_pairs..(step + 1) * self.n_pairs]
    }
    /// Position of pushable `i` at `step` (after contact at that step), m.
    #[inline]
    pub fn pushable_pos(&self, step: usize, i: usize) -> [&[f32; LANES]; 3] {
        let v = &self.push[step * self.n_push + i];
        [&v.x.0, &v.y.0, &v.z.0]
    }
}

/// Row-major 3×3 rotation in f32.
pub type Rot = [[f32; 3]; 3];

fn rot_f32(m: &glam::DMat3) -> Rot {
    // row-major
    let c = [m.x_axis, m.y_axis, m.z_axis];
    std::array::from_fn(|i| std::array::from_fn(|j| c[j][i] as f32))
}

fn v_f32(v: DVec3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

#[derive(Clone, Copy, Debug)]
struct JointK {
    rot: Rot,
    p: [f32; 3],
    prismatic: bool,
}

#[derive(Clone, Copy, Debug)]
struct CapK {
    body: usize,
    a: [f32; 3],
    b: [f32; 3],
    r: f32,
    /// Half the segment length, m (for the cheap lower bounds).
    hl: f32,
}

/// Kernel form of an obstacle (world frame), including the current inflation.
#[derive(Clone, Copy, Debug)]
enum ObsK {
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
struct ObsState {
    shape: Shape,
    pose: Iso,
    valid: bool,
    k: ObsK,
    motion: Option<ObsMotion>,
}

/// A predicted constant-velocity motion of an obstacle over the rollout: at step `s` the obstacle may be anywhere
/// between its pose and its pose translated by `v·(t_first + s·dt)`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct ObsMotion {
    v: DVec3,
    t_first: f64,
    dt: f64,
}

impl ObsMotion {
    fn displacement(&self, step: usize) -> DVec3 {
        self.v * (self.t_first + step as f64 * self.dt)
    }
}

/// Kernel form of an obstacle swept by `delta` (f32): a sphere becomes the capsule of its path (exact); a box or a
/// capsule is moved by half the sweep and inflated by half its length (a superset of the swept volume); a plane's
/// half-space grows by the sweep's component along its normal (exact).
fn swept(k: ObsK, delta: [f32; 3]) -> ObsK {
    let len = (delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2]).sqrt();
    let half = delta.map(|d| 0.5 * d);
    let add = |a: [f32; 3], b: [f32; 3]| [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
    match k {
        ObsK::Sphere { c, r } => ObsK::Capsule {
            a: c,
            b: add(c, delta),
            r,
        },
        ObsK::Box { c, rt, h, inflate } => ObsK::Box {
            c: add(c, half),
            rt,
            h,
            inflate: inflate + 0.5 * len,
        },
        ObsK::Capsule { a, b, r } => ObsK::Capsule {
            a: add(a, half),
            b: add(b, half),
            r: r + 0.5 * len,
        },
        ObsK::Plane { n, d, inflate } => {
            let along = n[0] * delta[0] + n[1] * delta[1] + n[2] * delta[2];
            ObsK::Plane {
                n,
                d: d + along.max(0.0),
                inflate,
            }
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct SupportK {
    c: [f32; 3],
    rt: Rot,
    rot: Rot,
    hx: f32,
    hy: f32,
}

#[derive(Clone, Debug)]
struct PushState {
    radius: f64,
    position: DVec3,
    support: Option<(Iso, DVec3)>,
    supk: Option<SupportK>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Isa {
    Generic,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

/// Maximum horizontal displacement of a pushable by one capsule in one step, m.
const MAX_PUSH: f64 = 0.05;
/// Lower bound on the horizontal part of the contact normal used to convert depth into displacement.
const MIN_HORIZONTAL: f64 = 0.3;

/// The planner's world: robot kinematics, obstacles and pushables in f32 kernel form. Clone one per thread.
#[derive(Clone, Debug)]
pub struct WorldModel {
    robot: Robot,
    root: (Rot, [f32; 3]),
    joints: Vec<JointK>,
    caps: Vec<CapK>,
    tcp: (Rot, [f32; 3]),
    obstacles: Vec<ObsState>,
    obstacle_names: Vec<(String, Option<String>)>,
    pushables: Vec<PushState>,
    pairs: Vec<PairInfo>,
    n_obs_pairs: usize,
    n_push_pairs: usize,
    margin: f32,
    invalid_inflation: f64,
    padding: f64,
    isa: Isa,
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
            isa: detect_isa(),
        };
        for o in obstacles {
            let mut s = ObsState {
                shape: o.shape,
                pose: o.pose,
                valid: true,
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

    fn inflation(&self, s: &ObsState) -> f64 {
        self.padding + if s.valid { 0.0 } else { self.invalid_inflation }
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
        self.obstacles[idx].motion = (v != DVec3::ZERO).then_some(ObsMotion { v, t_first, dt });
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

    fn check_shapes(&self, q: &QBlock, out: &RolloutBlock) {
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

    /// Rolls out one block (fast f32 SoA kernel). Panics if `q`/`out` were sized for another model.
    pub fn rollout(&self, q: &QBlock, out: &mut RolloutBlock) {
        self.check_shapes(q, out);
        match self.isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `detect_isa` found AVX-512F at run time on this CPU.
            Isa::Avx512 => unsafe { rollout_avx512(self, q, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `detect_isa` found AVX2 at run time on this CPU.
            Isa::Avx2 => unsafe { rollout_avx2(self, q, out) },
            Isa::Generic => rollout_impl(self, q, out),
        }
    }

    /// The same rollout through the portable (baseline instruction set) code path; bit-identical to
    /// [`WorldModel::rollout`].
    pub fn rollout_portable(&self, q: &QBlock, out: &mut RolloutBlock) {
        self.check_shapes(q, out);
        rollout_impl(self, q, out);
    }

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
                for (pi, pair) in self.pairs.iter().enumerate() {
                    let d = match pair.kind {
                        PairKind::RobotObstacle { capsule, obstacle } => {
                            let o = &self.obstacles[obstacle];
                            let cap = &k.capsules[capsule];
                            let delta = o.motion.map_or(DVec3::ZERO, |m| m.displacement(s));
                            reference_obstacle_distance(cap, o, delta) - self.inflation(o)
                        }
                        PairKind::RobotPushable { capsule, pushable } => geometry::capsule_sphere(
                            &k.capsules[capsule],
                            push[pushable],
                            self.pushables[pushable].radius,
                        ),
                        PairKind::SelfCollision { a, b } => {
                            geometry::capsule_capsule(&k.capsules[a], &k.capsules[b])
                        }
                    };
                    out.dist[s * self.pairs.len() + pi].0[lane] = d.min(margin) as f32;
                }
            }
        }
    }
}

/// Distance (f64) from a robot capsule to an obstacle swept by `delta`, before inflation: the same volumes as
/// [`swept`].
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

fn detect_isa() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Isa::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
    }
    Isa::Generic
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn rollout_avx2(wm: &WorldModel, q: &QBlock, out: &mut RolloutBlock) {
    rollout_impl(wm, q, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
fn rollout_avx512(wm: &WorldModel, q: &QBlock, out: &mut RolloutBlock) {
    rollout_impl(wm, q, out)
}

/// The lane kernels the rollout is made of, public for benchmarks and for other users of the world model.
pub mod kernels {
    pub use super::{point_seg, seg_box, seg_seg};
}

/// Closest distance between segments per lane (Ericson's clamped solution, branch-free), m.
#[inline(always)]
pub fn seg_seg(p0: V3, p1: V3, q0: V3, q1: V3) -> L {
    let d1 = p1.sub(p0);
    let d2 = q1.sub(q0);
    let r = p0.sub(q0);
    let a = d1.dot(d1).max(L::splat(1e-12));
    let e = d2.dot(d2).max(L::splat(1e-12));
    let f = d2.dot(r);
    let c = d1.dot(r);
    let b = d1.dot(d2);
    let denom = a * e - b * b;
    let s_free = ((b * f - c * e) / denom.max(L::splat(1e-20))).clamp(0.0, 1.0);
    let s0 = denom.gt_select(a * e * 1e-6, s_free, L::splat(0.0));
    let t_raw = (b * s0 + f) / e;
    let tc = t_raw.clamp(0.0, 1.0);
    let s_alt = ((b * tc - c) / a).clamp(0.0, 1.0);
    // where t had to be clamped, s is recomputed for the clamped t
    let out_of_range = (t_raw - tc).abs();
    let s = out_of_range.gt_select(L::splat(0.0), s_alt, s0);
    let w = r.add_scaled(d1, s).sub(V3 {
        x: d2.x * tc,
        y: d2.y * tc,
        z: d2.z * tc,
    });
    w.dot(w).sqrt()
}

/// Distance from points `p` to segments `a`–`b` per lane, m, and the vector from the closest point to `p`.
#[inline(always)]
pub fn point_seg(p: V3, a: V3, b: V3) -> (L, V3) {
    let d = b.sub(a);
    let l2 = d.dot(d).max(L::splat(1e-12));
    let t = (p.sub(a).dot(d) / l2).clamp(0.0, 1.0);
    let v = p.sub(a.add_scaled(d, t));
    (v.dot(v).sqrt(), v)
}

/// Signed distance of a point (in box coordinates) to a box of half extents `h`.
#[inline(always)]
fn box_sd(px: L, py: L, pz: L, h: [f32; 3]) -> L {
    let qx = px.abs() - h[0];
    let qy = py.abs() - h[1];
    let qz = pz.abs() - h[2];
    let z = L::splat(0.0);
    let ox = qx.max(z);
    let oy = qy.max(z);
    let oz = qz.max(z);
    (ox * ox + oy * oy + oz * oz).sqrt() + qx.max(qy).max(qz).min(z)
}

/// Bisection steps on the derivative of the box SDF along a segment (precision 2^-14 of the segment length).
const BOX_ITERS: usize = 14;

/// Segment (world) vs oriented box (centre `c`, world→box rotation `rt` row-major, half extents `h`): min over
/// the segment of the box SDF (convex along the segment), m.
#[inline(always)]
pub fn seg_box(a: V3, b: V3, c: [f32; 3], rt: &Rot, h: [f32; 3]) -> L {
    let la = a.sub_c(c);
    let lb = b.sub_c(c);
    let loc = |v: V3| V3 {
        x: v.dot_c(rt[0]),
        y: v.dot_c(rt[1]),
        z: v.dot_c(rt[2]),
    };
    let pa = loc(la);
    let pb = loc(lb);
    let d = pb.sub(pa);
    let mut lo = L::splat(0.0);
    let mut hi = L::splat(1.0);
    let z = L::splat(0.0);
    for _ in 0..BOX_ITERS {
        let t = (lo + hi) * 0.5;
        let p = pa.add_scaled(d, t);
        // derivative sign of the SDF along d: outside, the gradient is max(q,0)·sign(p); inside, the face normal
        // of the largest q.
        let qx = p.x.abs() - h[0];
        let qy = p.y.abs() - h[1];
        let qz = p.z.abs() - h[2];
        let sx = p.x.lt_select(z, d.x * -1.0, d.x);
        let sy = p.y.lt_select(z, d.y * -1.0, d.y);
        let sz = p.z.lt_select(z, d.z * -1.0, d.z);
        let out = qx.max(z) * sx + qy.max(z) * sy + qz.max(z) * sz;
        let m = qx.max(qy).max(qz);
        let inside = qx.gt_select(qy, qx.gt_select(qz, sx, sz), qy.gt_select(qz, sy, sz));
        let g = m.gt_select(z, out, inside);
        // g > 0: the minimum is before t
        hi = g.gt_select(z, t, hi);
        lo = g.gt_select(z, lo, t);
    }
    let t = (lo + hi) * 0.5;
    let p = pa.add_scaled(d, t);
    let fm = box_sd(p.x, p.y, p.z, h);
    let fa = box_sd(pa.x, pa.y, pa.z, h);
    let fb = box_sd(pb.x, pb.y, pb.z, h);
    fm.min(fa).min(fb)
}

/// Slack (m) on the cheap lower bounds before a pair is taken as beyond the margin: far more than the f32 rounding
/// of the bound and of the exact kernel, so skipping never changes the capped result.
const BOUND_SLACK: f32 = 1e-4;

/// Whether `x >= m` in every lane.
#[inline(always)]
fn all_ge(x: L, m: L) -> bool {
    let mut ok = true;
    for i in 0..LANES {
        ok &= x.0[i] >= m.0[i];
    }
    ok
}

#[inline(always)]
fn quat_from_frame(f: &Frame) -> [L; 4] {
    let mut w = [0.0f32; LANES];
    let mut x = [0.0f32; LANES];
    let mut y = [0.0f32; LANES];
    let mut z = [0.0f32; LANES];
    for i in 0..LANES {
        let m00 = f.c[0].x.0[i];
        let m10 = f.c[0].y.0[i];
        let m20 = f.c[0].z.0[i];
        let m01 = f.c[1].x.0[i];
        let m11 = f.c[1].y.0[i];
        let m21 = f.c[1].z.0[i];
        let m02 = f.c[2].x.0[i];
        let m12 = f.c[2].y.0[i];
        let m22 = f.c[2].z.0[i];
        let tr = m00 + m11 + m22;
        let q = if tr >= m00 && tr >= m11 && tr >= m22 {
            let s = 0.5 * (1.0 + tr).max(0.0).sqrt();
            let k = 0.25 / s;
            [s, (m21 - m12) * k, (m02 - m20) * k, (m10 - m01) * k]
        } else if m00 >= m11 && m00 >= m22 {
            let s = 0.5 * (1.0 + m00 - m11 - m22).max(0.0).sqrt();
            let k = 0.25 / s;
            [(m21 - m12) * k, s, (m01 + m10) * k, (m02 + m20) * k]
        } else if m11 >= m22 {
            let s = 0.5 * (1.0 - m00 + m11 - m22).max(0.0).sqrt();
            let k = 0.25 / s;
            [(m02 - m20) * k, (m01 + m10) * k, s, (m12 + m21) * k]
        } else {
            let s = 0.5 * (1.0 - m00 - m11 + m22).max(0.0).sqrt();
            let k = 0.25 / s;
            [(m10 - m01) * k, (m02 + m20) * k, (m12 + m21) * k, s]
        };
        w[i] = q[0];
        x[i] = q[1];
        y[i] = q[2];
        z[i] = q[3];
    }
    [L(w), L(x), L(y), L(z)]
}

#[inline(always)]
fn rollout_impl(wm: &WorldModel, q: &QBlock, out: &mut RolloutBlock) {
    let dof = wm.joints.len();
    let n_pairs = wm.pairs.len();
    let n_push = wm.pushables.len();
    let margin = L::splat(wm.margin);
    let RolloutBlock {
        tcp_pos,
        tcp_quat,
        dist,
        push,
        frames,
        caps,
        push_state,
        obs,
        ..
    } = out;
    for (st, p) in push_state.iter_mut().zip(&wm.pushables) {
        *st = V3::splat(v_f32(p.position));
    }
    for s in 0..q.steps {
        // forward kinematics: body frames
        frames[0] = Frame::splat(wm.root.0, wm.root.1);
        for (j, jk) in wm.joints.iter().enumerate() {
            let qj = q.q[s * dof + j];
            let f = frames[j].mul_c(&jk.rot, jk.p);
            frames[j + 1] = if jk.prismatic {
                Frame {
                    c: f.c,
                    p: f.p.add_scaled(f.c[2], qj),
                }
            } else {
                let (sn, cs) = sincos(qj);
                let c0 = V3 {
                    x: f.c[0].x * cs + f.c[1].x * sn,
                    y: f.c[0].y * cs + f.c[1].y * sn,
                    z: f.c[0].z * cs + f.c[1].z * sn,
                };
                let c1 = V3 {
                    x: f.c[1].x * cs - f.c[0].x * sn,
                    y: f.c[1].y * cs - f.c[0].y * sn,
                    z: f.c[1].z * cs - f.c[0].z * sn,
                };
                Frame {
                    c: [c0, c1, f.c[2]],
                    p: f.p,
                }
            };
        }
        for (slot, ck) in caps.iter_mut().zip(&wm.caps) {
            let f = &frames[ck.body];
            *slot = (f.point_c(ck.a), f.point_c(ck.b));
        }
        let tf = frames[dof].mul_c(&wm.tcp.0, wm.tcp.1);
        tcp_pos[s] = tf.p;
        tcp_quat[s] = quat_from_frame(&tf);

        // pushables
        for (pi, pk) in wm.pushables.iter().enumerate() {
            let mut c = push_state[pi];
            let rb = pk.radius as f32;
            for ((a, b), ck) in caps.iter().zip(&wm.caps) {
                let (dd, v) = point_seg(c, *a, *b);
                let pen = L::splat(ck.r + rb) - dd;
                let inv = L::splat(1.0) / dd.max(L::splat(1e-9));
                let nx = v.x * inv;
                let ny = v.y * inv;
                let hn = (nx * nx + ny * ny).sqrt();
                let m =
                    (pen / hn.max(L::splat(MIN_HORIZONTAL as f32))).min(L::splat(MAX_PUSH as f32));
                let m = pen.gt_select(L::splat(0.0), m, L::splat(0.0));
                let ih = L::splat(1.0) / hn.max(L::splat(1e-6));
                c.x = c.x + nx * ih * m;
                c.y = c.y + ny * ih * m;
            }
            if let Some(sk) = &pk.supk {
                let l = c.sub_c(sk.c);
                let lx = l.dot_c(sk.rt[0]).clamp(-sk.hx, sk.hx);
                let ly = l.dot_c(sk.rt[1]).clamp(-sk.hy, sk.hy);
                let lz = l.dot_c(sk.rt[2]);
                let r = &sk.rot;
                c = V3 {
                    x: lx * r[0][0] + ly * r[0][1] + lz * r[0][2] + sk.c[0],
                    y: lx * r[1][0] + ly * r[1][1] + lz * r[1][2] + sk.c[1],
                    z: lx * r[2][0] + ly * r[2][1] + lz * r[2][2] + sk.c[2],
                };
            }
            push_state[pi] = c;
            push[s * n_push + pi] = c;
        }

        // obstacles at this step (swept along their predicted motion)
        for (slot, o) in obs.iter_mut().zip(&wm.obstacles) {
            *slot = match o.motion {
                None => o.k,
                Some(m) => swept(o.k, v_f32(m.displacement(s))),
            };
        }

        // distances
        let row = &mut dist[s * n_pairs..(s + 1) * n_pairs];
        for (slot, pair) in row.iter_mut().zip(&wm.pairs) {
            let d = match pair.kind {
                PairKind::RobotObstacle { capsule, obstacle } => {
                    let (a, b) = caps[capsule];
                    let cr = wm.caps[capsule].r;
                    match obs[obstacle] {
                        ObsK::Sphere { c, r } => point_seg(V3::splat(c), a, b).0 - (cr + r),
                        ObsK::Box { c, rt, h, inflate } => {
                            // Midpoint lower bound (the box SDF is 1-Lipschitz): where every lane is beyond the
                            // margin the capped result is the margin anyway, so the bisection is skipped.
                            let mid = V3 {
                                x: (a.x + b.x) * 0.5,
                                y: (a.y + b.y) * 0.5,
                                z: (a.z + b.z) * 0.5,
                            }
                            .sub_c(c);
                            let lb =
                                box_sd(mid.dot_c(rt[0]), mid.dot_c(rt[1]), mid.dot_c(rt[2]), h)
                                    - (wm.caps[capsule].hl + cr + inflate);
                            if all_ge(lb, margin + BOUND_SLACK) {
                                margin
                            } else {
                                seg_box(a, b, c, &rt, h) - (cr + inflate)
                            }
                        }
                        ObsK::Capsule { a: oa, b: ob, r } => {
                            seg_seg(a, b, V3::splat(oa), V3::splat(ob)) - (cr + r)
                        }
                        ObsK::Plane { n, d, inflate } => {
                            a.dot_c(n).min(b.dot_c(n)) - (d + cr + inflate)
                        }
                    }
                }
                PairKind::RobotPushable { capsule, pushable } => {
                    let (a, b) = caps[capsule];
                    let r = wm.caps[capsule].r + wm.pushables[pushable].radius as f32;
                    point_seg(push_state[pushable], a, b).0 - r
                }
                PairKind::SelfCollision { a, b } => {
                    let (a0, a1) = caps[a];
                    let (b0, b1) = caps[b];
                    let (ka, kb) = (&wm.caps[a], &wm.caps[b]);
                    // midpoint-distance lower bound, as for boxes
                    let dm = V3 {
                        x: (a0.x + a1.x) - (b0.x + b1.x),
                        y: (a0.y + a1.y) - (b0.y + b1.y),
                        z: (a0.z + a1.z) - (b0.z + b1.z),
                    };
                    let lb = dm.dot(dm).sqrt() * 0.5 - (ka.hl + kb.hl + ka.r + kb.r);
                    if all_ge(lb, margin) {
                        margin
                    } else {
                        seg_seg(a0, a1, b0, b1) - (ka.r + kb.r)
                    }
                }
            };
            *slot = d.min(margin);
        }
    }
}
