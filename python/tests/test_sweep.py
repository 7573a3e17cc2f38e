"""python -m urcem.sweep: the config, the local runner and Ray (local) give the same rows."""

import json

import pytest

from urcem import sweep


def test_two_episode_sweep_on_ray_gives_the_rows_of_the_local_runner(tmp_path):
    cfg = sweep.check_config({"scenes": ["collision_avoidance"], "methods": ["cem"], "seeds": 2, "duration": 1.5})
    tasks = sweep.tasks(cfg)
    assert len(tasks) == 2
    local = sweep.run_local(tasks, workers=2)
    ray_rows = sweep.run_ray(tasks, address=None, num_cpus=2, include_dashboard=False, log_to_driver=False)
    assert [sweep.deterministic(r) for r in ray_rows] == [sweep.deterministic(r) for r in local]
    for r, seed in zip(local, (1, 2)):
        assert r["scene"] == "collision_avoidance" and r["method"] == "cem" and r["seed"] == seed
        assert r["overrides"] == {}
        assert "success" in r and "goals" in r and "min_clearance_m" in r


def test_row_is_the_episode_summary_plus_the_task_keys():
    import urcem

    row = sweep.run_episode(
        {"scene": "reaction", "method": "mppi", "seed": 4, "overrides": {"batch": 200}, "duration": 1.0, "threads": 1}
    )
    summary = urcem.Episode("reaction", 4, duration=1.0, method="mppi", batch=200, threads=1).run()
    assert set(row) == set(summary) | {"scene", "method", "seed", "overrides"}
    assert sweep.deterministic({k: row[k] for k in summary}) == sweep.deterministic(summary)


def test_grid_expands_every_combination():
    cfg = sweep.check_config(
        {"scenes": ["push", "reaction"], "methods": ["cem", "icem"], "seeds": [7], "grid": {"batch": [100, 200], "iterations": [1, 2]}}
    )
    t = sweep.tasks(cfg)
    assert len(t) == 2 * 2 * 4
    assert {json.dumps(x["overrides"], sort_keys=True) for x in t} == {
        '{"batch": 100, "iterations": 1}',
        '{"batch": 100, "iterations": 2}',
        '{"batch": 200, "iterations": 1}',
        '{"batch": 200, "iterations": 2}',
    }


@pytest.mark.parametrize(
    "cfg, message",
    [
        ({}, "`scenes` must be"),
        ({"scenes": ["push"], "methods": ["sgd"]}, "`methods` must be"),
        ({"scenes": ["push"], "seeds": 0}, "`seeds` = 0"),
        ({"scenes": ["push"], "grid": {"horizon": [1]}}, "grid key `horizon` unknown"),
        ({"scenes": ["push"], "grid": {"batch": []}}, "grid.batch must be"),
        ({"scenes": ["push"], "bogus": 1}, "unknown key(s) ['bogus']"),
        ({"scenes": ["push"], "duration": -3}, "`duration` = -3"),
    ],
)
def test_bad_config_is_refused_naming_the_key(cfg, message):
    with pytest.raises(sweep.SweepError) as e:
        sweep.check_config(cfg, "sweep.toml")
    assert message in str(e.value)


def test_cli_reads_a_toml_config_and_writes_rows(tmp_path, capsys):
    p = tmp_path / "sweep.toml"
    p.write_text('scenes = ["reaction"]\nmethods = ["cem"]\nseeds = [1]\nduration = 0.5\n')
    out = tmp_path / "rows.json"
    assert sweep.main([str(p), "--workers", "1", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert len(rows) == 1 and rows[0]["scene"] == "reaction"
    # The table is the result: on stdout; with --json stdout is the JSON and the table on stderr.
    printed = capsys.readouterr()
    assert "reaction" in printed.out and "episodes on" in printed.err
    assert sweep.main([str(p), "--workers", "1", "--json"]) == 0
    printed = capsys.readouterr()
    assert json.loads(printed.out)[0]["scene"] == "reaction" and "reaction" in printed.err


def test_cli_reports_a_missing_config(tmp_path, capsys):
    assert sweep.main([str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml" in capsys.readouterr().err
