"""Type stubs of the native module ``urcem._urcem`` (see ``python/src/lib.rs`` for the Rust side)."""

from os import PathLike
from typing import Any, TypedDict

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike
SceneLike = "Scene | str | PathLike[str]"

DOF: int
NFREE: int
__version__: str

class UrcemError(ValueError):
    """Bad input (shape, NaN, range), an unknown scene, or a Rust error (its message)."""

def scenarios() -> list[str]:
    """The scenes an episode can run: every scene in config/scenes/ whose task is not an offline plan."""

def config_dir() -> str:
    """The config folder in use ($URCEM_CONFIG_DIR, else config/ above the working directory, else the repo's)."""

class Scene:
    @staticmethod
    def load(path: str | PathLike[str]) -> Scene:
        """A scene name in config/scenes/ (e.g. "collision_avoidance") or a path to a scene .toml."""
    @property
    def name(self) -> str: ...
    @property
    def path(self) -> str: ...
    @property
    def task(self) -> str:
        """"reach", "push" or "offline"."""
    @property
    def start_q(self) -> F64:
        """(6,) rad."""
    @property
    def goal_positions(self) -> F64:
        """(n, 3) m."""
    @property
    def goal_orientations(self) -> F64:
        """(n, 4) unit quaternions w, x, y, z."""
    @property
    def pads(self) -> F64:
        """(n, 2) m (push tasks)."""
    @property
    def method(self) -> str:
        """The scene's `[planner] method`."""
    def fk(self, q: ArrayLike) -> tuple[F64, F64]:
        """Reference f64 forward kinematics: (TCP position (3,), quaternion w, x, y, z (4,))."""

class RolloutResult(TypedDict):
    q: F64
    """(B, steps, 6) rad."""
    tcp: F64
    """(B, steps, 7): position (m) and quaternion (w, x, y, z)."""
    clearance: F64
    """(B, steps) m: minimum over the pairs the planner includes, capped at the scene's margin."""
    distances: F64
    """(B, steps, n_pairs) m."""
    horizon: float

class WorldModel:
    def __init__(self, scene: Scene | str, steps: int | None = None, dt: float | None = None) -> None: ...
    @property
    def steps(self) -> int: ...
    @property
    def dt(self) -> float: ...
    @property
    def n_pairs(self) -> int: ...
    @property
    def nfree(self) -> int: ...
    def rollout(
        self, q0: ArrayLike, qd0: ArrayLike, qdd0: ArrayLike, trajectories: ArrayLike, constrain: bool = True
    ) -> RolloutResult:
        """Rolls out (B, 36) free parameters from the start state on the grid t_i = (i+1)·horizon/steps.

        B is at most 1048576 (the planner's batch limit) and a call at most 2 GiB of results, else UrcemError."""
    def rollout_q(self, q: ArrayLike) -> RolloutResult:
        """Rolls out joint grids (B, S, 6) directly (B and the size limited as in rollout)."""

class PlanResult(TypedDict):
    q: F64
    qd: F64
    coefficients: F64
    t0: float
    dt: float
    cost: float
    terms: dict[str, float]
    min_clearance: float
    cost_per_iteration: F64
    kept: bool
    candidates: int
    tick: int
    tick_ms: float
    mean: F64
    covariance: F64

class Planner:
    def __init__(
        self,
        scene: Scene | str,
        seed: int = 1,
        method: str | None = None,
        batch: int | None = None,
        steps: int | None = None,
        iterations: int | None = None,
        dt: float | None = None,
        threads: int = 2,
    ) -> None: ...
    def tick(
        self, q: ArrayLike, qd: ArrayLike | None = None, qdd: ArrayLike | None = None, t: float = 0.0
    ) -> PlanResult:
        """One warm-started MPC tick from (q, qd, qdd) taking effect at simulated time t (s)."""
    def plan(
        self,
        q: ArrayLike,
        qd: ArrayLike | None = None,
        qdd: ArrayLike | None = None,
        goal: tuple[ArrayLike, ArrayLike] | None = None,
        mean: ArrayLike | None = None,
    ) -> PlanResult:
        """An offline plan: warm start forgotten, optional goal (position, quaternion) and start mean (36,)."""
    def set_goal(self, position: ArrayLike, orientation: ArrayLike) -> None: ...
    def distribution(self) -> tuple[F64, F64]:
        """(mean (36,), covariance (36, 36)) after the last tick."""
    def set_mean(self, mean: ArrayLike) -> None:
        """Warm-start mean (36,) of the next tick (used once)."""
    def weights(self) -> dict[str, float]: ...
    def set_weights(self, weights: dict[str, float]) -> None: ...
    def reset(self) -> None: ...
    @property
    def term_names(self) -> list[str]: ...
    @property
    def method(self) -> str: ...
    @property
    def batch(self) -> int: ...
    @property
    def iterations(self) -> int: ...
    @property
    def steps(self) -> int: ...
    @property
    def dt(self) -> float: ...
    @property
    def nfree(self) -> int: ...
    @property
    def free_per_joint(self) -> int: ...

class JointStateDict(TypedDict):
    q: F64
    qd: F64
    qd_cmd: F64
    qdd_cmd: F64
    stamp: float
    seq: int
    servo_state: int

class StepResult(TypedDict):
    t: float
    joint_state: JointStateDict
    clearance: float
    done: bool
    planner: dict[str, float] | None

class Episode:
    def __init__(
        self,
        scene: Scene | str,
        seed: int = 1,
        duration: float | None = None,
        method: str | None = None,
        batch: int | None = None,
        steps: int | None = None,
        iterations: int | None = None,
        threads: int = 2,
        planner: bool = True,
    ) -> None: ...
    def step(self) -> StepResult: ...
    def step_with_none(self) -> StepResult: ...
    def step_velocity(self, qd: ArrayLike, hold: float = 0.1) -> StepResult:
        """Ramp to qd (6,) rad/s, hold it hold s, brake. |qd[j]| above limits()["v_max"][j] raises UrcemError."""
    def run(self) -> dict[str, Any]:
        """Steps until done; the summary (the keys of `urcem episode --json`)."""
    def summary(self) -> dict[str, Any]: ...
    @property
    def time(self) -> float: ...
    @property
    def done(self) -> bool: ...
    def joint_state(self) -> JointStateDict: ...
    def true_q(self) -> F64: ...
    def goals(self) -> list[tuple[int, float]]: ...
    def incidents(self) -> tuple[int, int]: ...
    def plan_state(self) -> tuple[F64, F64] | None: ...
    def last_plan(self) -> PlanResult | None: ...
    def distribution(self) -> tuple[F64, F64]: ...
    def set_mean(self, mean: ArrayLike) -> None: ...
    def weights(self) -> dict[str, float]: ...
    def set_weights(self, weights: dict[str, float]) -> None: ...
    def limits(self) -> dict[str, F64]: ...

class _Controller:
    """The live stack of one domain (``urcem.live.Controller`` wraps it; outcomes are dicts here)."""

    def __init__(self, domain: str = "urcem", gripper: str | None = None) -> None: ...
    @property
    def domain(self) -> str: ...
    def grip(
        self, pos: int, close: bool, speed: float, force: float, timeout: float, wait: bool
    ) -> dict[str, Any]: ...
    def reach(
        self,
        targets: list[list[float]],
        joints: bool,
        tol_m: float,
        tol_rad: float,
        speed: float,
        timeout: float,
        wait: bool,
    ) -> dict[str, Any]: ...
    def follow(self, body: str, offset: list[float] | None, tol_m: float, tol_rad: float) -> dict[str, Any]: ...
    def hold(self) -> dict[str, Any]: ...
    def cancel(self) -> dict[str, Any]: ...
    def status(self) -> dict[str, Any]: ...
    def next_status(self, timeout: float = 1.0) -> dict[str, Any] | None: ...
    def joint_state(self) -> dict[str, Any]: ...
    def stop(self, timeout: float = 20.0) -> dict[str, Any]: ...
    def ack(self, timeout: float = 20.0) -> dict[str, Any]: ...
    def truth(self) -> dict[str, Any]: ...
