"""The scripts: --help everywhere, plan.py's JSON contract, errors for people."""
import json
import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = ["plan.py", "train.py", "make_dataset.py", "evaluate.py", "benchmark.py", "bench_expand.py",
           "render_scenario.py", "tune_guidance.py"]
KEYS = ["scenario", "planner", "seed", "success", "reason", "time_s", "inference_time_s", "expanded_nodes",
        "open_list_nodes", "path_length_m", "gear_switches", "map", "obstacles", "vehicle", "start", "goal", "path"]


def run(*args, check=True):
    p = subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=600)
    if check and p.returncode != 0:
        raise AssertionError(p.stdout + p.stderr)
    return p


@pytest.mark.parametrize("script", SCRIPTS)
def test_help(script):
    p = run(os.path.join("scripts", script), "--help")
    assert "usage" in p.stdout.lower() and len(p.stdout) > 100


def test_plan_json_contract_and_plot(tmp_path):
    j, png = tmp_path / "p.json", tmp_path / "p.png"
    p = run("scripts/plan.py", "--scenario", "1", "--plot", str(png), "--json", str(j))
    assert "independent check: valid" in p.stdout
    d = json.loads(j.read_text())
    assert list(d) == KEYS
    assert d["planner"] == "hybrid" and d["success"] and d["inference_time_s"] is None
    assert set(d["map"]) == {"width_m", "height_m", "resolution_m"}
    assert set(d["vehicle"]) == {"wheelbase_m", "length_m", "width_m", "rear_overhang_m", "max_steer_rad"}
    assert all(len(row) == 4 and row[3] in (-1, 1) for row in d["path"])
    assert png.stat().st_size > 10_000


def test_plan_errors_name_the_problem(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"map": {"width_m": 25, "height_m": 15}, "obstacles": []}')
    p = run("scripts/plan.py", "--scenario-file", str(bad), check=False)
    assert p.returncode == 2 and "missing field 'start'" in p.stderr and "Traceback" not in p.stderr
    p = run("scripts/plan.py", "--scenario", "1", "--planner", "neural", "--checkpoint",
            str(tmp_path / "none"), check=False)
    assert p.returncode == 2 and "no checkpoint there" in p.stderr
    cfg = tmp_path / "cfg.json"
    cfg.write_text('{"search": {"xy_cell": 2}}')
    p = run("scripts/plan.py", "--scenario", "1", "--config", str(cfg), check=False)
    assert p.returncode == 2 and "unknown keys ['xy_cell']" in p.stderr


def test_readme_api_example_runs():
    text = open(os.path.join(REPO, "README.md")).read()
    block = text.split("```python\n", 1)[1].split("```", 1)[0]
    p = subprocess.run([sys.executable, "-c", block], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "(18, 3) (18, 25, 3) (18,) (18,)" in p.stdout and "(2, 18)" in p.stdout


def test_json_output_turns_nan_into_null(tmp_path):
    import numpy as np
    from nhastar_jax import cli
    p = tmp_path / "x.json"
    cli.write_json(str(p), {"a": float("nan"), "b": [np.float32(1.5), np.inf], "c": np.int64(3)})
    assert json.loads(p.read_text()) == {"a": None, "b": [1.5, None], "c": 3}
