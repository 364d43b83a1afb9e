#!/usr/bin/env python
"""Choose tau, K (and the heuristic boost) on the validation split (never the test scenarios)
and report map quality.

For every validation scenario of the dataset it decodes the distribution map and measures, per
threshold, the recall of the conventional planner's path poses and the fraction of free space
above it, and the inference latency for each K; then it
runs conventional and neural Hybrid A* on a subset for each (K, tau, boost, p) and picks the setting with
the fewest median open-list nodes (within 0.02 of the best, the fastest, inference included)
whose success rate matches the baseline, whose median path-cost ratio is at most 1.05 and,
where any setting manages it, whose fallback rate is at most 5 % (--rule nodes). With
--baseline-weights W ... the conventional planner also runs at those heuristic weights, and
--rule matched picks the setting fastest against the fastest of them whose mean path cost
is no higher than the setting's: weighted A* buys speed with path cost too, and a guide must
beat it at the same cost.
With --level or --config the planner (and the knobs not swept) are that experiment's, the
planner the knobs will serve; else the checkpoint's training experiment's.
The chosen knobs are stored with the checkpoint (its meta.json); the sweep goes to
docs/results/guidance_sweep_NAME.json and the figure to docs/figures/map_quality_NAME.png.

Example: python scripts/tune_guidance.py --data data/train.npz
"""
import os

from nhastar_jax import (
    checkpoint,
    cli,
    dataset,
    evaluate,
    files,
    guidance,
    plot,
    problem,
    report,
    schema,
)
from nhastar_jax.config import REPO


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--data", default="data/train.npz")
    p.add_argument("--checkpoint", default=guidance.DEFAULT_CHECKPOINT)
    p.add_argument("--samples", type=cli.pos_int, nargs="+", default=[1, 2, 4])
    p.add_argument("--temperatures", type=float, nargs="+", default=[1.0, 0.5, 0.0],
                   help="z ~ p(z | c) with its spread scaled by T (N(0, T^2 I) for the paper prior): 1 is the prior (the paper's sampling), 0 its mode")
    p.add_argument("--thresholds", type=float, nargs="+", default=list(evaluate.THRESHOLDS),
                   help="tau values swept (default: %(default)s)")
    p.add_argument("--boosts", type=float, nargs="+",
                   help="guidance.heuristic_boost values swept (default: the base config's alone)")
    p.add_argument("--ridges", type=float, nargs="+",
                   help="guidance.ridge_boost values swept: how much later a kept successor above tau "
                        "is searched the lower its map value (default: the base config's alone)")
    p.add_argument("--probs", type=float, nargs="+",
                   help="Algorithm 2's pruning probability p swept (default: the paper's 0.8 alone)")
    p.add_argument("--areas", type=float, nargs="+",
                   help="also sweep tau set per map: the value above which this fraction of the "
                        "map's pixels lie (guidance.area; default: fixed thresholds only)")
    p.add_argument("--resume-thresholds", type=float, nargs="+",
                   help="guidance.resume_threshold values swept: the tau a resumed fallback first "
                        "goes on at (default: the base config's alone)")
    p.add_argument("--unguided-expansions", type=int, nargs="+",
                   help="guidance.unguided_expansions values swept: expansions a query makes unpruned "
                        "before it asks for the map (default: the base config's alone)")
    p.add_argument("--keep-best", choices=["off", "on"], nargs="+",
                   help="guidance.keep_best values swept: where pruning would remove every successor "
                        "a node has left, keep the one the map rates highest (default: the base "
                        "config's alone)")
    p.add_argument("--plan-scenarios", type=cli.pos_int, default=60, help="validation scenarios planned per tau")
    p.add_argument("--stream", action="store_true",
                   help="plan --plan-scenarios validation-stream lots (evaluate.validation_stream: the "
                        "validation indices' first draws, hard ones included) instead of the dataset's "
                        "validation scenarios")
    p.add_argument("--results", help="sweep JSON (default: docs/results/guidance_sweep_NAME.json, "
                                     "NAME the checkpoint's folder name)")
    p.add_argument("--figure", help="map figure (default: docs/figures/map_quality_NAME.png)")
    p.add_argument("--baseline-weights", type=cli.pos_float, nargs="+", default=[], metavar="W",
                   help="also run the conventional planner at these heuristic weights on the planned lots; "
                        "each setting then gets matched_time_ratio, its time against the fastest of them "
                        "whose mean path cost is no higher than its own")
    p.add_argument("--rule", choices=evaluate.RULES, default="nodes",
                   help="nodes: fewest open-list nodes (within 0.02), then fastest; matched: fastest "
                        "against the cost-matched conventional planner (needs --baseline-weights)")
    p.add_argument("--dry-run", action="store_true", help="report only; leave the checkpoint's knobs alone")
    a = p.parse_args(argv)
    if a.rule == "matched" and not a.baseline_weights:
        p.error("--rule matched needs --baseline-weights")
    name = os.path.basename(os.path.abspath(a.checkpoint))
    a.results = a.results or os.path.join(REPO, "docs", "results", f"guidance_sweep_{name}.json")
    a.figure = a.figure or os.path.join(REPO, "docs", "figures", f"map_quality_{name}.png")
    files.check_output(a.results)
    files.check_output(a.figure, "--figure", files.FIGURE_FORMATS)
    if any(not t >= 0 for t in a.temperatures):
        cli.fail("--temperatures must be >= 0")
    if any(not 0 <= t <= 1 for t in a.thresholds):
        cli.fail("--thresholds must lie in [0, 1]")
    if a.boosts and any(not b >= 0 for b in a.boosts):
        cli.fail("--boosts must be >= 0")
    if a.ridges and any(not b >= 0 for b in a.ridges):
        cli.fail("--ridges must be >= 0")
    if a.probs and any(not 0 <= q <= 1 for q in a.probs):
        cli.fail("--probs must lie in [0, 1]")
    if a.areas and any(not 0 < q < 1 for q in a.areas):
        cli.fail("--areas must lie in (0, 1)")
    if a.resume_thresholds and any(not 0 <= q <= 1 for q in a.resume_thresholds):
        cli.fail("--resume-thresholds must lie in [0, 1]")
    if a.unguided_expansions and any(n < 0 for n in a.unguided_expansions):
        cli.fail("--unguided-expansions must be >= 0")
    # the planner and the knobs not swept come from --config / --level when given (the planner
    # the knobs will be used with), else from the checkpoint's training experiment
    exp = cli.experiment_from_args(a) if (a.config or a.level) else None
    data = dataset.load(a.data)
    model = checkpoint.load_model(a.checkpoint)
    base = exp.guidance if exp is not None else None
    exp = exp or model.experiment
    out = evaluate.guidance_sweep(model, data, exp, a.samples, thresholds=tuple(a.thresholds),
                                  n_plan=a.plan_scenarios, temperatures=a.temperatures, guidance_base=base,
                                  boosts=a.boosts, probs=a.probs, areas=a.areas or (),
                                  resume_thresholds=a.resume_thresholds, unguided=a.unguided_expansions,
                                  ridges=a.ridges, weights=a.baseline_weights, rule=a.rule,
                                  keep_best=[k == "on" for k in a.keep_best] if a.keep_best else None,
                                  plan_problems=[problem.prepare(sc, exp.planner) for _, sc in
                                                 evaluate.validation_stream(a.plan_scenarios, exp)]
                                  if a.stream else None)
    rows = [{"K": k, "temperature": temp, "tau": t, **q} for (k, temp), qs in out["quality"].items()
            for t, q in qs.items()]
    print("Map quality on the validation split (mean over scenarios; recall of the conventional "
          "planner's path poses, free space above tau):")
    print(report.table(rows, ["K", "temperature", "tau", "recall", "free_above"]))
    print("\nInference latency after compilation (condition image + K decodes + transfer), median of 20:")
    print(report.table([{"K": k, **v} for k, v in out["latency"].items()], ["K", "median_ms"]))
    print(f"\nPlanner sweep on {out['planned_scenarios']} validation"
          f"{'-stream lots' if a.stream else ' scenarios'}:")
    print(report.table(out["sweep"], list(out["sweep"][0])))
    chosen = out["chosen"]
    files.write_json(a.results, {"checkpoint": os.path.abspath(a.checkpoint), "quality": rows,
                                 "latency": out["latency"], "sweep": out["sweep"],
                                 "chosen": schema.to_dict(chosen),
                                 "validation_scenarios": out["validation_scenarios"],
                                 "planned": ("validation stream" if a.stream else "validation split",
                                             out["planned_scenarios"])})
    if not a.dry_run:
        meta = checkpoint.read_meta(a.checkpoint)
        checkpoint.write_meta(a.checkpoint, {**meta, "guidance": schema.to_dict(chosen)})
    print(f"\nchosen: {f'area={chosen.area} (tau per map)' if chosen.area else f'tau={chosen.threshold}'}, p={chosen.prob}, K={chosen.num_samples}, "
          f"temperature={chosen.temperature}, heuristic boost={chosen.heuristic_boost}, ridge boost={chosen.ridge_boost}, "
          f"resume threshold={chosen.resume_threshold}, unguided expansions={chosen.unguided_expansions}, "
          f"keep best={chosen.keep_best}"
          + ("" if a.dry_run else f" -> stored in {a.checkpoint}/meta.json") + f"; wrote {a.results}")
    maps = {(k, i): m for (k, temp, i), m in out["maps"].items() if temp == chosen.temperature}
    plot.map_quality_figure(data, maps, chosen.num_samples, chosen.threshold, a.figure)
    print(f"wrote {a.figure}")


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
