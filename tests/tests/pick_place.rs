//! Pick and place on `urcem up --sim --scene pick_place`: `urcem task goto --wait` to the scene's documented poses
//! and `urcem task grip close|open --wait` over urcem-sim's Robotiq gripper socket. Every verdict comes from
//! urcem-sim's truth (`WorldTruth`: the fingers, the part held, the parts' poses), not from the gripper's or the
//! planner's report.
//!
//! Needs every workspace binary built in the test's profile (`scripts/test` builds them first).

use std::process::Output;
use std::time::{Duration, Instant};

use serde_json::Value;
use shm_types::{NO_BODY, TruthBodyKind, WorldTruth};
use sim_backend::world::Scene;
use test_support::{repo, wait_until};

mod up_common;
use up_common::{Feed, Up, json_of};

const ADDR: &str = "127.78.1.3";

/// The pick-and-place steps on a running `urcem up --sim --scene pick_place`.
trait PickPlace {
    fn goto(&self, what: &str, p: [f64; 3]) -> f64;
    fn grip(&self, action: &str) -> (Output, Value);
}

impl PickPlace for Up {
    /// `urcem task goto --pose X,Y,Z,0,1,0,0 --wait`: reached, or the test fails.
    fn goto(&self, what: &str, p: [f64; 3]) -> f64 {
        let pose = format!("{},{},{},0,1,0,0", p[0], p[1], p[2]);
        let t0 = Instant::now();
        let o = self.urcem_task(
            &[
                "goto",
                "--pose",
                &pose,
                "--wait",
                "--json",
                "--timeout",
                "40",
            ],
            true,
        );
        let v = json_of(&o);
        assert!(
            o.status.success() && v["state"] == "reached",
            "{what} {pose}: exit {:?}, {v}; logs in {}",
            o.status.code(),
            self.out.display()
        );
        t0.elapsed().as_secs_f64()
    }

    /// `urcem task grip ACTION --wait --json --gripper ADDR:63352`.
    fn grip(&self, action: &str) -> (Output, Value) {
        let gripper = format!("{ADDR}:63352");
        let o = self.urcem_task(
            &["grip", action, "--wait", "--json", "--gripper", &gripper],
            false,
        );
        let v = json_of(&o);
        (o, v)
    }
}

fn part(t: &WorldTruth, name: &str) -> (usize, [f64; 3]) {
    t.bodies()
        .iter()
        .enumerate()
        .find(|(_, b)| b.kind == TruthBodyKind::Part as u32 && b.name_str() == name)
        .map(|(i, b)| (i, b.pos))
        .unwrap_or_else(|| panic!("no part {name} in the truth"))
}

#[test]
fn urcem_up_pick_place_grips_part_0_in_tray_a_carries_it_over_the_post_and_leaves_it_in_tray_b() {
    let up = Up::start("pick", "pick_place", ADDR);
    let truth = Feed::<WorldTruth>::start(&up.domain);
    let t = truth.fresh();
    assert_eq!(t.gripper_present, 1, "urcem-sim emulates the gripper");
    let (idx, p0) = part(&t, "part_0");
    assert!(
        (p0[0] + 0.28).abs() < 1e-6 && (p0[2] + 0.076).abs() < 1e-6,
        "part_0 starts in tray A: {p0:?}"
    );
    // open first (activates the gripper on first use)
    let (o, v) = up.grip("open");
    assert!(o.status.success(), "grip open: {v}");
    let t_pick = Instant::now();
    let approach = up.goto("approach A0", [-0.28, -0.45, 0.10]);
    let descend = up.goto("grasp A0", [-0.28, -0.45, -0.041]);
    // "reached" is judged on the measured joints and the planner's hold wanders (by millimetres, more on a loaded
    // machine): wait for the true TCP within 1 mm before closing, as a program on a real arm waits for it to settle
    let scene = Scene::load(&repo().join("config/scenes/pick_place.toml")).unwrap();
    let settle = |what: &str, p: [f64; 3]| {
        let goal = glam::DVec3::from_array(p);
        let err = |t: &WorldTruth| (scene.robot.fk(&t.q).tcp_position - goal).length();
        let at_claim = err(&truth.fresh());
        let mut last = at_claim;
        wait_until(
            &format!("the true TCP within 1 mm of {what} (last {last:.4} m)"),
            Duration::from_secs(5),
            || {
                last = err(&truth.fresh());
                last <= 0.001
            },
        );
        eprintln!(
            "{what}: the true TCP {:.2} mm from it when the planner claimed it",
            at_claim * 1e3
        );
    };
    settle("the grasp pose", [-0.28, -0.45, -0.041]);
    let (o, v) = up.grip("close");
    assert!(
        o.status.success() && v["state"] == "gripped" && v["obj"] == 2,
        "grip close: {v}; logs in {}",
        up.out.display()
    );
    let close_s = v["wall_s"].as_f64().unwrap_or(f64::NAN);
    let t = truth.fresh();
    assert_eq!(t.held_body, idx as i32, "part_0 held in the truth");
    assert_eq!(t.gripper_obj, 2);
    // 30 mm, plus the box's projection on a finger axis turned or tilted within the 0.02 rad orientation tolerance
    // (urcem-sim takes the box's whole extent along the axis, its 100 mm height too: up to 0.02 · 130 mm)
    assert!(
        (0.030..0.033).contains(&t.gripper_opening_m),
        "fingers stopped at the part's 30 mm: {}",
        t.gripper_opening_m
    );
    let z_grasped = part(&t, "part_0").1[2];
    let lift = up.goto("lift A0", [-0.28, -0.45, 0.10]);
    let t = truth.fresh();
    let (_, p) = part(&t, "part_0");
    assert!(
        (p[2] - z_grasped - 0.141).abs() < 0.003,
        "part_0 lifted with the TCP: z {} from {z_grasped}",
        p[2]
    );
    let carry = up.goto("carry", [0.0, -0.40, 0.30]);
    let t = truth.fresh();
    assert_eq!(t.held_body, idx as i32, "still held over the post");
    assert!(part(&t, "part_0").1[2] > 0.2, "carried high");
    let approach_b = up.goto("approach B0", [0.22, -0.45, 0.10]);
    let place = up.goto("place B0", [0.22, -0.45, -0.041]);
    settle("the place pose", [0.22, -0.45, -0.041]);
    let (o, v) = up.grip("open");
    assert!(
        o.status.success() && v["state"] == "reached",
        "grip open: {v}"
    );
    let open_s = v["wall_s"].as_f64().unwrap_or(f64::NAN);
    let retreat = up.goto("retreat B0", [0.22, -0.45, 0.10]);
    let t = truth.fresh();
    assert_eq!(t.held_body, NO_BODY, "released");
    let (_, p) = part(&t, "part_0");
    let want = [0.22, -0.45, -0.076];
    // where the TCP let it go: within the 1 mm settling at the grasp and at the release, plus what the hold wandered
    // during the 0.15 s of closing and opening
    for (k, tol) in [0.004, 0.004, 0.002].into_iter().enumerate() {
        assert!(
            (p[k] - want[k]).abs() < tol,
            "part_0 in tray B at {want:?}: {p:?}"
        );
    }
    eprintln!(
        "pick and place of part_0: {:.1} s (approach {approach:.1}, descend {descend:.1}, close {close_s:.2}, lift {lift:.1}, \
         carry {carry:.1}, approach B {approach_b:.1}, place {place:.1}, open {open_s:.2}, retreat {retreat:.1})",
        t_pick.elapsed().as_secs_f64()
    );
}
