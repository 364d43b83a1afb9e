"""The scripts: --help everywhere, plan.py's JSON contract and exit codes, errors for people.

Bad input is tried as a new user would: each case must end with exit code 2 and one line
`error: ...` naming the file or flag and the field, with no traceback and nothing written.
"""
import json
import math
import os
import runpy
import subprocess
import sys

import numpy as np
import pytest

from nhastar_jax import files, tuning, world

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = ["plan.py", "train.py", "make_dataset.py", "evaluate.py", "benchmark.py", "bench_expand.py",
           "render_scenario.py", "tune_guidance.py", "render_levels.py", "bench_inference.py",
           "bench_scaling.py", "ab_guidance.py", "regress.py", "bench_map.py", "learning_curve.py"]
KEYS = ["scenario", "planner", "seed", "success", "reason", "time_s", "inference_time_s", "expanded_nodes",
        "open_list_nodes", "path_length_m", "gear_switches", "map", "obstacles", "vehicle", "start", "goal", "path"]


def run(*args, check=True):
    p = subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=600)
    if check and p.returncode != 0:
        raise AssertionError(p.stdout + p.stderr)
    return p


def script(name, *args, capsys):
    """Run scripts/NAME in this process (fast); returns (exit code, stdout, stderr)."""
    old = sys.argv
    sys.argv = [name, *map(str, args)]
    try:
        runpy.run_path(os.path.join(REPO, "scripts", name), run_name="__main__")
        code = 0
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        sys.argv = old
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("name", SCRIPTS)
def test_help(name, capsys):
    # in this process (as `python scripts/NAME` runs it: runpy as __main__): a subprocess per
    # script spent ~5 s each importing JAX; plan.py's tests below run it as a subprocess
    code, out, err = script(name, "--help", capsys=capsys)
    assert code == 0 and "usage" in out.lower() and len(out) > 100, err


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


def test_plan_verbose_prints_what_map_building_cost(tmp_path):
    lot = world.as_sensor_map(world.load_fixed_scenario(1), 200, 800)
    f = tmp_path / "sensor.json"
    world.save_scenario(lot, str(f))
    p = run("scripts/plan.py", "--scenario-file", str(f), "--verbose")
    line = next(l for l in p.stdout.splitlines() if l.startswith("map building:"))
    assert "collision grid" in line and "exact edges" in line and "exact-test edges" in line, line
    assert "independent check: valid" in p.stdout


def test_readme_api_example_runs():
    text = open(os.path.join(REPO, "README.md")).read()
    blocks = [b.split("```", 1)[0] for b in text.split("```python\n")[1:]]
    assert len(blocks) == 2                       # the motion core, then the planner's step
    check = ("\nfirst = motion.expand_jit(prims, grid, np.array([5.0, 3.0, 0.0], np.float32), 1.0, 0.0)"
             "\nprint(first.pose.shape, first.path.shape, first.cost.shape, first.valid.shape)"
             "\nprint(succ.valid.shape, e.pose.shape, e.keep.shape, int(e.keep.sum()) > 0)")
    p = subprocess.run([sys.executable, "-c", "\n".join(blocks) + check], cwd=REPO, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "(18, 3) (18, 25, 3) (18,) (18,)" in p.stdout and "(18,) (18, 3) (18,) True" in p.stdout


def _scenario_file(tmp_path, name=None, **changes):
    name = name or f"s{len(list(tmp_path.glob('*.json')))}.json"
    d = world.scenario_to_dict(world.load_fixed_scenario(1))
    for path, value in changes.items():
        node = d
        keys = path.split("__")
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = value
    p = tmp_path / name
    p.write_text(json.dumps(d))
    return p


def _config_file(tmp_path, text, name=None):
    p = tmp_path / (name or f"cfg{len(list(tmp_path.glob('*.json')))}.json")
    p.write_text(text)
    return p


def bad_cases(tmp_path):
    """(args of plan.py, text the error line must contain) for the new-user cases of issue 9."""
    ok = world.load_fixed_scenario(1)
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    (tmp_path / "bin.json").write_bytes(bytes(range(256)))
    tp = tmp_path / "nan.csv"
    tp.write_text("1,2,nan,4,5,6,0")
    return [
        (["--scenario-file", _scenario_file(tmp_path, map__resolution_m=0.001)], "exceed the limit of 16,000,000"),
        (["--scenario-file", _scenario_file(tmp_path, map__width_m=10000.0, map__height_m=10000.0)], "exceed the limit"),
        (["--scenario-file", _scenario_file(tmp_path, map__resolution_m=5.0)], "resolution_m' must be at most 0.5"),
        (["--scenario-file", _scenario_file(tmp_path, map__resolution_m="0.1")], "resolution_m' must be a finite number"),
        (["--scenario-file", _scenario_file(tmp_path, map__resolution_m="abc")], "resolution_m' must be a finite number"),
        (["--scenario-file", _scenario_file(tmp_path, map__resolution_m=None)], "resolution_m' must be a finite number"),
        (["--scenario-file", _scenario_file(tmp_path, vehicle={**world.scenario_to_dict(ok).get("vehicle", {}),
                                                              "max_steer_rad": 3.5})], "max_steer_rad' must be below 80 deg"),
        (["--scenario-file", _scenario_file(tmp_path, vehicle={"length_m": 1.0})], "wheelbase_m' must be less than length_m"),
        (["--scenario-file", tmp_path / "bin.json"], "not a text scenario file"),
        (["--tpcap", tp], "nan.csv: value 3 is not a finite number"),
        (["--scenario", 1, "--config", _config_file(tmp_path, '{"motion": {"substep_m": 5}}')], "substep_m' must lie in (0, step_m]"),
        (["--scenario", 1, "--config", _config_file(tmp_path, '{"costs": {"reverse_factor": -5}}')], "reverse_factor' must be >= 0"),
        (["--scenario", 1, "--config", _config_file(tmp_path, '{"search": {"heuristic_weight": NaN}}')], "heuristic_weight' must be a finite number"),
        (["--scenario", 1, "--config", _config_file(tmp_path, '{"motion": {"disc_rows": 1000, "disc_cols": 1000}}')], "at most 256 discs"),
        (["--scenario", 1, "--config", _config_file(tmp_path, '{"search": {"xy_cell": 2}}')], "unknown keys ['xy_cell']"),
        (["--scenario", 1, "--config", tmp_path / "bin.json"], "not a text config file"),
        (["--scenario", 1, "--plot", tmp_path / "noext"], "needs one of the extensions .png, .pdf, .svg"),
        (["--scenario", 1, "--plot", tmp_path / "p.xyz"], "not .xyz"),
        (["--scenario", 1, "--json", tmp_path / "adir"], "path is a directory"),
        (["--scenario", 1, "--json", "/dev/full"], "/dev/full: --json path is not a regular file"),
        (["--scenario", 1, "--json", tmp_path / "afile" / "p.json"], "is a file, not a directory"),
        (["--scenario", 1, "--planner", "neural", "--checkpoint", tmp_path / "none"], "no checkpoint there"),
        (["--scenario-file", _scenario_file(tmp_path, start={"x": 1.5, "y": 12.0, "heading_deg": 0.0})], "is in collision"),
    ]


def test_bad_input_gives_one_line_and_exit_2(tmp_path, capsys):
    for args, needle in bad_cases(tmp_path):
        code, out, err = script("plan.py", *args, capsys=capsys)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code == 2, (args, code, err)
        assert lines and lines[-1].startswith("error: ") and needle in lines[-1], (args, err)
        assert "Traceback" not in err, (args, err)
    assert not list(tmp_path.rglob("*.tmp*")) and not (tmp_path / "noext").exists()


@pytest.mark.slow
def test_odd_but_valid_input_plans(tmp_path, capsys):
    # a heading of 1e17 deg is a valid angle (280 deg): wrapped in float64 it plans like 280
    same = _scenario_file(tmp_path, "a.json", start={"x": 6.0, "y": 6.5, "heading_deg": 1e17})
    ref = _scenario_file(tmp_path, "b.json", start={"x": 6.0, "y": 6.5, "heading_deg": 280.0})
    assert math.remainder(1e17, 360) == pytest.approx(-80.0)
    ja, jb = tmp_path / "a.out.json", tmp_path / "b.out.json"
    assert script("plan.py", "--scenario-file", same, "--json", ja, capsys=capsys)[0] == 0
    assert script("plan.py", "--scenario-file", ref, "--json", jb, capsys=capsys)[0] == 0
    assert json.loads(ja.read_text())["path"] == json.loads(jb.read_text())["path"]
    # start == goal is a trivial query with a valid path
    g = world.scenario_to_dict(world.load_fixed_scenario(1))["goal"]
    code, out, _ = script("plan.py", "--scenario-file", _scenario_file(tmp_path, "c.json", start=g), capsys=capsys)
    assert code == 0 and "independent check: valid" in out
    cfg = _config_file(tmp_path, '{"motion": {"n_steer": 1}}')
    assert script("plan.py", "--scenario", 2, "--config", cfg, capsys=capsys)[0] in (0, 1)   # accepted


def test_exit_code_follows_the_search(tmp_path, capsys):
    cfg = _config_file(tmp_path, '{"search": {"max_expansions": 1, "analytic_every_m": 1000.0}}')
    code, out, _ = script("plan.py", "--scenario", 4, "--config", cfg, capsys=capsys)
    assert code == 1 and "expansion budget reached (1)" in out


def test_other_scripts_refuse_bad_input(tmp_path, capsys):
    (tmp_path / "adir").mkdir()
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04" + bytes(200))
    cases = [
        ("render_scenario.py", ["--scenario", 1, "--out", tmp_path / "adir"], "path is a directory"),
        ("render_scenario.py", ["--scenario", 1, "--out", tmp_path / "r.png", "--save-json", tmp_path / "adir"], "path is a directory"),
        ("make_dataset.py", ["--num-scenarios", 2, "--out", tmp_path / "adir"], "dataset path is a directory"),
        ("train.py", ["--data", tmp_path / "bad.npz"], "not a readable .npz dataset"),
        ("train.py", ["--data", tmp_path / "none.npz"], "no dataset there"),
        ("evaluate.py", ["--json", tmp_path / "adir"], "path is a directory"),
        ("benchmark.py", ["--random", 0, "--pythonrobotics", tmp_path / "adir"], "not a PythonRobotics checkout"),
        ("ab_guidance.py", ["--variant", "b: nope=1"], "--variant b: unknown keys ['nope']"),
        ("ab_guidance.py", ["--variant", "b: ridge_boost=x"], "field 'ridge_boost' must be a finite number, got 'x'"),
        ("ab_guidance.py", ["--variant", "b: prob=3"], "field 'prob' must lie in [0, 1]"),
        ("ab_guidance.py", ["--variant", "b: escape_first"], "is not key=value"),
        ("ab_guidance.py", ["--variant", "escape_first=true"], "expected 'NAME: key=value ...'"),
        ("ab_guidance.py", ["--variant", "b: escape_first=true", "--json", tmp_path / "adir"], "path is a directory"),
        ("ab_guidance.py", ["--variant", f"b: checkpoint={tmp_path / 'nockpt'}"], "nockpt: no checkpoint there"),
        ("ab_guidance.py", ["--variant", "b: guidance.prob=1"], "unknown planner section 'guidance'"),
        ("ab_guidance.py", ["--variant", "b: search.nope=1"], "--variant b: search: unknown keys ['nope']"),
        ("ab_guidance.py", ["--variant", "b: search.max_expansions=0.5"], "field 'max_expansions' must be a whole number"),
        ("ab_guidance.py", ["--variant", "b: prob=1", "--rule", "matched"], "--rule matched needs --baseline-weights"),
        ("ab_guidance.py", ["--variant", "b: prob=1", "--baseline-weights", "0"], "baseline weights must be finite and > 0"),
        ("tune_guidance.py", ["--sweep", "mirror=on,off"], "unknown guidance field 'mirror'"),
        ("tune_guidance.py", ["--sweep", "threshold=0.2,2"], "field 'threshold' must lie in [0, 1]"),
        ("tune_guidance.py", ["--sweep", "threshold"], "expected KEY=v1,v2"),
        ("tune_guidance.py", ["--sweep", "keep_best=maybe"], "'maybe' is not a value of it"),
        ("evaluate.py", ["--figdir", tmp_path / "bad.npz"], "--figdir"),
        ("bench_map.py", ["--json", tmp_path / "adir"], "path is a directory"),
    ]
    for name, args, needle in cases:
        code, _, err = script(name, *args, capsys=capsys)
        assert code == 2 and needle in err and "Traceback" not in err, (name, args, err)
    assert not list((tmp_path / "adir").iterdir()) and not list(tmp_path.glob("adir*chunks"))
    for name, args in (("plan.py", ["--random", -1]), ("evaluate.py", ["--num", -1]), ("evaluate.py", ["--runs", 0]),
                       ("make_dataset.py", ["--seed", -5])):
        code, _, err = script(name, *args, capsys=capsys)
        assert code == 2 and "must be >=" in err and "Traceback" not in err, (name, args, err)


@pytest.mark.slow
def test_levels_from_the_command_line(tmp_path, capsys):
    """--level reaches the generator from plan.py, render_levels.py and evaluate.py; a level
    with --config is refused in one line."""
    j = tmp_path / "lv.json"
    code, out, _ = script("plan.py", "--random", 4, "--level", "normal", "--json", j, capsys=capsys)
    d = json.loads(j.read_text())
    assert code in (0, 1) and d["scenario"].startswith("random-4-normal")
    assert d["vehicle"]["wheelbase_m"] == 2.8                     # the level's car (TPCAP's)
    if code == 0:
        assert "independent check: valid" in out
    code, _, err = script("plan.py", "--random", 4, "--level", "normal", "--config", "configs/default.json",
                          capsys=capsys)
    assert code == 2 and "not both" in err and "Traceback" not in err
    # (the level plan.py used: its compiled steps serve again; test_levels.py plans the others)
    code, out, _ = script("evaluate.py", "--level", "normal", "--conventional-only", "--num", 2,
                          "--json", tmp_path / "st.json", capsys=capsys)
    st = json.loads((tmp_path / "st.json").read_text())
    assert code == 0 and st["level"] == "normal" and st["aggregate"]["n"] == 2 and "| normal |" in out
    code, out, _ = script("render_levels.py", "--out", tmp_path / "l.png", "--samples", 1,
                          "--levels", "normal", "extreme", capsys=capsys)
    assert code == 0 and (tmp_path / "l.png").stat().st_size > 10_000


def test_failed_write_keeps_the_previous_file(tmp_path, monkeypatch):
    p = tmp_path / "p.json"
    files.write_json(str(p), {"good": 1})

    def full_disk(fd):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(files.OutputError, match="p.json: cannot write JSON output .No space left on device"):
        files.write_json(str(p), {"new": list(range(1000))})
    assert json.loads(p.read_text()) == {"good": 1}
    assert [f.name for f in tmp_path.iterdir()] == ["p.json"]


def test_json_output_turns_nan_into_null(tmp_path):
    p = tmp_path / "x.json"
    files.write_json(str(p), {"a": float("nan"), "b": [np.float32(1.5), np.inf], "c": np.int64(3)})
    assert json.loads(p.read_text()) == {"a": None, "b": [1.5, None], "c": 3}


@pytest.mark.slow
def test_ab_guidance_pairs_variants_on_validation_lots(tmp_path, capsys):
    """scripts/ab_guidance.py on two paper-lot validation lots: the stored knobs, a knob variant
    and a planner variant (whose conventional twin runs too), every path checked, each variant
    against the conventional planner of its own planner config and against the cost-matched one
    (the conventional planner at weight 3 runs on every lot), and the matched rule's pick."""
    j = tmp_path / "ab.json"
    code, out, err = script("ab_guidance.py", "--variant", "p1: prob=1.0", "--variant", "fine: search.start_refined=true",
                            "--num", 2, "--baseline-weights", 3, "--rule", "matched", "--json", j, capsys=capsys)
    assert code == 0, err
    d = json.loads(j.read_text())
    assert len(d["rows"]) == 2 and d["pick"] in ("stored", "p1", "fine")
    assert set(d["summary"]) == {"stored", "p1", "fine"}
    for r in d["rows"]:
        assert all(r[k]["valid"] for k in ("hybrid", "stored", "p1", "fine", "hybrid_fine") if r[k]["success"])
        assert "cells and the exact footprint test" in r["hybrid_fine"]["reason"]
        assert "cells and the exact footprint test" not in r["hybrid"]["reason"]
        # p = 1 prunes every low successor
        assert r["p1"]["open_list"] <= r["hybrid"]["open_list"] or r["p1"]["fallback"]
        assert r["hybrid_w3"]["success"] and r["hybrid_w3"]["valid"]
    for name in ("stored", "p1"):        # against weight 3 only where it is no dearer on average
        m, rows = d["summary"][name], d["rows"]
        cost = np.mean([r[name]["cost"] / r["hybrid"]["cost"] for r in rows])
        w3 = np.mean([r["hybrid_w3"]["cost"] / r["hybrid"]["cost"] for r in rows])
        w3_time = np.median([r["hybrid_w3"]["time_s"] / r["hybrid"]["time_s"] for r in rows])
        base = "hybrid_w3" if w3 <= cost and w3_time < 1 else "hybrid"
        assert m["matched_weight"] == (3.0 if base == "hybrid_w3" else 1.5)
        np.testing.assert_allclose(m["matched_time_ratio"],
                                   np.median([r[name]["time_s"] / r[base]["time_s"] for r in rows]), rtol=1e-9)
    assert d["rule"] == "matched" and d["pick"] == tuning.choose_guidance(
        [dict(s, name=n) for n, s in d["summary"].items()], "matched")["name"]
    assert f"the tuning rule takes {d['pick']}" in out
