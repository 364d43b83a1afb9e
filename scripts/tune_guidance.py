#!/usr/bin/env python
"""Choose the guidance knobs on validation lots (never the test scenarios) and report map quality.

For every validation scenario of the dataset it decodes the distribution map and measures, per
threshold, the recall of the conventional planner's path poses and the fraction of free space
above it, and the inference latency for each K; then it runs conventional and neural Hybrid A*
on validation lots for every setting of the grid and picks one (`tuning.choose_guidance`):
success kept, median path-cost ratio <= 1.05, fallback rate <= 5 % where any setting manages
it, then the fewest median open-list nodes (within 0.02), then the fastest (--rule nodes); or,
with --baseline-weights, the fastest against the fastest conventional weight whose mean path
cost is no higher (--rule matched).

The grid is --sweep KEY=v1,v2,... over GuidanceConfig fields (repeatable); K (num_samples),
the temperature and tau (threshold) default to 1,2,4 / 1,0.5,0 / the usual thresholds, every
other field to the base config's value. With --level or --config the planner and the knobs not
swept are that experiment's, else the checkpoint's training experiment's. The chosen knobs are
stored with the checkpoint (its meta.json); the sweep goes to docs/results/guidance_sweep_NAME.json
and the figure to docs/figures/map_quality_NAME.png.

Example: python scripts/tune_guidance.py --level complex --data data/complex.npz \\
             --sweep num_samples=1,2 --sweep threshold=0.3,0.4 --sweep heuristic_boost=0,4 --stream
"""
import dataclasses
import os

from nhastar_jax import checkpoint, cli, dataset, evaluate, files, guidance, plot, problem, report, schema, tuning
from nhastar_jax.config import REPO, GuidanceConfig


def parse_sweep(items: list[str]) -> dict:
    """['KEY=v1,v2', ...] -> {KEY: (v1, v2)}, each value checked as the config file's would be."""
    grid = {}
    fields = {f.name for f in dataclasses.fields(GuidanceConfig)}
    for item in items:
        key, eq, text = item.partition("=")
        if not eq or not text:
            raise schema.ConfigError(f"--sweep {item!r}: expected KEY=v1,v2,..., e.g. threshold=0.3,0.4")
        if key not in fields:
            raise schema.ConfigError(f"--sweep {item!r}: unknown guidance field '{key}'; known: {sorted(fields)}")
        values = []
        for word in text.split(","):
            v = {"on": True, "off": False, "true": True, "false": False}.get(word.lower(), word)
            if isinstance(v, str):
                try:
                    v = int(v) if isinstance(getattr(GuidanceConfig(), key), int) else float(v)
                except ValueError:
                    raise schema.ConfigError(f"--sweep {key}: {word!r} is not a value of it") from None
            values.append(schema.build(GuidanceConfig, {key: v}, f"--sweep {key}").__dict__[key])
        grid[key] = tuple(values)
    return grid


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--data", default="data/train.npz")
    p.add_argument("--checkpoint", default=guidance.DEFAULT_CHECKPOINT)
    p.add_argument("--sweep", action="append", default=[], metavar="KEY=v1,v2,...",
                   help="a GuidanceConfig field and the values swept (repeatable)")
    p.add_argument("--plan-scenarios", type=cli.pos_int, default=60, help="validation lots planned per setting")
    p.add_argument("--stream", action="store_true",
                   help="plan --plan-scenarios validation-stream lots (evaluate.validation_stream: the "
                        "validation indices' first draws, hard ones included) instead of the dataset's "
                        "validation scenarios")
    p.add_argument("--results", help="sweep JSON (default: docs/results/guidance_sweep_NAME.json)")
    p.add_argument("--figure", help="map figure (default: docs/figures/map_quality_NAME.png)")
    p.add_argument("--baseline-weights", type=cli.pos_float, nargs="+", default=[], metavar="W",
                   help="also run the conventional planner at these heuristic weights; each setting then "
                        "gets matched_time_ratio, its time against the fastest of them whose mean path "
                        "cost is no higher than its own")
    p.add_argument("--rule", choices=tuning.RULES, default="nodes",
                   help="nodes: fewest open-list nodes (within 0.02), then fastest; matched: fastest "
                        "against the cost-matched conventional planner (needs --baseline-weights)")
    p.add_argument("--dry-run", action="store_true", help="report only; leave the checkpoint's knobs alone")
    a = p.parse_args(argv)
    if a.rule == "matched" and not a.baseline_weights:
        p.error("--rule matched needs --baseline-weights")
    grid = parse_sweep(a.sweep)
    name = os.path.basename(os.path.abspath(a.checkpoint))
    a.results = a.results or os.path.join(REPO, "docs", "results", f"guidance_sweep_{name}.json")
    a.figure = a.figure or os.path.join(REPO, "docs", "figures", f"map_quality_{name}.png")
    files.check_output(a.results, "--results")
    files.check_output(a.figure, "--figure", files.FIGURE_FORMATS)
    exp = cli.experiment_from_args(a) if (a.config or a.level) else None
    data = dataset.load(a.data)
    model = checkpoint.load_model(a.checkpoint)
    base = exp.guidance if exp is not None else None
    exp = exp or model.experiment
    lots = ([problem.prepare(sc, exp.planner) for _, sc in evaluate.validation_stream(a.plan_scenarios, exp)]
            if a.stream else None)
    out = tuning.guidance_sweep(model, data, exp, grid, n_plan=a.plan_scenarios, guidance_base=base,
                                plan_problems=lots, weights=a.baseline_weights, rule=a.rule)
    rows = [{"K": k, "temperature": temp, "tau": t, **q} for (k, temp), qs in out["quality"].items()
            for t, q in qs.items()]
    print("Map quality on the validation split (mean over scenarios; recall of the conventional "
          "planner's path poses, free space above tau):")
    print(report.table(rows, ["K", "temperature", "tau", "recall", "free_above"]))
    print("\nInference latency after compilation (condition image + K decodes + transfer), median of 20:")
    print(report.table([{"K": k, **v} for k, v in out["latency"].items()], ["K", "median_ms"]))
    print(f"\nPlanner sweep on {out['planned_scenarios']} validation{'-stream lots' if a.stream else ' scenarios'}:")
    print(report.table(out["sweep"], list(out["sweep"][0])))
    chosen = out["chosen"]
    files.write_json(a.results, {"checkpoint": os.path.abspath(a.checkpoint), "grid": grid, "quality": rows,
                                 "latency": out["latency"], "sweep": out["sweep"], "chosen": schema.to_dict(chosen),
                                 "validation_scenarios": out["validation_scenarios"],
                                 "planned": ("validation stream" if a.stream else "validation split",
                                             out["planned_scenarios"])})
    if not a.dry_run:
        checkpoint.store_guidance(a.checkpoint, schema.to_dict(chosen))
    print(f"\nchosen: {schema.to_dict(chosen)}" + ("" if a.dry_run else f" -> stored in {a.checkpoint}/meta.json")
          + f"; wrote {a.results}")
    maps = {(k, i): m for (k, temp, i), m in out["maps"].items() if temp == chosen.temperature}
    plot.map_quality_figure(data, maps, chosen.num_samples, chosen.threshold, a.figure)
    print(f"wrote {a.figure}")


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
