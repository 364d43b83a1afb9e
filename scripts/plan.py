#!/usr/bin/env python
"""Plan one parking manoeuvre with Hybrid A* (or Neural Hybrid A*) and report it.

The exit code follows the independent checker: 0 for a path it accepts, 1 when no path was
found or the checker rejects it, 2 for bad input (one line naming the file and field).

Examples:
  python scripts/plan.py --scenario 1 --plot p.png --json p.json
  python scripts/plan.py --tpcap ../shared/tpcap/Case3.csv --plot case3.png
  python scripts/plan.py --scenario 2 --planner neural --plot p.png --json p.json
  python scripts/plan.py --scenario 2 --shortcut 2     # shortcut the found path (2 m splices)
  python scripts/plan.py --scenario-file lot.json --verbose   # also what map building cost
"""
import dataclasses
import sys

import numpy as np

from nhastar_jax import checker, cli, files, problem, report, search


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_scenario_args(p)
    p.add_argument("--planner", choices=["hybrid", "neural"], default="hybrid")
    p.add_argument("--seed", type=cli.nonneg_int, default=0, help="seed of the pruning draws and decoder samples")
    p.add_argument("--checkpoint", default=None, help="model for --planner neural (default: the shipped one "
                   "of the level, checkpoints/cvae_LEVEL, or checkpoints/cvae)")
    p.add_argument("--shortcut", type=cli.nonneg_float, metavar="M", default=None,
                   help="shortcut pass over the found path, splice points M metres apart (0: off; "
                   "default: the config's search.shortcut_m); its time counts in the plan's")
    p.add_argument("--plot", help="write a figure of the result (.png, .pdf or .svg)")
    p.add_argument("--json", help="write the result as JSON to this file")
    p.add_argument("--verbose", action="store_true",
                   help="also print what map building cost, part by part (the grids, the exact test's edges)")
    a = p.parse_args(argv)
    if a.plot:
        files.check_output(a.plot, "--plot", files.FIGURE_FORMATS)
    if a.json:
        files.check_output(a.json, "--json")
    sc, exp, label = cli.scenario_from_args(a)
    cfg = exp.planner
    if a.shortcut is not None:
        cfg = dataclasses.replace(cfg, search=dataclasses.replace(cfg.search, shortcut_m=a.shortcut))
    prob = problem.prepare(sc, cfg)
    if a.verbose:
        parts = ", ".join(f"{k.replace('_', ' ')} {1e3 * v:.1f}" for k, v in prob.map_times.items())
        print(f"map building: {1e3 * prob.map_time_s:.1f} ms ({parts} ms; {len(prob.footprint.a):,} exact-test "
              f"edges, grid {prob.scenario.shape_hw[1]} x {prob.scenario.shape_hw[0]})")
    problem.validate_query(prob)          # bad input fails before the model loads
    guidance = None
    if a.planner == "neural":
        from nhastar_jax import guidance as guidance_lib
        guide = guidance_lib.load_guide(a.checkpoint or guidance_lib.checkpoint_for(exp.level.name),
                                        level=exp.level)
        why = guide.why_unsupported(sc)
        if why:
            print(f"note: guidance unavailable for this map ({why}); planning unguided", file=sys.stderr)
            a.planner = "hybrid"           # what ran, in the table and the JSON
        else:
            guide.warmup()
            search.prewarm(prob, cfg, guided=True)       # compile before the query's clock
            # the query: the map is made at the first pruning expansion; the reported time
            # is from here to the path
            guidance = guide.guidance_for(sc, seed=a.seed, problem=prob, overlap=True)
    r = search.plan(prob, cfg, guidance=guidance, seed=a.seed)
    report_ = checker.check_path(sc, r.path) if r.success else None
    row = {"scenario": label, "planner": a.planner, "success": r.success,
           "time_ms": 1e3 * r.time_s, "expanded": r.expanded_nodes, "open_list": r.open_list_nodes,
           "length_m": r.path_length_m, "gear_switches": r.gear_switches, "cost": r.cost}
    if r.search_cost is not None:          # the shortcut pass ran
        row["cost_before_shortcut"] = r.search_cost
        row["shortcut_ms"] = 1e3 * r.shortcut_time_s
    if r.inference_time_s is not None:
        row["inference_ms"] = 1e3 * r.inference_time_s
    print(report.table([row], list(row)))
    print(f"reason: {r.reason}" + (" (fallback to unguided search)" if r.fallback else ""))
    if report_ is not None:
        print("independent check: " + ("valid" if report_.ok else "INVALID: " + "; ".join(report_.problems)))
    if a.json:
        files.write_json(a.json, cli.result_json(label, a.planner, a.seed, sc, r))
        print(f"wrote {a.json}")
    if a.plot:
        from nhastar_jax import plot
        title = f"{label}: {a.planner}, {r.expanded_nodes} expanded, {1e3 * r.time_s:.1f} ms"
        plot.result_figure(sc, r, a.plot, title=title,
                           dmap=None if guidance is None else np.asarray(search.ready_map(guidance.dmap)),
                           threshold=None if guidance is None else guidance.threshold)
        print(f"wrote {a.plot}")
    return 0 if report_ is not None and report_.ok else 1


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
