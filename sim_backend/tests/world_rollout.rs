//! The f32 SoA batch rollout against the f64 scalar reference, lane by lane, on every shipped scene.

#![allow(clippy::needless_range_loop)]

use std::path::Path;

use glam::{DQuat, DVec3};
use sim_backend::world::{Iso, LANES, PairKind, QBlock, RolloutBlock, Scene, WorldModel};
use test_support::rng::Lcg as Rng;

fn scene(name: &str) -> Scene {
    Scene::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../config/scenes/{name}.toml")),
    )
    .unwrap()
}

/// Random smooth-ish trajectories: start near `q0` (spread `spread` rad), random velocity per lane.
fn random_block(rng: &mut Rng, q0: &[f64], steps: usize, spread: f64, speed: f64) -> QBlock {
    let dof = q0.len();
    let mut q = QBlock::new(steps, dof);
    for lane in 0..LANES {
        for j in 0..dof {
            let start = q0[j] + spread * (2.0 * rng.unit() - 1.0);
            let v = speed * (2.0 * rng.unit() - 1.0);
            for s in 0..steps {
                q.q_mut(s, j)[lane] = (start + v * s as f64 * 0.05) as f32;
            }
        }
    }
    q
}

fn compare(wm: &WorldModel, q: &QBlock, what: &str) -> (usize, usize) {
    let steps = q.steps();
    let mut fast = RolloutBlock::new(wm, steps);
    let mut slow = RolloutBlock::new(wm, steps);
    wm.rollout(q, &mut fast);
    wm.rollout_reference(q, &mut slow);
    let (mut close, mut neg) = (0, 0);
    for s in 0..steps {
        for l in 0..LANES {
            for k in 0..3 {
                let (a, b) = (fast.tcp_pos(s)[k][l], slow.tcp_pos(s)[k][l]);
                assert!(
                    (a - b).abs() < 2e-5,
                    "{what}: tcp[{k}] step {s} lane {l}: {a} vs {b}"
                );
            }
            let dot: f32 = (0..4)
                .map(|k| fast.tcp_quat(s)[k][l] * slow.tcp_quat(s)[k][l])
                .sum();
            assert!(
                dot.abs() > 1.0 - 1e-5,
                "{what}: quat step {s} lane {l}: |dot| {dot}"
            );
            for p in 0..wm.n_pairs() {
                let (a, b) = (fast.dist(s, p)[l], slow.dist(s, p)[l]);
                assert!(
                    (a - b).abs() < 1e-4,
                    "{what}: pair {p} {:?} step {s} lane {l}: {a} vs {b}",
                    wm.pairs()[p]
                );
                assert!(a <= wm.margin() as f32);
                if b < (wm.margin() as f32) - 1e-3 {
                    close += 1;
                }
                if b < 0.0 {
                    neg += 1;
                }
            }
            for i in 0..wm.n_pushables() {
                for k in 0..3 {
                    let (a, b) = (fast.pushable_pos(s, i)[k][l], slow.pushable_pos(s, i)[k][l]);
                    assert!(
                        (a - b).abs() < 1e-4,
                        "{what}: pushable {i}[{k}] step {s} lane {l}: {a} vs {b}"
                    );
                }
            }
        }
    }
    // the portable code path is bit-identical to the dispatched one
    let mut port = RolloutBlock::new(wm, steps);
    wm.rollout_portable(q, &mut port);
    for s in 0..steps {
        for p in 0..wm.n_pairs() {
            assert_eq!(
                fast.dist(s, p),
                port.dist(s, p),
                "{what}: portable path differs"
            );
        }
        for k in 0..3 {
            assert_eq!(fast.tcp_pos(s)[k], port.tcp_pos(s)[k]);
        }
        for k in 0..4 {
            assert_eq!(fast.tcp_quat(s)[k], port.tcp_quat(s)[k]);
        }
    }
    (close, neg)
}

#[test]
fn fast_rollout_matches_reference_on_all_scenes() {
    for name in [
        "offline_wall",
        "collision_avoidance",
        "push",
        "moving_obstacle",
    ] {
        let sc = scene(name);
        let wm = WorldModel::new(&sc);
        let mut rng = Rng(11);
        let (close, neg) = compare_random_blocks(&wm, &sc, &mut rng, 60, name);
        assert!(
            close > 100 && neg > 10,
            "{name}: exercise near and penetrating pairs ({close} near, {neg} negative)"
        );
    }
}

/// `compare` on `blocks` random blocks, alternately near the start pose and anywhere within ±π; the summed counts
/// of near and penetrating pairs.
fn compare_random_blocks(
    wm: &WorldModel,
    sc: &Scene,
    rng: &mut Rng,
    blocks: usize,
    name: &str,
) -> (usize, usize) {
    let (mut close, mut neg) = (0, 0);
    for i in 0..blocks {
        let (spread, q0) = if i % 2 == 0 {
            (0.6, sc.start_q.clone())
        } else {
            (std::f64::consts::PI, vec![0.0; 6])
        };
        let q = random_block(rng, &q0, 8, spread, 0.8);
        let (c, n) = compare(wm, &q, name);
        close += c;
        neg += n;
    }
    (close, neg)
}

#[test]
fn pairs_cover_obstacles_pushables_and_self_pairs() {
    let sc = scene("push");
    let wm = WorldModel::new(&sc);
    let robot = &sc.robot;
    let moving = robot.capsules().iter().filter(|c| c.body > 0).count();
    let n_obs = wm
        .pairs()
        .iter()
        .filter(|p| matches!(p.kind, PairKind::RobotObstacle { .. }))
        .count();
    let push: Vec<_> = wm
        .pairs()
        .iter()
        .filter(|p| matches!(p.kind, PairKind::RobotPushable { .. }))
        .collect();
    let selfp = wm
        .pairs()
        .iter()
        .filter(|p| matches!(p.kind, PairKind::SelfCollision { .. }))
        .count();
    assert_eq!(n_obs, moving * sc.obstacles.len());
    assert_eq!(push.len(), moving);
    assert!(
        push.iter().all(|p| p.excluded),
        "push scene excludes robot-ball contact from the collision cost"
    );
    assert_eq!(selfp, robot.self_pairs().len());
    assert!(
        wm.pairs()
            .iter()
            .filter(|p| !matches!(p.kind, PairKind::RobotPushable { .. }))
            .all(|p| !p.excluded)
    );
}

/// Swing the base so the gripper sweeps through the ball (placed at the gripper's height: the contact model
/// keeps an object's height and clamps it to the support's top face in the plane).
#[test]
fn robot_pushes_the_ball_and_it_stays_on_the_table() {
    let sc = scene("push");
    let mut wm = WorldModel::new(&sc);
    let robot = &sc.robot;
    let ball0 = sc.pushables[0].position;
    let mut qm = sc.start_q.clone();
    qm[0] += 0.15;
    let k = robot.fk(&qm);
    let start = k.tcp_position + DVec3::new(0.0, 0.0, 0.05);
    assert!(wm.set_pushable(0, start));
    let steps = 30;
    let mut q = QBlock::new(steps, 6);
    for s in 0..steps {
        for j in 0..6 {
            let mut v = sc.start_q[j];
            if j == 0 {
                v += 0.3 * (s as f64 / steps as f64);
            }
            *q.q_mut(s, j) = [v as f32; LANES];
        }
    }
    let mut out = RolloutBlock::new(&wm, steps);
    wm.rollout(&q, &mut out);
    let mut moved = 0.0f32;
    for s in 0..steps {
        let p = out.pushable_pos(s, 0);
        let d = ((p[0][0] - start.x as f32).powi(2) + (p[1][0] - start.y as f32).powi(2)).sqrt();
        moved = moved.max(d);
        assert!(
            (p[2][0] - start.z as f32).abs() < 1e-6,
            "ball left the table plane"
        );
        assert!(
            p[0][0].abs() <= 0.625 + 1e-5 && (p[1][0] + 0.386).abs() <= 0.546 + 1e-5,
            "ball off the table"
        );
    }
    assert!(
        moved > 0.01,
        "the sweep should push the ball (moved {moved} m)"
    );
    let mut slow = RolloutBlock::new(&wm, steps);
    wm.rollout_reference(&q, &mut slow);
    for s in 0..steps {
        for k in 0..3 {
            assert!((out.pushable_pos(s, 0)[k][0] - slow.pushable_pos(s, 0)[k][0]).abs() < 1e-4);
        }
    }
    // a ball far away does not move
    assert!(wm.set_pushable(0, DVec3::new(0.5, -0.8, ball0.z)));
    wm.rollout(&q, &mut out);
    assert_eq!(out.pushable_pos(steps - 1, 0)[0][0], 0.5);
}

#[test]
fn moving_obstacles_match_the_reference_on_all_scenes() {
    // Every obstacle of every scene (spheres, boxes, capsules, planes) predicted to move.
    for name in [
        "offline_wall",
        "collision_avoidance",
        "push",
        "moving_obstacle",
    ] {
        let sc = scene(name);
        let mut wm = WorldModel::new(&sc);
        let mut rng = Rng(29);
        for i in 0..wm.n_obstacles() {
            let v = DVec3::new(rng.unit() - 0.5, rng.unit() - 0.5, rng.unit() - 0.5) * 0.8;
            assert!(wm.set_obstacle_motion(i, v, 0.03, 0.1));
            assert_eq!(wm.obstacle_velocity(i), Some(v));
        }
        let (close, neg) = compare_random_blocks(&wm, &sc, &mut rng, 40, name);
        assert!(
            close > 50 && neg > 5,
            "{name}: exercise near and penetrating pairs ({close} near, {neg} negative)"
        );
    }
}

#[test]
fn safety_distance_and_padding_keep_obstacles_that_much_further_away() {
    let sc = scene("collision_avoidance");
    let mut bare = sc.clone();
    bare.collision.safety_distance = 0.0;
    bare.collision.self_safety_distance = 0.0;
    // the large sphere followed by mocap: padding on top of the safety distance; the rest static
    let tracked = sc.obstacle_by_name("sphere_large").unwrap();
    let mut padded = sc.clone();
    padded.obstacles[tracked].mocap_body = Some("ball".into());
    padded.collision.padding = 0.03;
    let (plain, pad) = (WorldModel::new(&bare), WorldModel::new(&padded));
    let mut rng = Rng(5);
    let q = random_block(&mut rng, &sc.start_q, 8, 0.6, 0.8);
    compare(&pad, &q, "padded");
    let (mut a, mut b) = (RolloutBlock::new(&plain, 8), RolloutBlock::new(&pad, 8));
    plain.rollout(&q, &mut a);
    pad.rollout(&q, &mut b);
    let (sd, ssd) = (
        sc.collision.safety_distance as f32,
        sc.collision.self_safety_distance as f32,
    );
    assert!(sd > 0.0 && ssd > 0.0, "defaults are on");
    let mut checked = [0; 3];
    for (p, info) in plain.pairs().iter().enumerate() {
        for s in 0..8 {
            for l in 0..LANES {
                let (d0, d1) = (a.dist(s, p)[l], b.dist(s, p)[l]);
                match info.kind {
                    PairKind::RobotObstacle { obstacle, .. } if d0 < 0.099 => {
                        let extra = if obstacle == tracked { sd + 0.03 } else { sd };
                        assert!((d0 - extra - d1).abs() < 1e-5, "pair {p}: {d0} -> {d1}");
                        checked[usize::from(obstacle == tracked)] += 1;
                    }
                    PairKind::SelfCollision { .. } if d0 < 0.099 => {
                        assert!((d0 - ssd - d1).abs() < 1e-5, "self pair {p}: {d0} -> {d1}");
                        checked[2] += 1;
                    }
                    _ => {}
                }
            }
        }
    }
    assert!(
        checked.iter().all(|c| *c > 0) && checked[0] + checked[1] > 20,
        "{checked:?}"
    );
}

#[test]
fn an_approaching_obstacle_closes_in_along_the_rollout() {
    let sc = scene("moving_obstacle");
    let mut wm = WorldModel::new(&sc);
    let idx = wm.obstacle_by_mocap("obstacle").unwrap();
    let steps = 8;
    let mut q = QBlock::new(steps, 6);
    q.fill(&sc.start_q);
    let mut out = RolloutBlock::new(&wm, steps);
    let tcp = sc.robot.fk(&sc.start_q).tcp_position;
    let gripper = wm
        .pairs()
        .iter()
        .position(|p| matches!(p.kind, PairKind::RobotObstacle { obstacle, capsule } if obstacle == idx && sc.robot.capsules()[capsule].link == "tool0"))
        .unwrap();
    // 0.2 m from the TCP along +x, coming at 0.2 m/s: the arm at rest sees the distance shrink step by step.
    let at = Iso::from_pos_quat(tcp + DVec3::new(0.2, 0.0, 0.0), DQuat::IDENTITY);
    assert!(wm.set_obstacle_pose(idx, &at));
    wm.rollout(&q, &mut out);
    let static_d: Vec<f32> = (0..steps).map(|s| out.dist(s, gripper)[0]).collect();
    assert!(static_d.windows(2).all(|w| w[0] == w[1]), "{static_d:?}");
    // Where the sphere will be at each step, placed there statically: the nearest point of its path.
    let ahead: Vec<f32> = (0..steps)
        .map(|s| {
            let p = tcp + DVec3::new(0.2 - 0.2 * (0.1 + 0.1 * s as f64), 0.0, 0.0);
            wm.set_obstacle_pose(idx, &Iso::from_pos_quat(p, DQuat::IDENTITY));
            wm.rollout(&q, &mut out);
            out.dist(0, gripper)[0]
        })
        .collect();
    wm.set_obstacle_pose(idx, &at);
    assert!(wm.set_obstacle_motion(idx, DVec3::new(-0.2, 0.0, 0.0), 0.1, 0.1));
    wm.rollout(&q, &mut out);
    let moving: Vec<f32> = (0..steps).map(|s| out.dist(s, gripper)[0]).collect();
    for s in 0..steps {
        assert!(
            (moving[s] - ahead[s]).abs() < 1e-5,
            "step {s}: {moving:?} vs {ahead:?}"
        );
    }
    assert!(moving.windows(2).all(|w| w[1] <= w[0]), "{moving:?}");
    assert!(moving[steps - 1] < 0.0 && moving[0] > 0.0, "{moving:?}");
    // Moving away: the current position stays occupied.
    assert!(wm.set_obstacle_motion(idx, DVec3::new(0.2, 0.0, 0.0), 0.1, 0.1));
    wm.rollout(&q, &mut out);
    // (The swept capsule's distance is computed by the segment kernel, the static sphere's by the point kernel:
    // equal up to f32 rounding, which depends on the vector ISA the dispatch picked.)
    for s in 0..steps {
        let d = out.dist(s, gripper)[0];
        assert!(
            (d - static_d[s]).abs() < 1e-6,
            "step {s}: {d} vs {}",
            static_d[s]
        );
    }
    // Bad motions are refused and change nothing; clearing makes it static again.
    assert!(!wm.set_obstacle_motion(idx, DVec3::new(f64::NAN, 0.0, 0.0), 0.1, 0.1));
    assert!(!wm.set_obstacle_motion(idx, DVec3::X, -1.0, 0.1));
    assert!(!wm.set_obstacle_motion(99, DVec3::X, 0.1, 0.1));
    assert!(wm.clear_obstacle_motion(idx));
    assert_eq!(wm.obstacle_velocity(idx), Some(DVec3::ZERO));
    wm.rollout(&q, &mut out);
    assert_eq!(out.dist(steps - 1, gripper)[0], static_d[steps - 1]);
}

#[test]
fn live_updates_move_and_inflate_obstacles() {
    let sc = scene("moving_obstacle");
    let mut wm = WorldModel::new(&sc);
    let idx = wm.obstacle_by_mocap("obstacle").unwrap();
    assert_eq!(wm.obstacle_by_name("intruder"), Some(idx));
    let mut q = QBlock::new(2, 6);
    q.fill(&sc.start_q);
    let mut out = RolloutBlock::new(&wm, 2);
    let tcp = sc.robot.fk(&sc.start_q).tcp_position;
    let pair = wm
        .pairs()
        .iter()
        .position(|p| matches!(p.kind, PairKind::RobotObstacle { obstacle, capsule } if obstacle == idx && sc.robot.capsules()[capsule].link == "tool0"))
        .unwrap();
    // 0.08 m below the TCP (gripper capsule tip is ~0.005 m beyond... above the TCP along the tool axis)
    let at = Iso::from_pos_quat(tcp + DVec3::new(0.0, 0.0, 0.3), DQuat::IDENTITY);
    assert!(wm.set_obstacle_pose(idx, &at));
    wm.rollout(&q, &mut out);
    let far = out.dist(0, pair)[0];
    let at = Iso::from_pos_quat(tcp + DVec3::new(0.15, 0.0, 0.0), DQuat::IDENTITY);
    wm.set_obstacle_pose(idx, &at);
    wm.rollout(&q, &mut out);
    let near = out.dist(0, pair)[0];
    assert!(
        near < far && near > 0.0 && near < 0.1,
        "near {near} far {far}"
    );
    assert!(wm.set_obstacle_valid(idx, false));
    wm.rollout(&q, &mut out);
    let inflated = out.dist(0, pair)[0];
    assert!(
        (near - inflated - 0.1).abs() < 1e-5 || inflated < near - 0.05,
        "inflated {inflated} near {near}"
    );
    wm.set_obstacle_valid(idx, true);
    wm.rollout(&q, &mut out);
    assert_eq!(out.dist(0, pair)[0], near);
    // bad updates are refused and change nothing
    let nan = Iso::from_pos_quat(DVec3::new(f64::NAN, 0.0, 0.0), DQuat::IDENTITY);
    assert!(!wm.set_obstacle_pose(idx, &nan));
    assert!(!wm.set_obstacle_pose(99, &at));
    assert!(!wm.set_pushable(0, DVec3::ZERO));
    wm.rollout(&q, &mut out);
    assert_eq!(out.dist(0, pair)[0], near);
}

#[test]
fn clones_on_other_threads_give_identical_results() {
    let sc = scene("collision_avoidance");
    let wm = WorldModel::new(&sc);
    let mut rng = Rng(3);
    let q = random_block(&mut rng, &sc.start_q, 8, 0.5, 0.8);
    let mut a = RolloutBlock::new(&wm, 8);
    wm.rollout(&q, &mut a);
    let wm2 = wm.clone();
    let q2 = q.clone();
    let b = std::thread::spawn(move || {
        let mut b = RolloutBlock::new(&wm2, 8);
        wm2.rollout(&q2, &mut b);
        b
    })
    .join()
    .unwrap();
    for s in 0..8 {
        assert_eq!(a.dists_at(s), b.dists_at(s));
    }
}

#[test]
fn self_pairs_inside_the_self_safety_distance_at_the_start_may_only_not_get_closer() {
    // offline_wall without its wrist_1–wrist_3 exclusion (a scene that does not exclude a pair by geometry): its
    // start pose has that capsule pair inside self_safety_distance.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes/offline_wall.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let exclude = "self_collision_exclude = [[\"wrist_1_link\", \"wrist_3_link\"]]\n";
    assert!(
        text.contains(exclude),
        "offline_wall.toml changed: {exclude}"
    );
    let sc = Scene::from_toml_str(&text.replace(exclude, ""), &path).unwrap();
    let mut wm = WorldModel::new(&sc);
    let first_self = wm
        .pairs()
        .iter()
        .position(|p| matches!(p.kind, PairKind::SelfCollision { .. }))
        .unwrap();
    let n_self = wm.pairs().len() - first_self;
    let mut probe = QBlock::new(1, wm.dof());
    let mut out = RolloutBlock::new(&wm, 1);
    let self_min = |wm: &WorldModel, q: &[f64], probe: &mut QBlock, out: &mut RolloutBlock| {
        probe.fill(q);
        wm.rollout(probe, out);
        (0..n_self)
            .map(|i| out.dist(0, first_self + i)[0])
            .fold(f32::INFINITY, f32::min)
    };
    let start = sc.start_q.clone();
    // the start pose is inside self_safety_distance: without the hold it reads as contact
    assert!(self_min(&wm, &start, &mut probe, &mut out) < 0.0);
    wm.hold_self_pairs(&start, &mut probe, &mut out);
    let held: Vec<f32> = wm.self_keep_out().to_vec();
    let ss = wm.self_safety_distance() as f32;
    assert!(held.iter().all(|&k| (0.0..=ss).contains(&k)));
    assert!(held.iter().any(|&k| k < ss), "no pair was held");
    // at the start every self pair is clear by the slack (or more)
    let m = self_min(&wm, &start, &mut probe, &mut out);
    assert!(
        (m - sim_backend::world::SELF_HOLD_SLACK as f32).abs() < 1e-5,
        "start clearance {m}"
    );
    // a later start where the pairs are further apart raises the keep-out; it never falls again (no creep)
    let mut apart = start.clone();
    apart[4] += 0.6;
    wm.hold_self_pairs(&apart, &mut probe, &mut out);
    let raised: Vec<f32> = wm.self_keep_out().to_vec();
    assert!(raised.iter().zip(&held).all(|(r, h)| r >= h));
    wm.hold_self_pairs(&start, &mut probe, &mut out);
    assert_eq!(wm.self_keep_out(), &raised[..]);
    // released, the next start latches afresh
    wm.release_self_pairs();
    assert!(wm.self_keep_out().iter().all(|&k| k == ss));
    wm.hold_self_pairs(&start, &mut probe, &mut out);
    assert_eq!(wm.self_keep_out(), &held[..]);
}

#[test]
fn a_lost_body_grows_at_its_speed_bound_along_the_rollout() {
    let sc = scene("moving_obstacle");
    let mut wm = WorldModel::new(&sc);
    let idx = wm.obstacle_by_mocap("obstacle").unwrap();
    let steps = 8;
    let mut q = QBlock::new(steps, 6);
    q.fill(&sc.start_q);
    let mut out = RolloutBlock::new(&wm, steps);
    let tcp = sc.robot.fk(&sc.start_q).tcp_position;
    let gripper = wm
        .pairs()
        .iter()
        .position(|p| matches!(p.kind, PairKind::RobotObstacle { obstacle, capsule } if obstacle == idx && sc.robot.capsules()[capsule].link == "tool0"))
        .unwrap();
    // 0.15 m from the TCP along +x, lost 0.1 s before the first grid point, growing at 0.1 m/s.
    let at = Iso::from_pos_quat(tcp + DVec3::new(0.15, 0.0, 0.0), DQuat::IDENTITY);
    assert!(wm.set_obstacle_pose(idx, &at));
    wm.rollout(&q, &mut out);
    let static_d: Vec<f32> = (0..steps).map(|s| out.dist(s, gripper)[0]).collect();
    assert!(static_d[0] < 0.09, "within the margin: {static_d:?}");
    assert!(wm.set_obstacle_reach(idx, DVec3::ZERO, 0.1, 0.1, 0.1));
    wm.rollout(&q, &mut out);
    for s in 0..steps {
        let want = static_d[s] - 0.1 * (0.1 + 0.1 * s as f32);
        let d = out.dist(s, gripper)[0];
        assert!((d - want).abs() < 1e-5, "step {s}: {d} vs {want}");
    }
    // Swept along its last velocity too: the swept obstacle's distance less the growth.
    let v = DVec3::new(-0.2, 0.0, 0.0);
    assert!(wm.set_obstacle_motion(idx, v, 0.1, 0.1));
    wm.rollout(&q, &mut out);
    let swept: Vec<f32> = (0..steps).map(|s| out.dist(s, gripper)[0]).collect();
    assert!(wm.set_obstacle_reach(idx, v, 0.1, 0.1, 0.1));
    assert_eq!(wm.obstacle_velocity(idx), Some(v));
    wm.rollout(&q, &mut out);
    for s in 0..steps {
        let want = swept[s] - 0.1 * (0.1 + 0.1 * s as f32);
        let d = out.dist(s, gripper)[0];
        assert!((d - want).abs() < 1e-5, "step {s}: {d} vs {want}");
    }
    // Bad sets are refused and change nothing.
    assert!(!wm.set_obstacle_reach(idx, v, -0.1, 0.1, 0.1));
    assert!(!wm.set_obstacle_reach(idx, v, f64::NAN, 0.1, 0.1));
    assert!(!wm.set_obstacle_reach(idx, v, 0.1, -0.1, 0.1));
    assert!(!wm.set_obstacle_reach(99, v, 0.1, 0.1, 0.1));
    wm.rollout(&q, &mut out);
    assert!((out.dist(0, gripper)[0] - (swept[0] - 0.01)).abs() < 1e-5);
}

#[test]
fn growing_obstacles_match_the_reference_on_all_scenes() {
    // Every obstacle of every scene (spheres, boxes, capsules, planes) as a lost body's set: swept and grown.
    for name in [
        "offline_wall",
        "collision_avoidance",
        "push",
        "moving_obstacle",
    ] {
        let sc = scene(name);
        let mut wm = WorldModel::new(&sc);
        let mut rng = Rng(31);
        for i in 0..wm.n_obstacles() {
            let v = DVec3::new(rng.unit() - 0.5, rng.unit() - 0.5, rng.unit() - 0.5) * 0.8;
            assert!(wm.set_obstacle_reach(i, v, 0.1 * rng.unit(), 0.03, 0.1));
        }
        let (close, neg) = compare_random_blocks(&wm, &sc, &mut rng, 40, name);
        assert!(
            close > 20 && neg > 5,
            "{name}: exercise near and penetrating pairs ({close} near, {neg} negative)"
        );
    }
}
