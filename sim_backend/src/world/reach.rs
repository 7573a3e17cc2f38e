//! Whether a TCP goal pose can be reached safely: an inverse kinematics solution within the joint limits whose
//! collision capsules keep the safety distance from every obstacle, in the world model as it stands. The planner
//! judges every task target with it before it accepts the task (a target it rejects never moves the arm), and
//! `urcem check-config` the scenes' goals.
//!
//! The inverse kinematics is numerical ([`super::ik::inverse_kinematics`]) from several seeds: the arm's current
//! joints first, then configurations that lead the solver into the other branches of a UR arm (shoulder left or
//! right, elbow up or down, wrist flipped). The solutions within the limits are rolled out together in one block of
//! the world model (one lane each); the one nearest the current joints among those that keep the safety distance
//! is the answer.

use std::f64::consts::PI;

use glam::{DQuat, DVec3};

use super::rollout::{PairKind, QBlock, RolloutBlock, WorldModel};
use super::{LANES, ik};

/// Seeds of the inverse kinematics besides the current joints (rad): the branches of a UR arm, base turned to the
/// goal's side by the caller's current joints.
const BRANCH_SEEDS: [[f64; 6]; 7] = [
    [0.0, -1.57, 1.57, -1.57, -1.57, 0.0],
    [0.0, -1.57, -1.57, -1.57, 1.57, 0.0],
    [0.0, -0.8, 1.8, -2.6, -1.57, 0.0],
    [0.0, -2.3, -1.8, -0.6, -1.57, 0.0],
    [0.0, -1.57, 1.57, 1.57, 1.57, 0.0],
    [PI, -1.57, 1.57, -1.57, -1.57, 0.0],
    [-PI, -1.57, 1.57, -1.57, -1.57, 0.0],
];

/// Why a goal pose cannot be reached safely.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Unreachable {
    /// A pose value is NaN or infinite.
    #[error("the pose is not finite")]
    NotFinite,
    /// The orientation is not a unit quaternion.
    #[error("the orientation is not a unit quaternion (norm {norm:.4})")]
    BadQuaternion {
        /// Its norm.
        norm: f64,
    },
    /// No inverse kinematics solution within the joint limits.
    #[error(
        "no inverse kinematics solution within the joint limits ({:.3} m from the base)",
        distance
    )]
    OutOfReach {
        /// Distance of the goal from the base frame's origin, m.
        distance: f64,
    },
    /// Joint positions outside the limits.
    #[error("joint {joint} at {q:.3} rad is outside its limits [{min:.3}, {max:.3}]")]
    OutsideJointLimits {
        /// Joint index.
        joint: usize,
        /// Its value, rad.
        q: f64,
        /// Lower limit, rad.
        min: f64,
        /// Upper limit, rad.
        max: f64,
    },
    /// Every solution comes closer to an obstacle than the safety distance.
    #[error(
        "inside the safety distance of `{obstacle}` ({:.1} mm) in every arm configuration that reaches it",
        depth_m * 1e3
    )]
    InsideObstacle {
        /// The obstacle of the deepest intrusion of the best solution.
        obstacle: String,
        /// How far inside the safety distance (and padding) the best solution is, m.
        depth_m: f64,
    },
}

/// A reachable goal: its joint positions and their least clearance beyond the safety distance (m; infinite
/// without obstacles).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reach {
    /// Joint positions reaching the pose, rad.
    pub q: [f64; 6],
    /// Least signed distance beyond every obstacle's keep-out, m.
    pub clearance: f64,
}

/// The joint positions nearest `current` (rad) that put the TCP at (`position`, `orientation`) within the limits
/// `q_min`/`q_max` and keep the safety distance from every obstacle of `world` (its poses and paddings as they stand).
pub fn reach_pose(
    world: &WorldModel,
    q_min: &[f64; 6],
    q_max: &[f64; 6],
    current: &[f64; 6],
    position: DVec3,
    orientation: DQuat,
) -> Result<Reach, Unreachable> {
    if !(position.is_finite() && orientation.is_finite()) {
        return Err(Unreachable::NotFinite);
    }
    let norm = orientation.length();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(Unreachable::BadQuaternion { norm });
    }
    let target = (position, orientation.normalize());
    let robot = world.robot();
    let fk = |q: &[f64; 6]| {
        let k = robot.fk(q);
        (k.tcp_position, k.tcp_orientation)
    };
    let within = |q: &[f64; 6]| (0..6).all(|j| (q_min[j]..=q_max[j]).contains(&q[j]));
    let mut solutions: Vec<[f64; 6]> = Vec::with_capacity(LANES);
    let mut seeds = vec![*current];
    seeds.extend(BRANCH_SEEDS.iter().map(|s| {
        let mut s = *s;
        if s[0] == 0.0 {
            s[0] = current[0];
        }
        s
    }));
    for seed in &seeds {
        let Some(mut q) = ik::inverse_kinematics(&fk, target, seed) else {
            continue;
        };
        // A solution a whole turn away from the limits' range may be one within it.
        for j in 0..6 {
            let tau = std::f64::consts::TAU;
            while q[j] > q_max[j] && q[j] - tau >= q_min[j] {
                q[j] -= tau;
            }
            while q[j] < q_min[j] && q[j] + tau <= q_max[j] {
                q[j] += tau;
            }
        }
        if within(&q)
            && !solutions
                .iter()
                .any(|s| s.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-3))
        {
            solutions.push(q);
        }
    }
    if solutions.is_empty() {
        return Err(Unreachable::OutOfReach {
            distance: position.length(),
        });
    }
    let ranked = clearances(world, &solutions);
    let dist = |q: &[f64; 6]| {
        q.iter()
            .zip(current)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
    };
    let best = solutions
        .iter()
        .zip(&ranked)
        .filter(|(_, (c, _))| *c >= 0.0)
        .min_by(|a, b| dist(a.0).total_cmp(&dist(b.0)));
    if let Some((q, (c, _))) = best {
        return Ok(Reach {
            q: *q,
            clearance: *c,
        });
    }
    let (c, obstacle) = ranked
        .iter()
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .cloned()
        .unwrap_or((f64::NEG_INFINITY, None));
    Err(Unreachable::InsideObstacle {
        obstacle: obstacle.unwrap_or_default(),
        depth_m: -c,
    })
}

/// Checks joint positions against the limits and the obstacles' safety distance.
pub fn check_joints(
    world: &WorldModel,
    q_min: &[f64; 6],
    q_max: &[f64; 6],
    q: &[f64; 6],
) -> Result<Reach, Unreachable> {
    if q.iter().any(|v| !v.is_finite()) {
        return Err(Unreachable::NotFinite);
    }
    if let Some(j) = (0..6).find(|&j| !(q_min[j]..=q_max[j]).contains(&q[j])) {
        return Err(Unreachable::OutsideJointLimits {
            joint: j,
            q: q[j],
            min: q_min[j],
            max: q_max[j],
        });
    }
    let (c, obstacle) = clearances(world, &[*q])[0].clone();
    if c < 0.0 {
        return Err(Unreachable::InsideObstacle {
            obstacle: obstacle.unwrap_or_default(),
            depth_m: -c,
        });
    }
    Ok(Reach {
        q: *q,
        clearance: c,
    })
}

/// Per configuration (at most [`LANES`]): the least robot–obstacle distance beyond the keep-out (m) and the
/// obstacle it is to.
fn clearances(world: &WorldModel, qs: &[[f64; 6]]) -> Vec<(f64, Option<String>)> {
    let n = qs.len().min(LANES);
    let mut block = QBlock::new(1, world.dof());
    // Lanes past the configurations repeat the last one.
    for l in 0..LANES {
        let q = &qs[l.min(n - 1)];
        for (j, &qj) in q.iter().enumerate().take(world.dof()) {
            block.q_mut(0, j)[l] = qj as f32;
        }
    }
    let mut out = RolloutBlock::new(world, 1);
    world.rollout(&block, &mut out);
    let mut result = vec![(f64::INFINITY, None::<String>); n];
    for (p, info) in world.pairs().iter().enumerate() {
        let PairKind::RobotObstacle { obstacle, .. } = info.kind else {
            continue;
        };
        if info.excluded {
            continue;
        }
        let d = out.dist(0, p);
        for (l, r) in result.iter_mut().enumerate() {
            let dl = d[l] as f64;
            if dl < r.0 {
                *r = (dl, world.obstacle_name(obstacle).map(str::to_string));
            }
        }
    }
    result
}

/// A scene goal that no pose within its tolerances can reach safely.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "goal {goal} at ({:.3}, {:.3}, {:.3}): {why}; no pose within its tolerances ({:.1} mm, {:.3} rad) is reachable either",
    position.x, position.y, position.z, pos_tolerance * 1e3, rot_tolerance
)]
pub struct GoalUnreachable {
    /// The goal, counted from 1 as people count them.
    pub goal: usize,
    /// Its position, m.
    pub position: DVec3,
    /// Its tolerances, m and rad.
    pub pos_tolerance: f64,
    /// ...
    pub rot_tolerance: f64,
    /// Why its exact pose is not reachable.
    pub why: Unreachable,
}

/// Checks a scene's goals in turn from its start joints, in the world model `world` of the scene (obstacles at
/// their scene poses): each needs a pose within its tolerances that [`reach_pose`] accepts. The exact pose is tried
/// first, then the pose moved by 90 % of its position tolerance along, and turned by 90 % of its orientation
/// tolerance about, each axis of the goal frame, alone and combined (a sufficient search, not an exhaustive one: a
/// goal it passes is reachable; one it refuses has no reachable pose among 49 spread over its tolerance region).
pub fn check_goals(
    world: &WorldModel,
    start: &[f64; 6],
    goals: &[super::Goal],
) -> Result<(), GoalUnreachable> {
    let limits = world.robot().position_limits();
    let q_min: [f64; 6] = std::array::from_fn(|j| limits[j][0]);
    let q_max: [f64; 6] = std::array::from_fn(|j| limits[j][1]);
    let mut seed = *start;
    for (i, g) in goals.iter().enumerate() {
        let exact = reach_pose(world, &q_min, &q_max, &seed, g.position, g.orientation);
        let why = match exact {
            Ok(r) => {
                seed = r.q;
                continue;
            }
            Err(e @ (Unreachable::NotFinite | Unreachable::BadQuaternion { .. })) => {
                return Err(GoalUnreachable {
                    goal: i + 1,
                    position: g.position,
                    pos_tolerance: g.pos_tolerance,
                    rot_tolerance: g.rot_tolerance,
                    why: e,
                });
            }
            Err(e) => e,
        };
        let axes = [
            DVec3::X,
            DVec3::Y,
            DVec3::Z,
            -DVec3::X,
            -DVec3::Y,
            -DVec3::Z,
        ];
        let q0 = g.orientation.normalize();
        let shifts =
            std::iter::once(DVec3::ZERO).chain(axes.iter().map(|a| *a * 0.9 * g.pos_tolerance));
        let turns: Vec<DQuat> = std::iter::once(DQuat::IDENTITY)
            .chain(
                axes.iter()
                    .map(|a| DQuat::from_axis_angle(*a, 0.9 * g.rot_tolerance)),
            )
            .collect();
        let found = shifts
            .flat_map(|d| turns.iter().map(move |t| (d, *t)))
            .skip(1)
            .find_map(|(d, t)| {
                let o = q0 * t;
                reach_pose(world, &q_min, &q_max, &seed, g.position + o * d, o).ok()
            });
        match found {
            Some(r) => seed = r.q,
            None => {
                return Err(GoalUnreachable {
                    goal: i + 1,
                    position: g.position,
                    pos_tolerance: g.pos_tolerance,
                    rot_tolerance: g.rot_tolerance,
                    why,
                });
            }
        }
    }
    Ok(())
}

/// [`check_goals`] for a scene's own goals (reach and offline tasks) from its start joints; push tasks and arms of
/// another axis count pass.
pub fn check_scene_goals(scene: &super::Scene, world: &WorldModel) -> Result<(), GoalUnreachable> {
    if scene.task.kind == super::TaskKind::Push || scene.start_q.len() != 6 || world.dof() != 6 {
        return Ok(());
    }
    let start: [f64; 6] = std::array::from_fn(|j| scene.start_q[j]);
    check_goals(world, &start, &scene.task.goals)
}
