//! The planner on the shipped thesis scenes (config/scenes), through the world model.

use glam::{DQuat, DVec3};
use planner::bernstein;
use planner::{Overrides, PlanState, Planner};
use sim_backend::world::geometry::capsule_shape;
use sim_backend::world::truth::TruthModel;
use sim_backend::world::{Iso, PairKind, Scene};
use std::path::PathBuf;

fn scene(name: &str) -> Scene {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../config/scenes")
        .join(format!("{name}.toml"));
    Scene::load(&p).unwrap_or_else(|e| panic!("{e}"))
}

fn start(s: &Scene) -> PlanState {
    let mut q = [0.0; 6];
    q.copy_from_slice(&s.start_q);
    PlanState {
        q,
        ..Default::default()
    }
}

#[test]
fn offline_wall_plan_is_collision_free_and_reaches_the_goal() {
    let s = scene("offline_wall");
    let mut p = Planner::new(&s, &Overrides::default()).unwrap();
    let t = std::time::Instant::now();
    let plan = p.tick(&start(&s)).unwrap().clone();
    eprintln!(
        "offline: {:?} cost {:?} clearance {}",
        t.elapsed(),
        plan.cost_per_iteration,
        plan.min_clearance
    );
    let last = plan.q.last().unwrap();
    let k = p.world().robot().fk(last);
    let g = &s.task.goals[0];
    let pos_err = (k.tcp_position - g.position).length();
    let rot_err = 2.0 * k.tcp_orientation.dot(g.orientation).abs().min(1.0).acos();
    eprintln!(
        "pos err {pos_err} rot err {rot_err} terms {:?} {:?}",
        p.term_names(),
        plan.terms
    );
    assert!(plan.min_clearance > 0.0);
    assert!(pos_err < 0.05, "{pos_err}");
    assert!(rot_err < 0.2, "{rot_err}");
    let c = &plan.cost_per_iteration;
    assert!(c[c.len() - 1] < 0.6 * c[0], "cost must fall: {c:?}");
}

/// True clearance (m, no padding) of the robot at `q` to obstacle `idx` at its current pose in `p`'s world.
fn clearance_to(p: &Planner, s: &Scene, idx: usize, q: &[f64; 6]) -> f64 {
    let world = p.world();
    let kin = world.robot().fk(q);
    let pose = world.obstacle_pose(idx).unwrap();
    world
        .pairs()
        .iter()
        .filter_map(|pair| match pair.kind {
            PairKind::RobotObstacle { capsule, obstacle } if obstacle == idx => Some(
                capsule_shape(&kin.capsules[capsule], &s.obstacles[idx].shape, &pose),
            ),
            _ => None,
        })
        .fold(f64::INFINITY, f64::min)
}

/// The reaction scene's planner with its sphere put `gap` m from the robot at the start (beside the gripper).
fn sphere_beside_the_gripper(s: &Scene, ov: &Overrides, gap: f64) -> (Planner, usize) {
    let mut p = Planner::new(s, ov).unwrap();
    let idx = p.world().obstacle_by_name("intruder").unwrap();
    let q0 = start(s).q;
    let tcp = p.world().robot().fk(&q0).tcp_position;
    // Slide the sphere in along +x, level with the gripper body, until it is `gap` from the robot.
    let (mut far, mut near) = (0.4, 0.0);
    for _ in 0..60 {
        let mid = 0.5 * (far + near);
        let pos = tcp + DVec3::new(mid, 0.0, 0.07);
        p.world_mut()
            .set_obstacle_pose(idx, &Iso::from_pos_quat(pos, DQuat::IDENTITY));
        if clearance_to(&p, s, idx, &q0) > gap {
            far = mid;
        } else {
            near = mid;
        }
    }
    (p, idx)
}

#[test]
fn inside_the_padding_the_first_servo_period_already_moves_away() {
    let s = scene("reaction");
    let padding = s.collision.padding;
    assert!(padding > 0.015);
    let q0 = start(&s);
    let horizon = s.planner.dt * s.planner.steps as f64;
    for seed in 1..=5 {
        let ov = Overrides {
            seed: Some(seed),
            ..Default::default()
        };
        let (mut p, idx) = sphere_beside_the_gripper(&s, &ov, 0.015);
        let c0 = clearance_to(&p, &s, idx, &q0.q);
        assert!((c0 - 0.015).abs() < 1e-4, "{c0}");
        let plan = p.tick(&q0).unwrap().clone();
        assert_eq!(plan.candidates, 5, "braking and four escapes");
        // One servo period (8 ms) into the plan the robot is already farther from the sphere, and at the first
        // grid point farther still.
        let q_at = |t: f64| -> [f64; 6] {
            std::array::from_fn(|j| bernstein::eval(&plan.coefficients[j], horizon, t).0)
        };
        let c_servo = clearance_to(&p, &s, idx, &q_at(0.008));
        let c_grid = clearance_to(&p, &s, idx, &plan.q[1]);
        assert!(
            c_servo > c0 && c_grid > c_servo,
            "seed {seed}: clearance {c0} -> {c_servo} (8 ms) -> {c_grid} (0.1 s)"
        );
    }
}

#[test]
fn escape_candidates_only_inside_a_padding_and_only_when_enabled() {
    let s = scene("reaction");
    let q0 = start(&s);
    let (mut far, _) = sphere_beside_the_gripper(&s, &Overrides::default(), 0.05);
    assert_eq!(far.tick(&q0).unwrap().candidates, 0, "5 cm away: none");
    let off = Overrides {
        escape: Some(false),
        ..Default::default()
    };
    let (mut p, _) = sphere_beside_the_gripper(&s, &off, 0.015);
    assert_eq!(p.tick(&q0).unwrap().candidates, 0, "escape = false");
}

/// Least distance of the official meshes (and tool shapes) at `q` to obstacle `idx` at `pose`, m: the simulated
/// world's judgement (`sim_backend::world::truth`), not the planner's capsules.
fn true_clearance(truth: &TruthModel, idx: usize, pose: &Iso, q: &[f64; 6]) -> f64 {
    let placed = truth.place(q);
    (0..truth.parts().len())
        .map(|i| truth.obstacle_distance(&placed, i, idx, pose))
        .fold(f64::INFINITY, f64::min)
}

/// The reaction_ahead sphere `gap` m beside the gripper at `q` (level with the gripper body, on +x), coming at it at
/// 0.26 m/s, in `p`'s world (pose and predicted motion, as urcem-planner sets them from mocap). Returns the pose.
fn sphere_coming_at_the_gripper(
    p: &mut Planner,
    s: &Scene,
    idx: usize,
    q: &[f64; 6],
    gap: f64,
    v: DVec3,
) -> Iso {
    let tcp = p.world().robot().fk(q).tcp_position;
    let (mut far, mut near) = (0.4, 0.0);
    let mut pose = Iso::from_pos_quat(tcp, DQuat::IDENTITY);
    for _ in 0..60 {
        let mid = 0.5 * (far + near);
        pose = Iso::from_pos_quat(tcp + DVec3::new(mid, 0.0, 0.07), DQuat::IDENTITY);
        p.world_mut().set_obstacle_pose(idx, &pose);
        if clearance_to(p, s, idx, q) > gap {
            far = mid;
        } else {
            near = mid;
        }
    }
    let dt = s.planner.dt;
    p.world_mut().set_obstacle_motion(idx, v, dt, dt);
    pose
}

/// How much farther from the sphere the plan's first grid point must be than the arm now, m.
const AWAY_M: f64 = 0.002;

/// Ticks (8 ms apart, the arm following each plan exactly) from an obstacle entering the plan further ahead until
/// the arm's motion moves away from it in the official meshes; None within `max_ticks`. Also returns the first
/// tick's intrusion.
fn ticks_until_moving_away(
    seed: u64,
    escape: bool,
    max_ticks: usize,
) -> (Option<usize>, planner::Intrusion) {
    let s = scene("reaction_ahead");
    let truth = TruthModel::new(&s).unwrap();
    let ov = Overrides {
        seed: Some(seed),
        escape: Some(escape),
        ..Default::default()
    };
    let mut p = Planner::new(&s, &ov).unwrap();
    let idx = p.world().obstacle_by_name("intruder").unwrap();
    const PERIOD: f64 = 0.008;
    let advance = |plan: &planner::Plan, t_ns: u64| -> PlanState {
        let horizon = plan.dt * (plan.q.len() - 1) as f64;
        let mut st = PlanState {
            t_ns: t_ns + (PERIOD * 1e9) as u64,
            ..Default::default()
        };
        for j in 0..6 {
            let (q, qd, qdd) = bernstein::eval(&plan.coefficients[j], horizon, PERIOD);
            (st.q[j], st.qd[j], st.qdd[j]) = (q, qd, qdd);
        }
        st
    };
    // Hold the goal with the sphere far away until the arm is settled.
    let mut st = start(&s);
    for _ in 0..500 {
        let plan = p.tick(&st).unwrap().clone();
        st = advance(&plan, st.t_ns);
    }
    let speed = st.qd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(
        speed < 0.03,
        "seed {seed}: the arm holds its goal before the sphere comes ({speed} rad/s)"
    );
    // The sphere appears 6 cm beside the gripper, coming at it: the start is clear of the 2 cm padding, the
    // sphere's predicted motion reaches the held plan 0.2 s ahead.
    let v = DVec3::new(-0.26, 0.0, 0.0);
    let mut pose = sphere_coming_at_the_gripper(&mut p, &s, idx, &st.q, 0.06, v);
    assert!(true_clearance(&truth, idx, &pose, &st.q) > s.collision.padding);
    let mut first = planner::Intrusion::None;
    for n in 0..max_ticks {
        let plan = p.tick(&st).unwrap().clone();
        if n == 0 {
            first = plan.intrusion;
        }
        let next = advance(&plan, st.t_ns);
        // The published plan's first grid point (0.1 s on), the sphere held where it truly is: away means farther
        // by more than a holding plan's jitter.
        let gained = true_clearance(&truth, idx, &pose, &plan.q[1])
            - true_clearance(&truth, idx, &pose, &st.q);
        eprintln!(
            "  escape {escape} seed {seed} tick {n}: first grid point {:.2} mm farther, best candidate {:?}",
            gained * 1e3,
            plan.best_candidate
        );
        if gained > AWAY_M {
            return (Some(n), first);
        }
        st = next;
        pose.pos += v * PERIOD;
        p.world_mut().set_obstacle_pose(idx, &pose);
        p.world_mut()
            .set_obstacle_motion(idx, v, s.planner.dt, s.planner.dt);
    }
    (None, first)
}

#[test]
fn an_obstacle_entering_the_plan_ahead_turns_the_arm_away_within_two_ticks() {
    for seed in 1..=4 {
        let (n, intrusion) = ticks_until_moving_away(seed, true, 10);
        let (off, _) = ticks_until_moving_away(seed, false, 10);
        eprintln!(
            "seed {seed}: intrusion {intrusion:?}, away after tick {n:?} (escape off: {off:?})"
        );
        assert!(
            matches!(intrusion, planner::Intrusion::Ahead { step } if step >= 1),
            "seed {seed}: the start is clear, the plan is entered ahead: {intrusion:?}"
        );
        assert!(
            n.is_some_and(|n| n < 2),
            "seed {seed}: the arm must move away (official meshes) within 2 ticks, got {n:?}"
        );
    }
}

/// Plans (as bit patterns) of 40 ticks of the reaction_ahead scene with a sphere coming at the held gripper, run in
/// a pool of `threads`, and how many of them added escape candidates for an intrusion ahead.
fn ahead_plans(seed: u64, threads: usize) -> (Vec<Vec<u64>>, usize) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let s = scene("reaction_ahead");
        let ov = Overrides {
            seed: Some(seed),
            ..Default::default()
        };
        let mut p = Planner::new(&s, &ov).unwrap();
        let idx = p.world().obstacle_by_name("intruder").unwrap();
        let mut st = start(&s);
        let step = |plan: &planner::Plan, st: &PlanState| -> PlanState {
            let horizon = plan.dt * (plan.q.len() - 1) as f64;
            let mut next = PlanState {
                t_ns: st.t_ns + 8_000_000,
                ..Default::default()
            };
            for j in 0..6 {
                (next.q[j], next.qd[j], next.qdd[j]) =
                    bernstein::eval(&plan.coefficients[j], horizon, 0.008);
            }
            next
        };
        for _ in 0..200 {
            let plan = p.tick(&st).unwrap().clone();
            st = step(&plan, &st);
        }
        let v = DVec3::new(-0.26, 0.0, 0.0);
        let mut pose = sphere_coming_at_the_gripper(&mut p, &s, idx, &st.q, 0.06, v);
        let (mut out, mut ahead) = (Vec::new(), 0);
        for _ in 0..40 {
            let plan = p.tick(&st).unwrap().clone();
            if matches!(plan.intrusion, planner::Intrusion::Ahead { .. }) && plan.candidates > 0 {
                ahead += 1;
            }
            let mut bits: Vec<u64> = plan.q.iter().flatten().map(|x| x.to_bits()).collect();
            bits.extend(plan.coefficients.iter().flatten().map(|x| x.to_bits()));
            bits.push(plan.cost.to_bits());
            out.push(bits);
            st = step(&plan, &st);
            pose.pos += v * 0.008;
            p.world_mut().set_obstacle_pose(idx, &pose);
            p.world_mut()
                .set_obstacle_motion(idx, v, s.planner.dt, s.planner.dt);
        }
        (out, ahead)
    })
}

#[test]
fn plans_with_escape_candidates_ahead_are_bit_identical_for_one_and_three_threads() {
    let (one, ahead) = ahead_plans(3, 1);
    assert!(ahead > 0, "the sphere must enter the plan ahead");
    let (three, ahead3) = ahead_plans(3, 3);
    assert_eq!(ahead, ahead3);
    assert!(one == three, "thread count changed the plans");
    let (again, _) = ahead_plans(3, 1);
    assert!(one == again, "the same seed must plan the same");
}
