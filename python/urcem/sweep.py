"""``python -m urcem.sweep CONFIG [--ray [ADDRESS]] [--workers N] [--out ROWS.json] [--json]``

A sweep of lock-step episodes over scenes x methods x seeds (x an optional parameter grid), from a TOML or JSON
config::

    scenes = ["collision_avoidance", "push"]   # names in config/scenes/ or paths to scene .toml files
    methods = ["cem", "icem", "mppi"]          # optional; default: each scene's own [planner] method
    seeds = 10                                 # N (seeds 1..N) or a list [1, 5, 9]
    duration = 40.0                            # optional: simulated seconds per episode (default: the scenario's)
    threads = 1                                # planner rollout threads per episode (results do not depend on it)
    [grid]                                     # optional: every combination of these planner overrides
    batch = [500, 1000]
    iterations = [1, 3]                        # keys: batch, steps, iterations

Each episode is one task: a Ray task with ``--ray`` (``ray.init(address=ADDRESS)``; without ADDRESS a local Ray
is started; ``--ray auto`` joins the cluster this machine belongs to, ``--ray ray://HEAD:10001`` connects a Ray
Client), else a local process (``concurrent.futures.ProcessPoolExecutor``). Each result row is the episode's
summary (the keys of ``urcem episode --json``) plus ``scene``, ``method``, ``seed`` and ``overrides``. Rows come
back in the order of the task list, whatever the runner. A table aggregated per (scene, method, overrides) is
printed to stderr; ``--out`` writes the rows as JSON, ``--json`` prints them on stdout.
"""

from __future__ import annotations

import argparse
import itertools
import json
import multiprocessing
import os
import statistics
import sys
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

GRID_KEYS = ("batch", "steps", "iterations")
TOP_KEYS = {"scenes", "methods", "seeds", "duration", "threads", "grid"}
METHODS = ("cem", "icem", "mppi")


class SweepError(ValueError):
    """A sweep config that cannot be run (the message names the file and key)."""


def load_config(path: str | Path) -> dict[str, Any]:
    """Reads a sweep config (``.toml`` or ``.json``) and checks its keys and values."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise SweepError(f"{path}: {e.strerror or e}") from e
    try:
        cfg = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as e:
        raise SweepError(f"{path}: {e}") from e
    return check_config(cfg, str(path))


def check_config(cfg: dict[str, Any], where: str = "<config>") -> dict[str, Any]:
    """Validates a sweep config dict; returns it normalised (seeds as a list, methods as a list or [None])."""
    unknown = set(cfg) - TOP_KEYS
    if unknown:
        raise SweepError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(TOP_KEYS)}")
    scenes = cfg.get("scenes")
    if not (isinstance(scenes, list) and scenes and all(isinstance(s, str) for s in scenes)):
        raise SweepError(f"{where}: `scenes` must be a non-empty list of scene names or paths")
    methods = cfg.get("methods", [None])
    if not (isinstance(methods, list) and methods and all(m is None or m in METHODS for m in methods)):
        raise SweepError(f"{where}: `methods` must be a non-empty list of {', '.join(METHODS)}")
    seeds = cfg.get("seeds", 1)
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if not 1 <= seeds <= 100_000:
            raise SweepError(f"{where}: `seeds` = {seeds}: 1..=100000")
        seeds = list(range(1, seeds + 1))
    if not (isinstance(seeds, list) and seeds and all(isinstance(s, int) and s >= 0 for s in seeds)):
        raise SweepError(f"{where}: `seeds` must be a count N or a list of non-negative ints")
    duration = cfg.get("duration")
    if duration is not None and not (isinstance(duration, (int, float)) and 0 < duration <= 86_400):
        raise SweepError(f"{where}: `duration` = {duration!r}: seconds in (0, 86400]")
    threads = cfg.get("threads", 1)
    if not (isinstance(threads, int) and 1 <= threads <= 64):
        raise SweepError(f"{where}: `threads` = {threads!r}: 1..=64")
    grid = cfg.get("grid", {})
    if not isinstance(grid, dict):
        raise SweepError(f"{where}: `grid` must be a table of lists")
    for k, v in grid.items():
        if k not in GRID_KEYS:
            raise SweepError(f"{where}: grid key `{k}` unknown; allowed: {', '.join(GRID_KEYS)}")
        if not (isinstance(v, list) and v and all(isinstance(x, int) and x > 0 for x in v)):
            raise SweepError(f"{where}: grid.{k} must be a non-empty list of positive ints")
    return {
        "scenes": scenes,
        "methods": methods,
        "seeds": seeds,
        "duration": None if duration is None else float(duration),
        "threads": threads,
        "grid": grid,
    }


def tasks(cfg: dict[str, Any]) -> list[dict[str, Any]]:
    """The sweep's episodes in order: scene, method, overrides (grid point), seed."""
    keys = sorted(cfg["grid"])
    points = [dict(zip(keys, vals)) for vals in itertools.product(*(cfg["grid"][k] for k in keys))] or [{}]
    return [
        {
            "scene": scene,
            "method": method,
            "seed": seed,
            "overrides": point,
            "duration": cfg["duration"],
            "threads": cfg["threads"],
        }
        for scene in cfg["scenes"]
        for method in cfg["methods"]
        for point in points
        for seed in cfg["seeds"]
    ]


def run_episode(task: dict[str, Any]) -> dict[str, Any]:
    """One episode of the sweep: its summary plus scene, method, seed and overrides (a picklable row)."""
    from . import Episode, Scene

    scene = Scene.load(task["scene"])
    ep = Episode(
        scene,
        task["seed"],
        duration=task["duration"],
        method=task["method"],
        threads=task["threads"],
        **task["overrides"],
    )
    row = ep.run()
    row["scene"] = task["scene"]
    row["method"] = task["method"] or scene.method
    row["seed"] = task["seed"]
    row["overrides"] = dict(task["overrides"])
    return row


def run_local(task_list: list[dict[str, Any]], workers: int | None = None) -> list[dict[str, Any]]:
    """Every task in local processes; rows in task order."""
    workers = workers or max(1, (os.cpu_count() or 1))
    # spawn, not fork: a forked child would inherit a rayon pool whose threads it does not have.
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(task_list)), mp_context=ctx) as pool:
        return list(pool.map(run_episode, task_list))


def run_ray(task_list: list[dict[str, Any]], address: str | None = None, **init_kw: Any) -> list[dict[str, Any]]:
    """Every task as a Ray task (``ray.init(address)``; ``None`` starts a local Ray); rows in task order."""
    import ray

    started = False
    if not ray.is_initialized():
        ray.init(address=address, **init_kw)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(run_episode)
        return ray.get([remote.remote(t) for t in task_list])
    finally:
        if started:
            ray.shutdown()


WALL_CLOCK_KEYS = ("planner_tick_p50_ms", "planner_tick_p99_ms", "wall_s", "realtime_factor")


def deterministic(row: dict[str, Any]) -> dict[str, Any]:
    """A row without its wall-clock figures (equal for every run of the same task)."""
    return {k: (0.0 if k in WALL_CLOCK_KEYS else v) for k, v in row.items()}


def table(rows: list[dict[str, Any]]) -> str:
    """Rows aggregated per (scene, method, overrides): success rate, total time median, min clearance, collisions,
    planner tick p50."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["scene"], r["method"], json.dumps(r["overrides"], sort_keys=True)), []).append(r)
    head = f"{'scene':<22} {'method':<6} {'overrides':<28} {'n':>3} {'success':>7} {'time_s':>8} {'min_clr_m':>9} {'coll':>4} {'tick_ms':>7}"
    lines = [head]
    for (scene, method, ov), rs in groups.items():
        ok = [r for r in rs if r["success"]]
        times = [sum(g["time_s"] or 0.0 for g in r["goals"]) for r in ok]
        med = f"{statistics.median(times):8.2f}" if times else f"{'-':>8}"
        lines.append(
            f"{scene:<22} {method:<6} {ov:<28} {len(rs):>3} {len(ok) / len(rs):>7.0%} {med} "
            f"{min(r['min_clearance_m'] for r in rs):>9.3f} {sum(r['collisions'] for r in rs):>4} "
            f"{statistics.median(r['planner_tick_p50_ms'] for r in rs):>7.2f}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m urcem.sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("config", help="sweep config (.toml or .json)")
    ap.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="run each episode as a Ray task; ADDRESS: 'auto' (this machine's cluster), ray://HEAD:10001 "
        "(Ray Client) or HEAD:6379; none: start a local Ray",
    )
    ap.add_argument("--workers", type=int, default=None, help="local processes (without --ray; default: CPUs)")
    ap.add_argument("--out", type=Path, help="write the rows as JSON here")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON on stdout")
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config)
    except SweepError as e:
        print(f"urcem.sweep: {e}", file=sys.stderr)
        return 2
    task_list = tasks(cfg)
    runner = "ray" if args.ray is not None else f"{args.workers or os.cpu_count()} local processes"
    print(f"urcem.sweep: {len(task_list)} episodes on {runner}", file=sys.stderr)
    if args.ray is not None:
        rows = run_ray(task_list, address=args.ray or None)
    else:
        rows = run_local(task_list, args.workers)
    # The table is the result on a terminal (stdout); with --json, stdout is the JSON and the table goes to stderr.
    print(table(rows), file=sys.stderr if args.json else sys.stdout)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1))
    if args.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
