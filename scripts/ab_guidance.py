#!/usr/bin/env python
"""Paired comparison of guidance variants on validation-stream lots (never held-out ones).

Per lot it runs the conventional planner, the level's shipped guide with its stored knobs
("stored") and every --variant, in an order that rotates from lot to lot, on the search's
core; every path goes through the independent checker. It prints each variant's paired
medians against the conventional planner of its own planner config (time including inference,
open-list nodes, path cost), success, fallback rate and summed time, and which one the tuning
rule takes (`tuning.choose_guidance`). With --baseline-weights the conventional planner also
runs at those heuristic weights on every lot, and each variant is measured against the fastest
of them whose mean path cost is no higher (the cost-matched ratio; --rule matched picks by it).
It changes no checkpoint.

A variant is 'NAME: key=value ...' with GuidanceConfig fields, planner fields
(section.field=value: the variant's conventional twin runs with them too) or checkpoint=DIR.

Examples: python scripts/ab_guidance.py --level extreme --variant 'noesc: escape_first=false' --num 180
          python scripts/ab_guidance.py --level extreme --variant 'coarse: search.start_refined=false'
          python scripts/ab_guidance.py --level extreme --variant 'p1: prob=1' \
              --baseline-weights 2 3 4 6 8 --rule matched
"""
from nhastar_jax import cli, compare, evaluate, files, guidance, report, tuning


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--checkpoint", help="model directory (default: the level's shipped model)")
    p.add_argument("--variant", action="append", required=True, metavar="'NAME: key=value ...'",
                   help="a variant to compare (repeatable)")
    p.add_argument("--start", type=cli.nonneg_int, default=0, help="first validation-stream lot")
    p.add_argument("--num", type=cli.pos_int, default=60, help="validation-stream lots")
    p.add_argument("--baseline-weights", type=float, nargs="+", default=(), metavar="W",
                   help="also run the conventional planner at these heuristic weights; each variant "
                        "then gets matched_time_ratio, its time against the fastest of them whose mean "
                        "path cost is no higher than its own")
    p.add_argument("--rule", choices=tuning.RULES, default="nodes",
                   help="the tuning rule (matched needs --baseline-weights; see tune_guidance.py)")
    p.add_argument("--json", help="write every lot's rows and the summary here")
    a = p.parse_args(argv)
    if a.json:
        files.check_output(a.json)
    variants = [compare.parse_variant(s) for s in a.variant]       # refused before any work
    if a.rule == "matched" and not a.baseline_weights:
        p.error("--rule matched needs --baseline-weights")
    exp = cli.experiment_from_args(a)
    guide = guidance.load_guide(a.checkpoint or guidance.checkpoint_for(exp.level.name), level=exp.level)
    lots = evaluate.validation_stream(a.start + a.num, exp)[a.start:]
    w0 = exp.planner.search.heuristic_weight
    try:
        weights = evaluate.extra_weights(a.baseline_weights, exp.planner)
    except ValueError as e:
        p.error(str(e))
    rows = compare.compare(lots, exp, guide, variants, weights=weights)
    names = ["stored"] + [v.name for v in variants]
    own = {v.name: (f"hybrid_{v.name}" if f"hybrid_{v.name}" in rows[0] else "hybrid") for v in variants}
    summary = {n: compare.summary(rows, n, own.get(n, "hybrid"), weights, w0) for n in names}
    pick = tuning.choose_guidance([dict(summary[n], name=n) for n in names], a.rule)["name"]
    print(report.table([dict(variant=n, differs_from_stored=compare.differ(rows, "stored", n), **summary[n])
                        for n in names],
                       ["variant", "success_rate", "median_time_ratio", "median_open_list_ratio",
                        "median_cost_ratio", "mean_cost_ratio", "fallback_rate", "sum_time_s",
                        "differs_from_stored"] + (["matched_weight", "matched_time_ratio"] if weights else [])))
    print(f"the tuning rule takes {pick}")
    if a.json:
        files.write_json(a.json, {"level": exp.level.name, "variants": [v.__dict__ for v in variants],
                                  "baseline_weights": list(weights), "rule": a.rule,
                                  "start": a.start, "summary": summary, "pick": pick, "rows": rows})
    return 0


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
