#!/usr/bin/env python
"""Plan one parking manoeuvre with Hybrid A* (or Neural Hybrid A*) and report it.

Examples:
  python scripts/plan.py --scenario 1 --plot p.png --json p.json
  python scripts/plan.py --tpcap ../shared/tpcap/Case3.csv --plot case3.png
  python scripts/plan.py --scenario 2 --planner neural --plot p.png --json p.json
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from nhastar_jax import checker, cli, search, world  # noqa: E402
from nhastar_jax.config import ConfigError  # noqa: E402
from nhastar_jax.training import CheckpointError  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    cli.add_scenario_args(p)
    p.add_argument("--planner", choices=["hybrid", "neural"], default="hybrid")
    p.add_argument("--seed", type=int, default=0, help="seed of the pruning draws and decoder samples")
    p.add_argument("--checkpoint", default=None, help="model for --planner neural (default: the shipped one)")
    p.add_argument("--plot", help="write a figure of the result to this PNG")
    p.add_argument("--json", help="write the result as JSON to this file")
    a = p.parse_args(argv)
    try:
        sc, cfg, label = cli.scenario_from_args(a)
        problem = search.prepare(sc, cfg)
        search.validate_query(problem)
        guidance = dmap = threshold = None
        if a.planner == "neural":
            from nhastar_jax import guidance as guidance_lib
            guide = guidance_lib.load_guide(a.checkpoint)
            guidance = guide.guidance_for(sc, seed=a.seed)
            if guidance is None:
                print("note: guidance unavailable for this map (the model knows 25 x 15 m at "
                      "0.1 m only); planning unguided", file=sys.stderr)
            else:
                dmap, threshold = guidance.dmap, guidance.threshold
        r = search.plan(problem, cfg, guidance=guidance, seed=a.seed)
    except (world.ScenarioError, ConfigError, search.PlanningError, CheckpointError) as e:
        cli.fail(str(e))
    report = checker.check_path(sc, r.path) if r.success else None
    row = {"scenario": label, "planner": a.planner, "success": r.success,
           "time_ms": 1e3 * r.time_s, "expanded": r.expanded_nodes, "open_list": r.open_list_nodes,
           "length_m": r.path_length_m, "gear_switches": r.gear_switches}
    if r.inference_time_s is not None:
        row["inference_ms"] = 1e3 * r.inference_time_s
    print(cli.table([row], list(row)))
    print(f"reason: {r.reason}" + (" (fallback to unguided search)" if r.fallback else ""))
    if report is not None:
        print("independent check: " + ("valid" if report.ok else "INVALID: " + "; ".join(report.problems)))
    if a.json:
        cli.write_json(a.json, cli.result_json(label, a.planner, a.seed, sc, r))
        print(f"wrote {a.json}")
    if a.plot:
        from nhastar_jax import plot
        title = f"{label}: {a.planner}, {r.expanded_nodes} expanded, {1e3 * r.time_s:.1f} ms"
        plot.result_figure(sc, r, a.plot, title=title, dmap=dmap, threshold=threshold)
        print(f"wrote {a.plot}")
    return 0 if r.success else 1


if __name__ == "__main__":
    sys.exit(main())
