"""Scene, WorldModel, Planner and Episode through Python against the Rust reference, and bad input."""

import json
import subprocess

import numpy as np
import pytest

import urcem
from urcem.sweep import deterministic


@pytest.fixture(scope="module")
def scene():
    return urcem.Scene.load("collision_avoidance")


def quat_angle(a, b):
    return 2.0 * np.arccos(np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0))


def test_rollout_tcp_agrees_with_reference_fk(scene):
    """The batched f32 rollout's TCP poses match the robot's f64 reference forward kinematics at every grid point."""
    wm = urcem.WorldModel(scene)
    rng = np.random.default_rng(7)
    q0 = scene.start_q
    free = np.repeat(q0, 6)[None, :] + rng.normal(0.0, 0.3, size=(19, urcem.NFREE))
    r = wm.rollout(q0, np.zeros(6), np.zeros(6), free)
    assert r["q"].shape == (19, wm.steps, 6)
    assert r["tcp"].shape == (19, wm.steps, 7)
    assert r["clearance"].shape == (19, wm.steps)
    assert r["distances"].shape == (19, wm.steps, wm.n_pairs)
    for i in range(19):
        for k in range(wm.steps):
            p, o = scene.fk(r["q"][i, k])
            assert np.linalg.norm(r["tcp"][i, k, :3] - p) < 2e-4
            assert quat_angle(r["tcp"][i, k, 3:], o) < 1e-3


def test_rollout_clearance_agrees_with_the_planners_own_evaluation(scene):
    """Rolling the planner's best plan out through Python gives the min clearance the optimizer computed for it."""
    p = urcem.Planner(scene, seed=3, threads=1)
    wm = urcem.WorldModel(scene)
    q0 = scene.start_q
    for t in (0.0, 0.008, 0.016):
        plan = p.tick(q0, t=t)
        r = wm.rollout_q(plan["q"][None, 1:, :])
        assert r["clearance"].min() == pytest.approx(plan["min_clearance"], abs=2e-5)


def test_rollout_of_a_sample_does_not_depend_on_its_batch(scene):
    wm = urcem.WorldModel(scene)
    rng = np.random.default_rng(1)
    free = np.repeat(scene.start_q, 6)[None, :] + rng.normal(0.0, 0.2, size=(20, urcem.NFREE))
    big = wm.rollout(scene.start_q, np.zeros(6), np.zeros(6), free)
    one = wm.rollout(scene.start_q, np.zeros(6), np.zeros(6), free[13:14])
    for k in ("q", "tcp", "clearance", "distances"):
        np.testing.assert_array_equal(big[k][13], one[k][0])


def test_planner_tick_is_reproducible_and_returns_distribution(scene):
    a = urcem.Planner(scene, seed=5, threads=1)
    b = urcem.Planner(scene, seed=5, threads=2)
    for k in range(3):
        ra = a.tick(scene.start_q, t=0.008 * k)
        rb = b.tick(scene.start_q, t=0.008 * k)
        assert ra["cost"] == rb["cost"]
        np.testing.assert_array_equal(ra["q"], rb["q"])
    assert ra["q"].shape == (a.steps + 1, 6)
    assert set(ra["terms"]) == set(a.term_names)
    assert ra["cost"] == pytest.approx(sum(ra["terms"].values()), rel=1e-9)
    mean, cov = a.distribution()
    assert mean.shape == (36,) and cov.shape == (36, 36)
    np.testing.assert_allclose(cov, cov.T)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    np.testing.assert_array_equal(mean, ra["mean"])


def test_set_mean_changes_the_next_tick(scene):
    """A warm-start mean fed back from Python is what the next tick starts from."""
    a = urcem.Planner(scene, seed=2, threads=1)
    b = urcem.Planner(scene, seed=2, threads=1)
    ra, rb = a.tick(scene.start_q), b.tick(scene.start_q)
    assert ra["cost"] == rb["cost"]
    mean, _ = b.distribution()
    b.set_mean(mean + 0.05)
    ra, rb = a.tick(scene.start_q, t=0.008), b.tick(scene.start_q, t=0.008)
    assert ra["cost"] != rb["cost"]


def test_set_weights_changes_the_cost(scene):
    q = urcem.Planner(scene, seed=1, threads=1).tick(scene.start_q)
    # One weight changed: the weights say so and the cost of the tick changes.
    p = urcem.Planner(scene, seed=1, threads=1)
    w = p.weights()
    assert set(w) == set(p.term_names)
    p.set_weights({"goal": w["goal"] * 2.0})
    assert p.weights()["goal"] == w["goal"] * 2.0
    assert p.tick(scene.start_q)["cost"] != q["cost"]
    # Every weight doubled: the same samples rank the same (a power of two scales exactly), so the best plan is the
    # same one and each of its weighted terms, and its cost, is exactly twice. (With one weight changed the best
    # sample may be another one, so its terms are not comparable.)
    p = urcem.Planner(scene, seed=1, threads=1)
    p.set_weights({k: v * 2.0 for k, v in w.items()})
    r = p.tick(scene.start_q)
    assert r["cost"] == pytest.approx(2.0 * q["cost"], rel=1e-12)
    for k in q["terms"]:
        assert r["terms"][k] == pytest.approx(2.0 * q["terms"][k], rel=1e-12, abs=1e-15), k


def test_offline_plan_forgets_the_warm_start(scene):
    p = urcem.Planner(scene, seed=4, threads=1)
    first = p.plan(scene.start_q)
    p.tick(scene.start_q, t=0.008)
    again = p.plan(scene.start_q)
    assert again["tick"] == first["tick"] + 2
    assert np.isfinite(again["cost"])


def test_episode_summary_equals_urcem_episode_json(urcem_bin):
    """The same episode through Python and through `urcem episode --json` of the same build: the same summary."""
    out = subprocess.run(
        [str(urcem_bin), "episode", "collision_avoidance", "--seed", "3", "--duration", "4", "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode in (0, 1), out.stderr
    cli = json.loads(out.stdout)
    ep = urcem.Episode("collision_avoidance", 3, duration=4.0)
    py = ep.run()
    assert set(py) == set(cli)
    assert deterministic(py) == deterministic(cli)
    assert ep.done and py == ep.summary()


def test_episode_steps_and_exposes_the_planner():
    ep = urcem.Episode("collision_avoidance", 1, duration=1.0, threads=1)
    s = ep.step()
    assert set(s) == {"t", "joint_state", "clearance", "done", "planner"}
    while ep.last_plan() is None:
        s = ep.step()
    q, qd = ep.plan_state()
    assert q.shape == (6,) and qd.shape == (6,)
    mean, cov = ep.distribution()
    assert mean.shape == (36,)
    ep.set_mean(mean)
    assert ep.step()["planner"] is not None


def test_velocity_commands_are_followed_by_the_servo():
    """With the planner off, a velocity command's segment passes the servo's checks and drives the arm."""
    ep = urcem.Episode("collision_avoidance", 1, duration=3.0, planner=False, threads=1)
    for _ in range(3):
        ep.step_with_none()
    lim = ep.limits()
    want = 0.5 * lim["v_max"] * np.array([1, -1, 1, -1, 1, -1])
    q_start = ep.true_q()
    s = ep.step_velocity(want, hold=1.5)
    for _ in range(120):
        s = ep.step_with_none()
    assert s["joint_state"]["servo_state"] == 2  # Following
    np.testing.assert_allclose(s["joint_state"]["qd_cmd"], want, atol=1e-6)
    assert np.all(np.sign(ep.true_q() - q_start) == np.sign(want))
    assert ep.incidents() == (0, 0)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: urcem.Scene.load("no_such_scene"), "unknown scene `no_such_scene`"),
        (lambda: urcem.Scene.load("/nonexistent/x.toml"), "does not exist"),
        (lambda: urcem.Planner("collision_avoidance", method="sgd"), "unknown planner method `sgd`"),
        (lambda: urcem.Planner("collision_avoidance", batch=0), "batch"),
        (lambda: urcem.Planner("collision_avoidance", threads=0), "threads = 0"),
        (lambda: urcem.Planner("collision_avoidance").tick(np.zeros(5)), "q: expected shape (6)"),
        (lambda: urcem.Planner("collision_avoidance").tick([0, 0, np.nan, 0, 0, 0]), "q: element 2 is NaN"),
        (lambda: urcem.Planner("collision_avoidance").tick(np.zeros(6), t=float("inf")), "t = inf"),
        (lambda: urcem.Planner("collision_avoidance").set_mean(np.zeros(35)), "mean: expected shape (36)"),
        (lambda: urcem.Planner("collision_avoidance").set_mean(np.full(36, np.inf)), "mean: element 0 is inf"),
        (lambda: urcem.Planner("collision_avoidance").set_weights({"nope": 1.0}), "unknown cost term `nope`"),
        (lambda: urcem.Planner("collision_avoidance").set_weights({"goal": -1.0}), "must be finite and >= 0"),
        (lambda: urcem.Planner("collision_avoidance").tick(np.full(6, 100.0)), "cannot plan from this state"),
        (lambda: urcem.WorldModel("collision_avoidance").rollout_q(np.zeros((2, 3, 5))), "q: expected shape"),
        (
            lambda: urcem.WorldModel("collision_avoidance").rollout(
                np.zeros(6), np.zeros(6), np.zeros(6), np.zeros((4, 30))
            ),
            "trajectories: expected shape (n, 36)",
        ),
        (
            lambda: urcem.WorldModel("collision_avoidance").rollout(
                np.zeros(6), np.zeros(6), np.zeros(6), np.zeros((0, 36))
            ),
            "the batch is empty",
        ),
        (lambda: urcem.WorldModel("collision_avoidance").rollout_q("abc"), "q: not a numeric array"),
        (lambda: urcem.Episode("offline_wall", 1), "offline task"),
        (lambda: urcem.Episode("collision_avoidance", 1, duration=-1.0), "duration -1 s out of range"),
        (
            lambda: urcem.Episode("collision_avoidance", 1, planner=False).step_velocity(np.zeros(7)),
            "qd: expected shape (6)",
        ),
        # Issue 28: a batch the interpreter cannot allocate is refused, naming the argument and the limit.
        (
            lambda: urcem.WorldModel("collision_avoidance").rollout(
                np.zeros(6), np.zeros(6), np.zeros(6), np.zeros((2_000_000, 36))
            ),
            "trajectories: a batch of 2000000 rows; at most 1048576 per call",
        ),
        (
            lambda: urcem.WorldModel("collision_avoidance").rollout_q(np.zeros((100_000, 63, 6))),
            "q: 100000 rows × 63 steps would take",
        ),
        # Negative integers are UrcemError naming the argument, not OverflowError.
        (lambda: urcem.Planner("collision_avoidance", batch=-1), "batch = -1: must be an integer from 0 to"),
        (lambda: urcem.Planner("collision_avoidance", seed=-1), "seed = -1: must be an integer from 0 to"),
        (lambda: urcem.Planner("collision_avoidance", seed=2**64), "seed = 18446744073709551616"),
        (lambda: urcem.Planner("collision_avoidance", threads=-2), "threads = -2"),
        (lambda: urcem.Planner("collision_avoidance", iterations=-1), "iterations = -1"),
        (lambda: urcem.WorldModel("collision_avoidance", steps=-1), "steps = -1"),
        (lambda: urcem.Episode("collision_avoidance", seed=-1), "seed = -1"),
        (lambda: urcem.Episode("collision_avoidance", 1, batch=-1), "batch = -1"),
        (lambda: urcem.Episode("collision_avoidance", 1, threads=-1), "threads = -1"),
        # A velocity beyond the servo's limit is refused, naming the joint and the limit.
        (
            lambda: urcem.Episode("collision_avoidance", 1, planner=False).step_velocity(np.full(6, 100.0)),
            "qd[0] = 100 rad/s: joint 0 is limited to ±",
        ),
    ],
)
def test_bad_input_raises_a_clear_error(call, message):
    with pytest.raises(urcem.UrcemError) as e:
        call()
    assert message in str(e.value)
    assert isinstance(e.value, ValueError)


def test_a_velocity_just_over_one_joints_limit_is_refused_and_the_limit_itself_accepted():
    ep = urcem.Episode("collision_avoidance", 1, duration=3.0, planner=False, threads=1)
    for _ in range(3):
        ep.step_with_none()
    v_max = ep.limits()["v_max"]
    over = np.zeros(6)
    over[3] = -v_max[3] * 1.001
    with pytest.raises(urcem.UrcemError, match=r"qd\[3\] = .* rad/s: joint 3 is limited to ±"):
        ep.step_velocity(over)
    # Exactly the limit (what the velocity env sends for an action of ±1) is accepted.
    ep.step_velocity(-v_max, hold=0.05)
    for _ in range(50):
        s = ep.step_with_none()
    assert s["joint_state"]["servo_state"] == 2  # Following
    assert ep.incidents() == (0, 0)


def test_a_scene_object_of_the_wrong_type_raises_type_error():
    with pytest.raises(TypeError, match="scene must be"):
        urcem.Planner(42)
