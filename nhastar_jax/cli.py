"""What every script shares: scenario and config arguments, the plan JSON, errors for people.

Scripts call `run_main(main)`: any input or artefact problem the library reports (a
`ConfigError` or one of its kinds, a `PlanningError`, a `TrainingError`) becomes one line on
stderr, `error: ...`, and exit code 2; no traceback.
"""
from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

from nhastar_jax import config as config_lib
from nhastar_jax import levels, problem, schema, tpcap, world
from nhastar_jax.config import Experiment


def nonneg_int(text: str) -> int:
    """argparse type: a whole number >= 0 (seeds, counts)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text[:40]!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    if v >= 2 ** 63:
        raise argparse.ArgumentTypeError(f"must be below 2**63, got a {len(str(v))}-digit number")
    return v


def pos_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    v = nonneg_int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _float(text: str, ok, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (math.isfinite(v) and ok(v)):
        raise argparse.ArgumentTypeError(f"must be a finite number {what}, got {text}")
    return v


def pos_float(text: str) -> float:
    """argparse type: a finite number > 0 (seconds, lengths)."""
    return _float(text, lambda v: v > 0, "> 0")


def nonneg_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    return _float(text, lambda v: v >= 0, ">= 0")


def write_json(path: str | None, obj) -> None:
    """A script's --json output, if asked for, and the line that says so."""
    if path:
        from nhastar_jax import files
        files.write_json(path, obj)
        print(f"wrote {path}")


def parser(doc: str) -> argparse.ArgumentParser:
    return argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)


def add_config_arg(p: argparse.ArgumentParser, what: str = "") -> None:
    p.add_argument("--config", help="experiment config JSON (default: configs/default.json"
                                    + (", configs/tpcap.json for --tpcap" if what == "scenario" else "") + ")")
    p.add_argument("--level", choices=levels.LEVELS, help="scenario level: its experiment "
                   "configs/level_LEVEL.json (paper, the default: configs/default.json)")


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--scenario", type=int, choices=[1, 2, 3, 4], help="shipped test scenario")
    g.add_argument("--scenario-file", help="scenario JSON file (format: README)")
    g.add_argument("--tpcap", help="TPCAP case CSV, e.g. ../shared/tpcap/Case3.csv")
    g.add_argument("--random", type=nonneg_int, metavar="SEED", help="random lot scenario from SEED")
    add_config_arg(p, "scenario")


def experiment_from_args(a, default: str | None = None) -> Experiment:
    level = getattr(a, "level", None)
    if level and a.config:
        raise config_lib.ConfigError("give --config or --level, not both (a level is a config file)")
    if level:
        return config_lib.load(config_lib.level_config(level))
    return config_lib.load(a.config or default or config_lib.DEFAULT_CONFIG)


def scenario_from_args(a) -> tuple[world.Scenario, Experiment, str]:
    """The scenario, the experiment config and a label; a scenario's own vehicle wins over the
    experiment's, which is used where the scenario names none."""
    exp = experiment_from_args(a, config_lib.TPCAP_CONFIG if a.tpcap else None)
    if a.tpcap:
        sc = tpcap.load_tpcap(a.tpcap)
        label = sc.name
    elif a.scenario:
        sc, label = world.load_fixed_scenario(a.scenario), f"scenario-{a.scenario}"
    elif a.scenario_file:
        sc = world.load_scenario(a.scenario_file)
        label = sc.name or os.path.basename(a.scenario_file)
    else:
        sc = levels.sample(np.random.default_rng(a.random), exp, pose_ok=problem.make_pose_check(exp.planner),
                           name=f"random-{a.random}" + ("" if exp.level.name == "paper" else f"-{exp.level.name}"))
        label = sc.name
    if sc.vehicle is None:
        sc = world.with_vehicle(sc, exp.vehicle)
    return sc, exp, label


def result_json(label: str, planner: str, seed: int, sc: world.Scenario, r) -> dict:
    """The documented plan JSON: other tools check the path from it, so it holds every obstacle
    (polygons, and the polylines and points where the scenario has them)."""
    v = sc.vehicle_or_default
    m = {"width_m": sc.width_m, "height_m": sc.height_m, "resolution_m": sc.resolution_m}
    if tuple(sc.origin) != (0.0, 0.0):
        m["origin"] = [float(sc.origin[0]), float(sc.origin[1])]
    return {
        "scenario": label, "planner": planner, "seed": seed, "success": bool(r.success),
        "reason": r.reason, "time_s": r.time_s, "inference_time_s": r.inference_time_s,
        "expanded_nodes": r.expanded_nodes, "open_list_nodes": r.open_list_nodes,
        "path_length_m": r.path_length_m, "gear_switches": r.gear_switches, "map": m,
        "obstacles": [np.asarray(p).tolist() for p in sc.obstacles],
        # every obstacle the path was planned around (the scenario file's polylines and points too)
        **{k: v for k, v in world.scenario_to_dict(sc).items() if k in ("polylines", "points")},
        "vehicle": schema.to_dict(v),
        "start": [float(x) for x in sc.start], "goal": [float(x) for x in sc.goal],
        "path": [[float(x), float(y), float(t), int(d)] for x, y, t, d in r.path],
    }


def user_errors() -> tuple:
    """The exception kinds that mean bad input or a bad artefact (reported, exit code 2)."""
    errors = [schema.ConfigError, problem.PlanningError]     # search.PlanningError is the same class
    if "nhastar_jax.training" in sys.modules:
        errors.append(sys.modules["nhastar_jax.training"].TrainingError)
    return tuple(errors)


def fail(msg: str, code: int = 2):
    print(f"error: {msg}", file=sys.stderr)
    sys.exit(code)


def run_main(main, argv=None, pin_search: bool = False) -> None:
    """Run a script's main: its return value is the exit code; user errors exit 2 in one line.

    With `pin_search` (the scripts that plan), the search gets one core before JAX starts
    and the overlapped inference the others (`nhastar_jax.runtime`).
    """
    if pin_search:
        from nhastar_jax import runtime
        runtime.pin_search()
        runtime.use_sync_dispatch()
    try:
        code = main(argv)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
    except Exception as e:  # noqa: BLE001 - filtered right below
        if isinstance(e, user_errors()):
            fail(str(e))
        raise
    sys.exit(code or 0)
