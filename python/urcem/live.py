"""The running controller from Python: tasks, status and operator commands for a live urcem stack.

The same iceoryx2 topics and frames as ``urcem task``, ``urcem ack`` and ``urcem stop`` (the CLI's own Rust code,
linked into this module), so it works against ``urcem up`` (with or without ``--sim``), ``urcem demo`` and the
systemd units alike::

    from urcem.live import Controller

    arm = Controller()                                   # the stack of domain "urcem"
    out = arm.move_to([0.4, 0.1, 0.3, 0, 1, 0, 0])       # x, y, z (m), qw, qx, qy, qz; waits, 1 mm / 0.02 rad
    print(out.state, out.pos_err_m, out.rot_err_rad)     # "reached", 0.0008, 0.004
    arm.move_joints([0, -1.57, 1.57, -1.57, -1.57, 0])

A task ends reached, failed (timeout, no progress), preempted, cancelled, or is rejected at once with the reason
(out of reach, inside an obstacle's safety distance): those are :class:`Outcome` values, not exceptions; check
``out.reached``. Bad arguments (NaN, a quaternion of zero length, tolerances out of range), a stack that is not
running, or a layout mismatch raise :class:`urcem.UrcemError` naming what was wrong. Ctrl-C interrupts a wait
(the task goes on: ``cancel()`` it).

A ``Controller`` stays on the thread that made it (iceoryx2's ports here are single-threaded).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from ._urcem import UrcemError, _Controller

__all__ = ["Controller", "Outcome", "UrcemError", "DEFAULT_TOL_M", "DEFAULT_TOL_RAD"]

#: The default position tolerance of a task, m (as ``urcem task``).
DEFAULT_TOL_M = 0.001
#: The default orientation tolerance of a task, rad.
DEFAULT_TOL_RAD = 0.02


@dataclass(frozen=True)
class Outcome:
    """A task's outcome as the planner published it (``urcem task --json`` has the same keys)."""

    id: str
    kind: str
    state: str
    reason: str
    detail: str
    goal_index: int
    n_goals: int
    goals_reached: int
    pos_err_m: float
    rot_err_rad: float
    pos_tolerance_m: float
    rot_tolerance_rad: float
    duration_s: float | None

    @property
    def reached(self) -> bool:
        """The task ended with every target reached."""
        return self.state == "reached"

    @property
    def rejected(self) -> bool:
        """The planner refused the task (``reason``/``detail`` say why); the arm did not move for it."""
        return self.state == "rejected"

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Outcome:
        return cls(**d)


def _rows(v: Any, width: int, what: str) -> list[list[float]]:
    """One row or a list of rows of ``width`` numbers."""
    try:
        rows = [list(map(float, r)) for r in v] if _nested(v) else [list(map(float, v))]
    except (TypeError, ValueError) as e:
        raise UrcemError(f"{what}: expected {width} numbers or a list of rows of {width}: {e}") from None
    return rows


def _nested(v: Any) -> bool:
    try:
        first = v[0]
    except (TypeError, IndexError, KeyError):
        return False
    return hasattr(first, "__len__")


class Controller:
    """The stack of one iceoryx2 domain (``urcem up --domain``, default ``urcem``)."""

    def __init__(self, domain: str = "urcem", gripper: str | None = None) -> None:
        """``gripper``: the Robotiq URCap socket, ``HOST[:PORT]`` (the robot's address, port 63352; with
        ``urcem up --sim`` its ``--bind``), for :meth:`grip`."""
        self._c = _Controller(domain, gripper)

    @property
    def domain(self) -> str:
        return self._c.domain

    def move_to(
        self,
        pose: Sequence[float] | Sequence[Sequence[float]],
        tol_m: float = DEFAULT_TOL_M,
        tol_rad: float = DEFAULT_TOL_RAD,
        speed: float = 1.0,
        timeout: float = 60.0,
        wait: bool = True,
    ) -> Outcome:
        """Move the TCP to a pose ``[x, y, z, qw, qx, qy, qz]`` in the base frame (or through a list of up to 8).

        With ``wait`` returns when the task ends (reached, failed, preempted, ...), else once it was accepted.
        ``timeout`` s (0: none) fails the task unreached; ``speed`` in (0, 1] caps every joint at that fraction of its
        speed limit.
        """
        return self._reach(pose, 7, "pose", False, tol_m, tol_rad, speed, timeout, wait)

    def move_joints(
        self,
        q: Sequence[float] | Sequence[Sequence[float]],
        tol_m: float = DEFAULT_TOL_M,
        tol_rad: float = DEFAULT_TOL_RAD,
        speed: float = 1.0,
        timeout: float = 60.0,
        wait: bool = True,
    ) -> Outcome:
        """Move the arm to joint positions (6 rad; or a list of up to 8), reached when the TCP is within tolerance."""
        return self._reach(q, 6, "q", True, tol_m, tol_rad, speed, timeout, wait)

    def _reach(self, v, width, what, joints, tol_m, tol_rad, speed, timeout, wait) -> Outcome:
        rows = _rows(v, width, what)
        return Outcome.from_dict(self._c.reach(rows, joints, tol_m, tol_rad, speed, timeout, wait))

    def follow(
        self,
        body: str,
        offset: Sequence[float] | None = None,
        tol_m: float = DEFAULT_TOL_M,
        tol_rad: float = DEFAULT_TOL_RAD,
    ) -> Outcome:
        """Follow a mocap body as a moving goal at ``offset`` (x, y, z or a pose) in its frame; returns once accepted."""
        off = None if offset is None else [float(x) for x in offset]
        return Outcome.from_dict(self._c.follow(body, off, tol_m, tol_rad))

    def hold(self) -> Outcome:
        """Hold where the arm comes to rest (ends the current task, preempted)."""
        return Outcome.from_dict(self._c.hold())

    def cancel(self) -> Outcome:
        """Cancel the current task and hold."""
        return Outcome.from_dict(self._c.cancel())

    def status(self) -> dict[str, Any]:
        """``{"current": Outcome, "recent": [Outcome, ...], "stamp_ns": int}`` (newest ended first)."""
        return _status(self._c.status())

    def statuses(self, timeout: float = 3.0) -> Iterator[dict[str, Any]]:
        """Every new task status frame (as :meth:`status`); raises ``UrcemError`` when none comes for ``timeout`` s."""
        while True:
            s = self._c.next_status(timeout)
            if s is None:
                raise UrcemError(f"no task status from urcem-planner in domain `{self.domain}` for {timeout} s")
            yield _status(s)

    def joint_state(self) -> dict[str, Any]:
        """The servo's newest joint state: ``q``, ``qd``, ``qd_cmd``, ``servo_state``, ``robot_mode``, ..."""
        return self._c.joint_state()

    def grip(
        self,
        action: str | int = "close",
        speed: float = 1.0,
        force: float = 0.5,
        timeout: float = 10.0,
        wait: bool = True,
    ) -> dict[str, Any]:
        """Open, close or move the gripper's fingers to a position (0 open .. 255 closed) over the Robotiq socket.

        Activates it first when it is not. With ``wait`` returns when the motion ends: ``state`` is ``"gripped"``
        (a close stopped by an object), ``"reached"``, ``"closed_on_nothing"`` or ``"stopped_by_object"``, ``ok``
        whether that is what was asked; ``opening_m`` the Hand-E's opening. ``speed`` and ``force`` are fractions of
        the gripper's ranges.
        """
        if action == "open":
            pos, close = 0, False
        elif action == "close":
            pos, close = 255, True
        elif isinstance(action, int) and not isinstance(action, bool):
            pos, close = action, False
        else:
            raise UrcemError(f"grip action {action!r}: 'open', 'close' or a position 0..255")
        return self._c.grip(pos, close, speed, force, timeout, wait)

    def truth(self) -> dict[str, Any]:
        """urcem-sim's truth (simulated arms only): true ``q``, ``qd``, ``min_clearance_m``, ``contact``, ...

        The referee of a run: judge where the arm is from this, not from the planner's outcome.
        """
        return self._c.truth()

    def stop(self, timeout: float = 20.0) -> dict[str, Any]:
        """``urcem stop``: the servo brakes the arm and holds it until :meth:`ack`."""
        return self._c.stop(timeout)

    def ack(self, timeout: float = 20.0) -> dict[str, Any]:
        """``urcem ack``: acknowledge a fault or a stop; ``result`` is ``"Accepted"``, ``"Refused"`` (``remedy``), ..."""
        return self._c.ack(timeout)

    def __repr__(self) -> str:
        return f"Controller(domain={self.domain!r})"


def _status(s: dict[str, Any]) -> dict[str, Any]:
    return {
        "current": Outcome.from_dict(s["current"]),
        "recent": [Outcome.from_dict(o) for o in s["recent"]],
        "stamp_ns": s["stamp_ns"],
    }
