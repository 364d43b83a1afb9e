"""Helpers shared by the scripts: choosing a scenario, JSON output, errors for people."""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

import numpy as np

from nhastar_jax import config as config_lib
from nhastar_jax import search, tpcap, world

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--scenario", type=int, choices=[1, 2, 3, 4], help="shipped test scenario")
    g.add_argument("--scenario-file", help="scenario JSON file (format: README)")
    g.add_argument("--tpcap", help="TPCAP case CSV, e.g. ../shared/tpcap/Case3.csv")
    g.add_argument("--random", type=int, metavar="SEED", help="random lot scenario from SEED")
    p.add_argument("--config", help="planner config JSON (default: configs/planner.json, "
                                     "configs/planner_tpcap.json for --tpcap)")


def scenario_from_args(a) -> tuple[world.Scenario, search.PlannerConfig, str]:
    """Returns the scenario, the planner config and a label for it."""
    if a.tpcap:
        sc = tpcap.load_tpcap(a.tpcap)
        default_cfg = os.path.join(REPO, "configs", "planner_tpcap.json")
        label = sc.name
    else:
        default_cfg = os.path.join(REPO, "configs", "planner.json")
        if a.scenario:
            sc, label = world.load_fixed_scenario(a.scenario), f"scenario-{a.scenario}"
        elif a.scenario_file:
            sc = world.load_scenario(a.scenario_file)
            label = sc.name or os.path.basename(a.scenario_file)
        else:
            cfg = config_lib.load_planner_config(a.config or default_cfg)
            sc = world.sample_scenario(np.random.default_rng(a.random),
                                       pose_ok=search.make_pose_check(cfg), name=f"random-{a.random}")
            label = sc.name
    cfg = config_lib.load_planner_config(a.config or default_cfg)
    return sc, cfg, label


def result_json(label: str, planner: str, seed: int, sc: world.Scenario, r) -> dict:
    """The documented plan JSON (exactly these keys)."""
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
        "vehicle": {"wheelbase_m": v.wheelbase_m, "length_m": v.length_m, "width_m": v.width_m,
                    "rear_overhang_m": v.rear_overhang_m, "max_steer_rad": v.max_steer_rad},
        "start": [float(x) for x in sc.start], "goal": [float(x) for x in sc.goal],
        "path": [[float(x), float(y), float(t), int(d)] for x, y, t, d in r.path],
    }


def write_json(path: str, obj) -> None:
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    with open(path, "w") as f:
        json.dump(_finite(obj), f, indent=1, allow_nan=False)
        f.write("\n")


def _finite(o):
    """Plain JSON values: NumPy scalars unwrapped, NaN and infinities as null (JSON has neither)."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def fail(msg: str, code: int = 2) -> None:
    print(f"error: {msg}", file=sys.stderr)
    sys.exit(code)


def table(rows: list[dict], cols: list[str]) -> str:
    """A small markdown table."""
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(fmt(r.get(c, "")) for c in cols) + " |")
    return "\n".join(out)
