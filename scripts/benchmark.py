#!/usr/bin/env python
"""Benchmark a planner on the four fixed scenarios, the TPCAP cases present and random scenarios.

Prints a per-group table and aggregates (success, time, nodes, expansions per second, path
length, gear switches, validity under the independent checker); --json writes everything.

Example: python scripts/benchmark.py --planner hybrid --json bench.json
"""
import argparse
import glob
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from nhastar_jax import checker, cli, search, tpcap, world  # noqa: E402
from nhastar_jax import config as config_lib  # noqa: E402
from nhastar_jax.progress import Progress  # noqa: E402


def run(sc, cfg, guide, seed):
    pr = search.prepare(sc, cfg)
    g = guide.guidance_for(sc, seed=seed) if guide is not None else None
    r = search.plan(pr, cfg, guidance=g, seed=seed)
    valid = bool(r.success and checker.check_path(sc, r.path).ok)
    return {"case": sc.name, "success": bool(r.success), "valid": valid, "reason": r.reason,
            "time_s": r.time_s, "search_time_s": r.search_time_s, "heuristic_time_s": r.heuristic_time_s,
            "inference_time_s": r.inference_time_s, "expanded": r.expanded_nodes,
            "open_list": r.open_list_nodes, "analytic_attempts": r.analytic_attempts,
            "expansions_per_s": r.expanded_nodes / r.search_time_s if r.search_time_s > 0 else None,
            "length_m": r.path_length_m, "gear_switches": r.gear_switches, "map_time_s": pr.map_time_s}


def aggregate(rows):
    ok = [r for r in rows if r["success"]]
    exp = sum(r["expanded"] for r in rows)
    st = sum(r["search_time_s"] for r in rows)
    return {"n": len(rows), "solved": len(ok), "all_valid": all(r["valid"] for r in ok),
            "median_time_s": float(np.median([r["time_s"] for r in rows])) if rows else None,
            "median_time_solved_s": float(np.median([r["time_s"] for r in ok])) if ok else None,
            "mean_time_s": float(np.mean([r["time_s"] for r in rows])) if rows else None,
            "median_expanded": float(np.median([r["expanded"] for r in rows])) if rows else None,
            "median_open_list": float(np.median([r["open_list"] for r in rows])) if rows else None,
            "expansions_per_s_loop": exp / st if st > 0 else None,
            "median_length_m": float(np.median([r["length_m"] for r in ok])) if ok else None,
            "median_gear_switches": float(np.median([r["gear_switches"] for r in ok])) if ok else None}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--planner", choices=["hybrid", "neural"], default="hybrid")
    p.add_argument("--random", type=int, default=100, help="random lot scenarios")
    p.add_argument("--tpcap-dir", default=os.path.join(cli.REPO, "..", "shared", "tpcap"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json")
    a = p.parse_args(argv)
    cfg = config_lib.load_planner_config(os.path.join(cli.REPO, "configs", "planner.json"))
    tcfg = config_lib.load_planner_config(os.path.join(cli.REPO, "configs", "planner_tpcap.json"))
    guide = None
    if a.planner == "neural":
        from nhastar_jax import guidance
        guide = guidance.load_guide()
    groups = {"fixed": [(world.load_fixed_scenario(n), cfg) for n in (1, 2, 3, 4)]}
    files = sorted(glob.glob(os.path.join(a.tpcap_dir, "Case*.csv")),
                   key=lambda f: int(os.path.basename(f)[4:-4]))
    groups["tpcap"] = [(tpcap.load_tpcap(f), tcfg) for f in files]
    check = search.make_pose_check(cfg)
    groups["random"] = [(world.sample_scenario(np.random.default_rng([a.seed, 1000 + i]), pose_ok=check,
                                               name=f"random-{i}"), cfg) for i in range(a.random)]
    out = {"planner": a.planner, "groups": {}}
    bar = Progress(sum(len(v) for v in groups.values()), "benchmark")
    for name, cases in groups.items():
        rows = []
        for sc, c in cases:
            rows.append(run(sc, c, guide, a.seed))
            bar.update(1)
        out["groups"][name] = {"rows": rows, "aggregate": aggregate(rows)}
    for name in ("fixed", "tpcap"):
        rows = out["groups"][name]["rows"]
        if rows:
            print(f"\n{name}:")
            print(cli.table([{k: r[k] for k in ("case", "success", "valid", "time_s", "expanded", "open_list",
                                               "expansions_per_s", "length_m", "gear_switches")} for r in rows],
                            ["case", "success", "valid", "time_s", "expanded", "open_list", "expansions_per_s",
                             "length_m", "gear_switches"]))
    agg = [{"group": k, **v["aggregate"]} for k, v in out["groups"].items()]
    print("\naggregate:")
    print(cli.table(agg, list(agg[0])))
    if a.json:
        cli.write_json(a.json, out)
        print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
