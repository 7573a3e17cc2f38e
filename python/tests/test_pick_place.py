"""The pick-and-place example (python/examples/pick_place.py) against `urcem up --sim --scene pick_place`: two cycles,
judged on urcem-sim's truth (the parts' true positions afterwards), not on the example's own report."""

import json
import subprocess
import sys

from conftest import REPO, up_stack

from urcem.live import Controller

SLOT_B = {"part_0": (0.22, -0.45), "part_1": (0.28, -0.45)}


def test_the_pick_place_example_moves_both_parts_to_tray_b_on_the_truth(urcem_bin):
    bind = "127.78.3.2"
    with up_stack(urcem_bin, "pick_place", bind) as (domain, out):
        example = REPO / "python" / "examples" / "pick_place.py"
        args = [sys.executable, str(example), "--cycles", "2", "--json", "--domain", domain, "--gripper", bind]
        r = subprocess.run(args, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, f"{r.stdout}\n{r.stderr}\nlogs in {out}"
        result = json.loads(r.stdout.strip().splitlines()[-1])
        assert result["cycles"] == 2
        print(json.dumps(result))
        truth = Controller(domain).truth()
        parts = {b["name"]: b["position"] for b in truth["bodies"] if b["name"] in SLOT_B}
        assert set(parts) == set(SLOT_B), truth["bodies"]
        for name, (x, y) in SLOT_B.items():
            px, py, _ = parts[name]
            assert abs(px - x) < 0.005 and abs(py - y) < 0.005, f"{name} at {parts[name]}, slot {x, y}"
        assert truth["held_body"] < 0, "nothing held after the last open"
        assert not truth["contact"] and truth["protective_stops"] == 0
