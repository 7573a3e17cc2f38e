"""urcem.live against a running stack: `urcem up --sim` (urcem-sim, urcem-servo, urcem-planner) started by the test.

Where the arm is comes from urcem-sim's truth (``Controller.truth()``: WorldTruth q through the scene's kinematics),
never from the planner's report.
"""

import math
import os

import numpy as np
import pytest
from conftest import up_stack, wait_until

import urcem
from urcem.live import Controller, UrcemError

# The TCP poses of three joint configurations around the cell's start, clear of its spheres (as the Rust e2e test).
POSES_Q = [
    [1.25, -1.7, 1.6, -1.3, -1.6, 0.2],
    [1.75, -1.9, 1.9, -1.5, -1.5, -0.3],
    [1.5, -1.6, 1.5, -1.2, -1.7, 0.4],
]


@pytest.fixture(scope="module")
def stack(urcem_bin):
    with up_stack(urcem_bin, "cell", "127.78.3.1") as (domain, out):
        yield Controller(domain), out


def pose_of(scene, q):
    p, o = scene.fk(np.array(q))
    return [*p, *o]


def pose_errors(scene, q, goal):
    p, o = scene.fk(np.array(q))
    dp = float(np.linalg.norm(np.asarray(p) - np.asarray(goal[:3])))
    dot = abs(float(np.dot(np.asarray(o), np.asarray(goal[3:]))))
    return dp, 2.0 * math.acos(min(1.0, dot))


def test_move_to_reaches_three_poses_to_a_millimetre_on_the_truth(stack):
    arm, out = stack
    scene = urcem.Scene.load("cell")
    for i, q in enumerate(POSES_Q):
        goal = pose_of(scene, q)
        o = arm.move_to(goal, timeout=40)
        assert o.reached, f"pose {i + 1}: {o}; logs in {out}"
        assert o.pos_tolerance_m == pytest.approx(0.001) and o.rot_tolerance_rad == pytest.approx(0.02)
        last = []

        def on_truth(goal=goal, last=last):
            last[:] = pose_errors(scene, arm.truth()["q"], goal)
            return last[0] <= 0.001 and last[1] <= 0.02

        wait_until(f"the true TCP at pose {i + 1} (last {last})", 3, on_truth)
        print(f"pose {i + 1}: {o.duration_s:.2f} s, planner {o.pos_err_m * 1e3:.3f} mm, truth {last[0] * 1e3:.3f} mm")
    js = arm.joint_state()
    assert len(js["q"]) == 6 and js["servo_state"] is not None


def test_move_joints_at_half_speed_keeps_every_true_joint_under_half_its_limit(stack):
    arm, out = stack
    v_max = 0.8  # cell.toml's [planner] v_max (under the UR5e's URDF limits)
    o = arm.move_joints(POSES_Q[1], speed=0.5, wait=False)
    assert o.state == "active", f"{o}; logs in {out}"
    top = [0.0]

    def ended():
        top[0] = max(top[0], max(abs(v) for v in arm.truth()["qd"]))
        cur = arm.status()["current"]
        return cur.id == o.id and cur.state != "active"

    wait_until("the half-speed move to end", 40, ended)
    assert arm.status()["current"].reached, arm.status()
    print(f"speed 0.5: the fastest true joint at {top[0] / v_max:.3f} of its limit")
    assert top[0] <= 0.5 * v_max * 1.01
    assert top[0] > 0.3 * v_max, "the cap was used"


def test_a_rejected_pose_is_an_outcome_with_its_reason_and_the_arm_does_not_move(stack):
    arm, _ = stack
    scene = urcem.Scene.load("cell")
    before = arm.truth()["q"]
    o = arm.move_to([5.0, 0.0, 0.3, 0, 0, 1, 0])
    assert o.rejected and o.reason == "out_of_reach" and o.detail, o
    o = arm.move_to([-0.15, -0.486, 0.309, 0, 0, 1, 0])  # the centre of sphere_large
    assert o.rejected and o.reason == "inside_obstacle", o
    after = arm.truth()["q"]
    p0, _ = scene.fk(np.array(before))
    p1, _ = scene.fk(np.array(after))
    assert float(np.linalg.norm(np.asarray(p1) - np.asarray(p0))) < 0.002
    recent = arm.status()["recent"]
    assert recent[0].reason == "inside_obstacle" and recent[1].reason == "out_of_reach"


@pytest.mark.parametrize(
    ("call", "names"),
    [
        (lambda a: a.move_to([math.nan, 0, 0.3, 0, 0, 1, 0]), "finite"),
        (lambda a: a.move_to([0.1, -0.4, 0.3, 0, 0, 0, 0]), "unit quaternion"),
        (lambda a: a.move_to([0.1, -0.4, 0.3]), "7 numbers"),
        (lambda a: a.move_to([0.1, -0.4, 0.3, 1, 0, 0, 0], tol_m=-1), "tol_m"),
        (lambda a: a.move_to([0.1, -0.4, 0.3, 1, 0, 0, 0], tol_rad=4), "tol_rad"),
        (lambda a: a.move_to([0.1, -0.4, 0.3, 1, 0, 0, 0], speed=2), "speed"),
        (lambda a: a.move_joints([0, 0, 0, 0, 0]), "6 joint positions"),
        (lambda a: a.move_joints([[0] * 6] * 9), "1 to 8"),
        (lambda a: a.move_to("here"), "pose"),
        (lambda a: a.follow("", None), "body name"),
        (lambda a: a.follow("target", [0, 0]), "3 or 7"),
    ],
)
def test_bad_input_raises_naming_what_was_wrong(stack, call, names):
    arm, _ = stack
    with pytest.raises(UrcemError, match=names):
        call(arm)


def test_statuses_iterate_and_hold_ends_the_task(stack):
    arm, _ = stack
    it = arm.statuses()
    a, b = next(it), next(it)
    assert b["stamp_ns"] > a["stamp_ns"]
    o = arm.hold()
    assert o.kind == "hold" and o.state in ("active", "reached"), o


def test_a_domain_without_a_stack_says_so():
    arm = Controller(f"nobody{os.getpid()}")
    with pytest.raises(UrcemError, match="no urcem-planner answering"):
        arm.status()
    with pytest.raises(UrcemError, match="no urcem-servo answering"):
        arm.ack(timeout=1)
