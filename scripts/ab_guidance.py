#!/usr/bin/env python
"""Paired A/B of guidance knobs on validation-stream lots (never held-out ones).

Per lot it runs the conventional planner, the checkpoint's guide as stored (A) and the same
guide with the knobs given by --set KEY=VALUE (B), in an order that rotates from lot to lot,
on the search's core; every path goes through the independent checker. It prints, for A and
B, the paired medians against the conventional planner (time including inference, open-list
nodes, path cost), success, fallback rate and summed time, the lots where A and B differ, and
which of the two the tuning rule takes (success kept, median cost ratio <= 1.05, fewest
open-list nodes within 0.02, then the fastest: `evaluate.choose_guidance`). It changes no
checkpoint: store a choice in its meta.json yourself.

Knobs are GuidanceConfig fields with JSON values (a bare word is a string), e.g.
--set escape_first=true --set ridge_boost=2 --set inference=thread.

Example: python scripts/ab_guidance.py --level extreme --set escape_first=false --num 180
"""
import dataclasses
import json
import math

from nhastar_jax import cli, evaluate, files, guidance, problem, report, schema
from nhastar_jax.config import GuidanceConfig


def knobs(pairs: list[str], base: GuidanceConfig) -> GuidanceConfig:
    """`base` with KEY=VALUE overrides (JSON values), checked as a config section is."""
    d = dataclasses.asdict(base)
    for kv in pairs:
        key, sep, text = kv.partition("=")
        if not sep:
            raise schema.ConfigError(f"--set {kv}: expected KEY=VALUE, e.g. escape_first=true")
        try:
            d[key] = json.loads(text)
        except json.JSONDecodeError:
            d[key] = text              # a bare word: a string knob's value (inference=thread)
    return schema.build(GuidanceConfig, d, "--set")


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--checkpoint", help="model directory (default: the level's shipped model)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                   help="a GuidanceConfig knob of variant B (repeatable)")
    p.add_argument("--start", type=cli.nonneg_int, default=0, help="first validation-stream lot")
    p.add_argument("--num", type=cli.pos_int, default=60, help="validation-stream lots")
    p.add_argument("--json", help="write every lot's rows and the summary here")
    a = p.parse_args(argv)
    if not a.sets:
        p.error("give at least one --set KEY=VALUE (variant B)")
    if a.json:
        files.check_output(a.json)
    knobs(a.sets, GuidanceConfig())            # bad knobs are refused before any work
    exp = cli.experiment_from_args(a)
    guide_a = guidance.load_guide(a.checkpoint or guidance.checkpoint_for(exp.level.name), level=exp.level)
    guide_b = guidance.Guide(guide_a.model, knobs(a.sets, guide_a.cfg), level=exp.level)
    stored = dataclasses.asdict(guide_a.cfg)
    changed = {k: v for k, v in dataclasses.asdict(guide_b.cfg).items() if stored[k] != v}
    print(f"A: the stored knobs; B: {changed or 'the same (nothing changed)'}")
    from tqdm.auto import tqdm
    cfg = exp.planner
    lots = evaluate.validation_stream(a.start + a.num, exp)[a.start:]
    rows = []
    for j, (i, sc) in enumerate(tqdm(lots, desc="lots")):
        pr = problem.prepare(sc, cfg)
        order = [("hybrid", None), ("A", guide_a), ("B", guide_b)]
        row = {"i": int(i)}
        for name, g in order[j % 3:] + order[:j % 3]:
            r = evaluate.run(pr, cfg) if g is None else evaluate.neural_run(pr, cfg, g, 0)
            row[name] = evaluate.strip(r)
        rows.append(row)
    summary = {k: summarise(rows, k) for k in ("A", "B")}
    pick = evaluate.choose_guidance([dict(summary[k], name=k) for k in ("A", "B")])["name"]
    differ = [r for r in rows if not all(same(r["A"][f], r["B"][f]) for f in ("success", "open_list", "cost", "fallback"))]
    print(report.table([dict(variant=k, **summary[k]) for k in ("A", "B")],
                       ["variant", "success_rate", "median_time_ratio", "median_open_list_ratio",
                        "median_cost_ratio", "fallback_rate", "sum_time_s"]))
    print(f"conventional: success {summary['A']['baseline_success_rate']:.3f}, "
          f"summed time {sum(r['hybrid']['time_s'] for r in rows):.1f} s; "
          f"A and B differ on {len(differ)} of {len(rows)} lots; the tuning rule takes {pick}")
    if a.json:
        files.write_json(a.json, {"level": exp.level.name, "knobs_b": changed, "start": a.start,
                                  "summary": summary, "pick": pick, "rows": rows})
    return 0


def same(a, b) -> bool:
    """Equal, counting two NaNs (a failed plan's cost) as equal."""
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def summarise(rows: list[dict], k: str) -> dict:
    """Variant k's success, fallback and summed time, and its paired medians against the
    conventional planner (the fields `evaluate.choose_guidance` reads among them)."""
    return {"success_rate": sum(r[k]["success"] for r in rows) / len(rows),
            "baseline_success_rate": sum(r["hybrid"]["success"] for r in rows) / len(rows),
            "all_valid": all(r[k]["valid"] for r in rows if r[k]["success"]),
            "fallback_rate": sum(bool(r[k]["fallback"]) for r in rows) / len(rows),
            "sum_time_s": sum(r[k]["time_s"] for r in rows),
            **evaluate.paired([{"hybrid": r["hybrid"], k: r[k]} for r in rows], k)}


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
