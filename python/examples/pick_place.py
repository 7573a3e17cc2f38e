"""Pick and place with urcem.live: the running controller and the Robotiq gripper socket.

Against the simulated cell::

    urcem up --sim --scene pick_place --bind 127.0.0.1 &
    python python/examples/pick_place.py --cycles 10

On a robot PC (the systemd units' domain, the robot's address for the gripper's URCap socket)::

    python python/examples/pick_place.py --gripper 192.168.1.10 --cycles 10

Each cycle takes one part from its slot in one tray to the matching slot in the other over the post between them:
approach above it, descend to the grasp pose to 1 mm / 0.02 rad, close the gripper (it must grip: OBJ 2), lift, carry,
descend to the place pose to 1 mm, open, retreat. Waypoints above the trays use 5 mm / 0.05 rad: they only need to
clear the walls. The poses are the scene's (config/scenes/pick_place.toml's header): the tool pointing down, the
fingers closing along the base's y axis.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

from urcem.live import Controller, Outcome

DOWN = [0.0, 1.0, 0.0, 0.0]  # w, x, y, z: the tool pointing down
SLOTS = {"A0": (-0.28, -0.45), "A1": (-0.22, -0.45), "B0": (0.22, -0.45), "B1": (0.28, -0.45)}
APPROACH_Z = 0.10  # above a slot: the held part clears the tray walls
GRASP_Z = -0.041  # the TCP on the part's axis, 15 mm below its top
CARRY = [0.0, -0.40, 0.30]  # over the post
WAYPOINT_TOL = (0.005, 0.05)  # m, rad
PRECISE_TOL = (0.001, 0.02)

#: The moves of the cycles, in turn: A0 -> B0, A1 -> B1, then back.
MOVES = [("A0", "B0"), ("A1", "B1"), ("B0", "A0"), ("B1", "A1")]


class CycleFailed(RuntimeError):
    pass


def pose(xyz: list[float] | tuple[float, ...]) -> list[float]:
    return [*xyz, *DOWN]


def goto(arm: Controller, xyz, tol, what: str, timings: dict[str, float]) -> Outcome:
    t0 = time.monotonic()
    out = arm.move_to(pose(xyz), tol_m=tol[0], tol_rad=tol[1], timeout=60)
    timings[what] = timings.get(what, 0.0) + time.monotonic() - t0
    if not out.reached:
        raise CycleFailed(f"{what}: {out.state} ({out.reason}) {out.detail}")
    return out


def grip(arm: Controller, action: str, what: str, timings: dict[str, float]) -> dict:
    t0 = time.monotonic()
    g = arm.grip(action)
    timings[what] = timings.get(what, 0.0) + time.monotonic() - t0
    return g


def cycle(arm: Controller, src: str, dst: str) -> tuple[dict[str, float], float]:
    """One pick and place; per-phase wall times and the grasp's final pose error (m)."""
    t: dict[str, float] = {}
    (sx, sy), (dx, dy) = SLOTS[src], SLOTS[dst]
    goto(arm, (sx, sy, APPROACH_Z), WAYPOINT_TOL, "approach", t)
    grasp = goto(arm, (sx, sy, GRASP_Z), PRECISE_TOL, "descend", t)
    g = grip(arm, "close", "close", t)
    if g["state"] != "gripped":
        # The hold may have wandered a little since the grasp was reached: open, settle on the pose again, retry.
        grip(arm, "open", "close", t)
        goto(arm, (sx, sy, GRASP_Z), PRECISE_TOL, "descend", t)
        g = grip(arm, "close", "close", t)
        if g["state"] != "gripped":
            raise CycleFailed(f"close at {src}: {g['state']} (fingers at {g.get('opening_m', 0) * 1e3:.1f} mm)")
    goto(arm, (sx, sy, APPROACH_Z), WAYPOINT_TOL, "lift", t)
    goto(arm, CARRY, WAYPOINT_TOL, "carry", t)
    goto(arm, (dx, dy, APPROACH_Z), WAYPOINT_TOL, "carry", t)
    goto(arm, (dx, dy, GRASP_Z), PRECISE_TOL, "place", t)
    g = grip(arm, "open", "open", t)
    if not g.get("ok", False):
        raise CycleFailed(f"open at {dst}: {g['state']}")
    goto(arm, (dx, dy, APPROACH_Z), WAYPOINT_TOL, "retreat", t)
    return t, grasp.pos_err_m


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", default="urcem", help="iceoryx2 domain of the running stack")
    ap.add_argument("--gripper", default="127.0.0.1", help="the gripper socket, HOST[:PORT] (the robot's address)")
    ap.add_argument("--cycles", type=int, default=10)
    ap.add_argument("--json", action="store_true", help="print one JSON object at the end")
    a = ap.parse_args(argv)
    if not 1 <= a.cycles <= 1000:
        ap.error("--cycles: 1 to 1000")
    arm = Controller(a.domain, gripper=a.gripper)
    arm.grip("open")
    rows = []
    for i in range(a.cycles):
        src, dst = MOVES[i % len(MOVES)]
        t0 = time.monotonic()
        try:
            phases, grasp_err = cycle(arm, src, dst)
        except CycleFailed as e:
            print(f"cycle {i + 1}: {src} -> {dst} FAILED: {e}", file=sys.stderr)
            arm.hold()
            return 1
        total = time.monotonic() - t0
        rows.append({"cycle": i + 1, "from": src, "to": dst, "s": total, "grasp_err_mm": grasp_err * 1e3, **phases})
        if not a.json:
            parts = ", ".join(f"{k} {v:.1f}" for k, v in phases.items())
            print(f"cycle {i + 1:2d}: {src} -> {dst} {total:5.1f} s (grasp {grasp_err * 1e3:.2f} mm; {parts})")
    times = [r["s"] for r in rows]
    summary = {
        "cycles": len(rows),
        "cycle_s_median": statistics.median(times),
        "cycle_s_max": max(times),
        "cycle_s_min": min(times),
    }
    if a.json:
        print(json.dumps({**summary, "rows": rows}))
    else:
        print(
            f"{len(rows)} cycles: median {summary['cycle_s_median']:.1f} s, "
            f"min {summary['cycle_s_min']:.1f} s, max {summary['cycle_s_max']:.1f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
