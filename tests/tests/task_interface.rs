//! Programs drive the running controller: `urcem up --sim` (urcem-sim, urcem-servo, urcem-planner in one domain)
//! and `urcem task` against it. Every verdict on where the arm is comes from urcem-sim's truth (`WorldTruth` q
//! through the scene's kinematics), never from the planner's report.
//!
//! Needs every workspace binary built in the test's profile (`scripts/test` builds them first).

use std::process::Command;
use std::time::Duration;

use shm_types::{JointState, ServoStatus, WorldTruth};
use sim_backend::world::Scene;
use test_support::{repo, wait_for, wait_until};

mod up_common;
use up_common::{Feed, Up, json_of, urcem};

fn cell() -> Scene {
    Scene::load(&repo().join("config/scenes/cell.toml")).unwrap()
}

/// The true TCP pose of the newest truth frame: (position, orientation, q, |qd|max).
fn true_pose(scene: &Scene, t: &WorldTruth) -> (glam::DVec3, glam::DQuat) {
    let k = scene.robot.fk(&t.q);
    (k.tcp_position, k.tcp_orientation)
}

fn pose_arg(scene: &Scene, q: &[f64; 6]) -> (String, glam::DVec3, glam::DQuat) {
    let k = scene.robot.fk(q);
    let (p, o) = (k.tcp_position, k.tcp_orientation);
    (
        format!("{},{},{},{},{},{},{}", p.x, p.y, p.z, o.w, o.x, o.y, o.z),
        p,
        o,
    )
}

fn pose_errors(p: glam::DVec3, q: glam::DQuat, gp: glam::DVec3, gq: glam::DQuat) -> (f64, f64) {
    planner::node::task::pose_errors(p, q, gp, gq)
}

/// Three poses (the TCP poses of three joint configurations around the cell's start, clear of its spheres).
const POSES_Q: [[f64; 6]; 3] = [
    [1.25, -1.7, 1.6, -1.3, -1.6, 0.2],
    [1.75, -1.9, 1.9, -1.5, -1.5, -0.3],
    [1.5, -1.6, 1.5, -1.2, -1.7, 0.4],
];

#[test]
fn urcem_task_goto_reaches_three_poses_to_a_millimetre_on_the_truth_and_rejections_do_not_move_the_arm()
 {
    let scene = cell();
    let up = Up::start("goto", "cell", "127.78.1.1");
    let truth = Feed::<WorldTruth>::start(&up.domain);
    let newest = |what: &str| -> WorldTruth {
        wait_for(what, Duration::from_secs(5), || {
            truth.take().last().copied()
        })
    };

    for (i, q) in POSES_Q.iter().enumerate() {
        let (arg, gp, gq) = pose_arg(&scene, q);
        let o = up.task(&[
            "goto",
            "--pose",
            &arg,
            "--wait",
            "--json",
            "--timeout",
            "40",
        ]);
        let v = json_of(&o);
        assert!(
            o.status.success() && v["state"] == "reached",
            "pose {}: exit {:?}, {v}; logs in {}",
            i + 1,
            o.status.code(),
            up.out.display()
        );
        // The truth confirms it: the true TCP within 1 mm / 0.02 rad (it settles within a second of the claim).
        let mut last = (f64::NAN, f64::NAN);
        wait_until(
            &format!("the true TCP at pose {} (last {last:?})", i + 1),
            Duration::from_secs(3),
            || {
                let (p, r) = true_pose(&scene, &newest("truth"));
                last = pose_errors(p, r, gp, gq);
                last.0 <= 0.001 && last.1 <= 0.02
            },
        );
        eprintln!(
            "pose {}: reached in {:.2} s, planner {:.3} mm, truth {:.3} mm {:.4} rad",
            i + 1,
            v["duration_s"].as_f64().unwrap_or(f64::NAN),
            v["pos_err_m"].as_f64().unwrap_or(f64::NAN) * 1e3,
            last.0 * 1e3,
            last.1
        );
    }

    // Rejections: out of reach, inside an obstacle (the centre of sphere_large), NaN. None moves the arm: it goes
    // on holding the last pose (the planner's hold wanders within about a millimetre; a rejected target executed
    // would take the TCP centimetres away).
    let (_, held_p, held_q) = pose_arg(&scene, &POSES_Q[2]);
    truth.take();
    let rejected = [
        ("5.0,0.0,0.3,0,0,1,0", 3, "out_of_reach"),
        ("-0.15,-0.486,0.309,0,0,1,0", 3, "inside_obstacle"),
    ];
    for (pose, code, reason) in rejected {
        let o = up.task(&["goto", "--pose", pose, "--wait", "--json"]);
        let v = json_of(&o);
        assert_eq!(o.status.code(), Some(code), "{pose}: {v}");
        assert_eq!(v["state"], "rejected", "{pose}: {v}");
        assert_eq!(v["reason"], reason, "{pose}: {v}");
        assert!(!v["detail"].as_str().unwrap_or("").is_empty(), "{v}");
    }
    let o = up.task(&["goto", "--pose", "NaN,0,0.3,0,0,1,0", "--wait"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("finite"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = up.task(&["goto", "--pose", "0.1,-0.4,0.3,0,0,0,0"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unit quaternion"));
    // The arm held the last pose, on the truth, through all of them.
    let frames = truth.take();
    assert!(
        frames.len() > 10,
        "{} truth frames during the rejections",
        frames.len()
    );
    let (mut worst_p, mut worst_r) = (0.0f64, 0.0f64);
    for t in &frames {
        let (p, r) = true_pose(&scene, t);
        let (pe, re) = pose_errors(p, r, held_p, held_q);
        worst_p = worst_p.max(pe);
        worst_r = worst_r.max(re);
    }
    eprintln!(
        "during the rejections: the TCP within {:.3} mm, {:.4} rad of the held pose",
        worst_p * 1e3,
        worst_r
    );
    assert!(
        worst_p < 0.002 && worst_r < 0.03,
        "the arm left the held pose during the rejected tasks: {worst_p} m, {worst_r} rad"
    );

    let o = up.task(&["status", "--json"]);
    let v = json_of(&o);
    assert_eq!(v["recent"][0]["reason"], "inside_obstacle", "{v}");
}

#[test]
fn a_task_preempted_mid_motion_keeps_the_command_continuous() {
    let scene = cell();
    let up = Up::start("preempt", "cell", "127.78.1.2");
    let js = Feed::<JointState>::start(&up.domain);
    let servo = Feed::<ServoStatus>::start(&up.domain);
    let truth = Feed::<WorldTruth>::start(&up.domain);
    let servo_cfg =
        rt_loop::config::ServoConfig::load(&repo().join("config/servo-sim.toml")).unwrap();
    let period_s = servo_cfg.tick_config().period_ns as f64 * 1e-9;
    let a_max = servo_cfg.tick_config().limits.a_max;
    // Segments the servo refused (a jump from its command counts here), and the filter's clamps for the record.
    // Watchdog trips are not asserted: a planner late on a loaded machine lets a segment go stale, a timing
    // property of the run, not of the preemption.
    let counts = |what| {
        wait_for(what, Duration::from_secs(5), || {
            servo.take().last().map(|s| (s.segments_invalid, s.clamps))
        })
    };
    let (before, clamps_before) = counts("servo status before");

    let (far, _, _) = pose_arg(&scene, &POSES_Q[0]);
    let o = up.task(&["goto", "--pose", &far]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Mid-motion: the true arm moves faster than 0.1 rad/s in some joint.
    wait_until(
        "the arm moving towards the first pose",
        Duration::from_secs(10),
        || {
            truth
                .take()
                .iter()
                .any(|t| t.qd.iter().any(|v| v.abs() > 0.1))
        },
    );
    js.take();
    let (other, gp, gq) = pose_arg(&scene, &POSES_Q[1]);
    let o = up.task(&[
        "goto",
        "--pose",
        &other,
        "--wait",
        "--json",
        "--timeout",
        "40",
    ]);
    let v = json_of(&o);
    assert!(o.status.success(), "{v}; logs in {}", up.out.display());
    let st = json_of(&up.task(&["status", "--json"]));
    assert!(
        st["recent"]
            .as_array()
            .unwrap()
            .iter()
            .any(|r| r["state"] == "preempted"),
        "the first task ended preempted: {st}"
    );
    // The commanded velocity over the whole preemption: no step above one servo period's acceleration limit.
    let states = js.take();
    assert!(states.len() > 100, "{} joint states", states.len());
    let mut worst = 0.0f64;
    for w in states.windows(2) {
        let dt = (w[1].header.stamp_ns.saturating_sub(w[0].header.stamp_ns)) as f64 * 1e-9;
        if w[1].header.seq != w[0].header.seq + 1 {
            continue;
        }
        for ((a, b), lim) in w[0].qd_cmd.iter().zip(&w[1].qd_cmd).zip(&a_max) {
            let allowed = lim * period_s.max(dt) * 1.01 + 1e-9;
            worst = worst.max((b - a).abs() / allowed);
        }
    }
    assert!(
        worst <= 1.0,
        "a command step of {worst:.2} times the acceleration limit"
    );
    let (after, clamps_after) = counts("servo status after");
    assert_eq!(
        after, before,
        "the servo refused segments during the preemption"
    );
    eprintln!(
        "preemption: worst command step {worst:.2} of the limit, filter clamps {}",
        clamps_after - clamps_before
    );
    let t = wait_for("truth", Duration::from_secs(5), || {
        truth.take().last().copied()
    });
    let (p, r) = true_pose(&scene, &t);
    let (pe, re) = pose_errors(p, r, gp, gq);
    assert!(
        pe < 0.002 && re < 0.03,
        "the true TCP at the second pose: {pe} m, {re} rad"
    );
}

/// The pid of `parent`'s child running `name` (its /proc comm, 15 bytes at most).
fn child_pid(parent: u32, name: &str) -> Option<i32> {
    let comm: String = name.chars().take(15).collect();
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: i32 = e.file_name().to_str()?.parse().ok()?;
        let stat = std::fs::read_to_string(e.path().join("stat")).ok()?;
        // pid (comm) state ppid ...
        let (head, rest) = stat.rsplit_once(')')?;
        let c = head.split_once('(')?.1;
        let ppid: u32 = rest.split_whitespace().nth(1)?.parse().ok()?;
        (ppid == parent && c == comm).then_some(pid)
    })
}

#[test]
fn urcem_up_restarts_a_killed_planner_and_servo_and_the_task_goes_on_to_its_pose() {
    let scene = cell();
    let up = Up::start("supervise", "cell", "127.78.1.4");
    let truth = Feed::<WorldTruth>::start(&up.domain);
    let up_pid = up.child.id();
    let status = || json_of(&up.task(&["status", "--json"]))["current"].clone();
    let (far, gp, gq) = pose_arg(&scene, &POSES_Q[1]);
    let o = up.task(&["goto", "--pose", &far, "--json", "--timeout", "0"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let id = json_of(&o)["id"].clone();
    wait_until("the arm moving", Duration::from_secs(10), || {
        truth
            .take()
            .iter()
            .any(|t| t.qd.iter().any(|v| v.abs() > 0.1))
    });

    // SIGKILL the planner mid-motion: urcem up starts it again, which takes the task up from its progress file.
    let planner = child_pid(up_pid, "urcem-planner").expect("urcem-planner is a child of urcem up");
    // SAFETY: kill(2) on a pid we just read as our child's child.
    unsafe { libc::kill(planner, libc::SIGKILL) };
    wait_until("a new urcem-planner", Duration::from_secs(20), || {
        child_pid(up_pid, "urcem-planner").is_some_and(|p| p != planner)
    });
    wait_until(
        "the restarted planner answering for the same task",
        Duration::from_secs(30),
        || {
            let o = up.task(&["status", "--json"]);
            o.status.success() && json_of(&o)["current"]["id"] == id
        },
    );

    // SIGKILL the servo: started again, it waits for `urcem ack`, then the task goes on.
    let servo = child_pid(up_pid, "urcem-servo").expect("urcem-servo is a child of urcem up");
    // SAFETY: as above.
    unsafe { libc::kill(servo, libc::SIGKILL) };
    wait_until("a new urcem-servo", Duration::from_secs(20), || {
        child_pid(up_pid, "urcem-servo").is_some_and(|p| p != servo)
    });
    let ack = || {
        Command::new(urcem())
            .args(["ack", "--domain", &up.domain, "--timeout", "10"])
            .env("RUST_LOG", "warn")
            .output()
            .expect("running urcem ack")
    };
    // Ack until the new servo follows plans again (an ack before it connected finds nothing to acknowledge).
    let servo_status = Feed::<ServoStatus>::start(&up.domain);
    wait_until(
        "`urcem ack` to bring the restarted servo to Following",
        Duration::from_secs(60),
        || {
            let following = |s: &ServoStatus| s.state == shm_types::ServoState::Following as u32;
            if servo_status.take().last().is_some_and(following) {
                return true;
            }
            let _ = ack();
            false
        },
    );
    let mut last = serde_json::Value::Null;
    wait_until("the task reached", Duration::from_secs(60), || {
        last = status();
        last["id"] == id && last["state"] == "reached"
    });
    // The truth agrees, and nothing touched anything through both kills.
    let frames = truth.take();
    assert!(
        frames.iter().all(|t| t.contact == 0),
        "a contact in the truth during the kills"
    );
    // The true TCP at the pose to the task's tolerances (it settles within a second of the claim).
    let mut err = (f64::NAN, f64::NAN);
    wait_until(
        "the true TCP at the pose after both restarts",
        Duration::from_secs(3),
        || {
            let Some(t) = truth.take().last().copied() else {
                return false;
            };
            let (p, r) = true_pose(&scene, &t);
            err = pose_errors(p, r, gp, gq);
            err.0 <= 0.001 && err.1 <= 0.02
        },
    );
    eprintln!(
        "after both kills: {last}; truth {:.3} mm {:.4} rad",
        err.0 * 1e3,
        err.1
    );
}

#[test]
fn urcem_up_restarts_a_killed_mocap_ingest_next_to_a_moving_obstacle_and_the_arm_keeps_clear_by_the_truth()
 {
    let scene = Scene::load(&repo().join("config/scenes/moving_obstacle.toml")).unwrap();
    let goal = scene.task.goals[0];
    let up = Up::start("mocapkill", "moving_obstacle", "127.78.1.5");
    let truth = Feed::<WorldTruth>::start(&up.domain);
    let planner = Feed::<shm_types::PlannerStatus>::start(&up.domain);
    let up_pid = up.child.id();
    let intruder = |t: &WorldTruth| {
        t.bodies[..t.n_bodies as usize]
            .iter()
            .find(|b| b.name_str() == "intruder")
            .map(|b| glam::DVec3::from_array(b.pos))
            .expect("the intruder in the truth")
    };
    let mut frames = Vec::new();
    // The scene moves the intruder from x = 0.4 to the goal (x = 0) between 5 s and 7 s: kill urcem-mocap with
    // the sphere on its way, the arm in its path.
    wait_until(
        "the intruder on its way to the goal",
        Duration::from_secs(30),
        || {
            let new = truth.take();
            let moving = new.iter().any(|t| intruder(t).x < 0.3);
            frames.extend(new);
            moving
        },
    );
    let mocap = child_pid(up_pid, "urcem-mocap").expect("urcem-mocap is a child of urcem up");
    // SAFETY: kill(2) on a pid we just read as our child's child.
    unsafe { libc::kill(mocap, libc::SIGKILL) };
    wait_until(
        "the planner to see the loss",
        Duration::from_secs(5),
        || planner.take().iter().any(|s| s.mocap_lost > 0),
    );
    wait_until("a new urcem-mocap", Duration::from_secs(20), || {
        child_pid(up_pid, "urcem-mocap").is_some_and(|p| p != mocap)
    });
    wait_until(
        "the planner to have the body again",
        Duration::from_secs(20),
        || planner.take().last().is_some_and(|s| s.mocap_lost == 0),
    );
    // The intruder withdraws from 10 s to 12 s: the arm goes back to its goal (the scene's 1 cm, 0.3 rad).
    let mut err = (f64::NAN, f64::NAN);
    wait_until(
        "the true TCP back at the goal after the intruder withdrew",
        Duration::from_secs(60),
        || {
            let new = truth.take();
            let Some(t) = new.last().copied() else {
                return false;
            };
            frames.extend(new);
            let (p, r) = true_pose(&scene, &t);
            err = pose_errors(p, r, goal.position, goal.orientation);
            intruder(&t).x > 0.39 && err.0 <= goal.pos_tolerance && err.1 <= goal.rot_tolerance
        },
    );
    assert!(frames.len() > 1000, "{} truth frames", frames.len());
    let contact = frames.iter().find(|t| t.contact != 0);
    assert!(
        contact.is_none(),
        "a contact in the truth at step {:?}",
        contact.map(|t| t.step)
    );
    let closest = frames
        .iter()
        .map(|t| t.min_clearance_m)
        .fold(f64::INFINITY, f64::min);
    eprintln!(
        "mocap killed and restarted: closest true clearance {:.1} mm; back at the goal {:.1} mm {:.3} rad",
        closest * 1e3,
        err.0 * 1e3,
        err.1
    );
    assert!(closest > 0.0, "the arm touched something: {closest} m");
}

#[test]
fn urcem_task_goto_with_speed_keeps_every_true_joint_under_that_fraction_of_its_limit() {
    let scene = cell();
    let full = *planner::Planner::new(&scene, &Default::default())
        .unwrap()
        .full_speed();
    let up = Up::start("speed", "cell", "127.78.1.6");
    let truth = Feed::<WorldTruth>::start(&up.domain);
    // POSES_Q[1] is the furthest from the start: at full speed its largest joint move runs near v_max.
    let (far, gp, gq) = pose_arg(&scene, &POSES_Q[1]);
    truth.take();
    let o = up.task(&["goto", "--pose", &far, "--speed", "0.3", "--wait", "--json"]);
    let v = json_of(&o);
    assert!(o.status.success(), "{v}; logs in {}", up.out.display());
    assert_eq!(v["state"], "reached", "{v}");
    let frames = truth.take();
    assert!(frames.len() > 100, "{} truth frames", frames.len());
    let mut top = [0.0f64; 6];
    for t in &frames {
        for j in 0..6 {
            top[j] = top[j].max(t.qd[j].abs() / full[j]);
        }
    }
    let fastest = top.iter().fold(0.0f64, |a, b| a.max(*b));
    eprintln!("--speed 0.3: the true joints at most {top:.3?} of their limits");
    // The truth follows the command with the arm model's lag, never above it by more than its noise.
    assert!(
        fastest <= 0.3 * 1.01,
        "a true joint at {fastest:.3} of its limit under --speed 0.3"
    );
    assert!(fastest > 0.2, "the cap was used: {fastest:.3} of the limit");
    let t = *frames.last().unwrap();
    let (p, r) = true_pose(&scene, &t);
    let (pe, re) = pose_errors(p, r, gp, gq);
    assert!(
        pe < 0.002 && re < 0.03,
        "the true TCP at the pose: {pe} m, {re} rad"
    );
}
