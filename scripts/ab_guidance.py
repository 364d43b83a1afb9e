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

--checkpoint-b DIR gives variant B another model (with its own stored knobs, and --set on top
of them): two models compared on the same lots.

Knobs are GuidanceConfig fields with JSON values (a bare word is a string), e.g.
--set escape_first=true --set ridge_boost=2 --set inference=thread.

--planner-set SECTION.FIELD=VALUE changes the planner of variant B (a motion, search, costs or
escape field, e.g. --planner-set search.start_refined=false). Then the conventional planner runs
twice per lot, as configured (conventional A) and with B's planner (conventional B); it prints
conventional B against A, and B against both conventional planners. The tuning rule then
compares A and B against conventional A (the same reference); whether B's planner should be the
baseline is conventional B's line (the learned method is measured against the best
conventional planner).

Examples: python scripts/ab_guidance.py --level extreme --set escape_first=false --num 180
          python scripts/ab_guidance.py --level extreme --planner-set search.start_refined=false
"""
import dataclasses
import json
import math

from nhastar_jax import cli, evaluate, files, guidance, problem, report, schema
from nhastar_jax.config import GuidanceConfig, PlannerConfig


def knobs(pairs: list[str], base: GuidanceConfig) -> GuidanceConfig:
    """`base` with KEY=VALUE overrides (JSON values), checked as a config section is."""
    d = dataclasses.asdict(base)
    for kv in pairs:
        key, sep, text = kv.partition("=")
        if not sep:
            raise schema.ConfigError(f"--set {kv}: expected KEY=VALUE, e.g. escape_first=true")
        d[key] = json_or_word(text)
    return schema.build(GuidanceConfig, d, "--set")


def json_or_word(text: str):
    """A knob's value: JSON, or else a bare word as a string (inference=thread)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def planner_knobs(pairs: list[str], base: PlannerConfig) -> PlannerConfig:
    """`base` with SECTION.FIELD=VALUE overrides (JSON values), checked as the config file is."""
    d = schema.to_dict(base)
    for kv in pairs:
        key, sep, text = kv.partition("=")
        section, dot, field = key.partition(".")
        if not sep or not dot:
            raise schema.ConfigError(f"--planner-set {kv}: expected SECTION.FIELD=VALUE, "
                                     "e.g. search.start_refined=false")
        if section not in d:
            raise schema.ConfigError(f"--planner-set {kv}: unknown section '{section}'; known: {sorted(d)}")
        d[section][field] = json_or_word(text)
    return schema.build(PlannerConfig, d, "--planner-set")


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--checkpoint", help="model directory (default: the level's shipped model)")
    p.add_argument("--checkpoint-b", help="variant B's model, with its own stored knobs (default: A's model)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                   help="a GuidanceConfig knob of variant B (repeatable)")
    p.add_argument("--planner-set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   dest="planner_sets", help="a planner field of variant B, for the conventional "
                   "planner as well as the guided one (repeatable)")
    p.add_argument("--start", type=cli.nonneg_int, default=0, help="first validation-stream lot")
    p.add_argument("--num", type=cli.pos_int, default=60, help="validation-stream lots")
    p.add_argument("--json", help="write every lot's rows and the summary here")
    a = p.parse_args(argv)
    if not (a.sets or a.planner_sets or a.checkpoint_b):
        p.error("give variant B: --set KEY=VALUE, --planner-set SECTION.FIELD=VALUE or --checkpoint-b DIR")
    if a.json:
        files.check_output(a.json)
    knobs(a.sets, GuidanceConfig())            # bad knobs are refused before any work
    exp = cli.experiment_from_args(a)
    cfg = exp.planner
    cfg_b = planner_knobs(a.planner_sets, cfg)
    planner_b = changed_fields(cfg, cfg_b)         # {"search.start_refined": true, ...}
    planner_changed = bool(planner_b)
    guide_a = guidance.load_guide(a.checkpoint or guidance.checkpoint_for(exp.level.name), level=exp.level)
    base_b = guidance.load_guide(a.checkpoint_b, level=exp.level) if a.checkpoint_b else guide_a
    guide_b = guidance.Guide(base_b.model, knobs(a.sets, base_b.cfg), level=exp.level)
    stored = dataclasses.asdict(guide_a.cfg)
    changed = {k: v for k, v in dataclasses.asdict(guide_b.cfg).items() if stored[k] != v}
    print(f"A: the stored knobs; B: {'the model ' + a.checkpoint_b + ', ' if a.checkpoint_b else ''}"
          f"{changed or 'the same knobs'}"
          + (", planner " + ", ".join(f"{k}={json.dumps(v)}" for k, v in planner_b.items()) if planner_b else ""))
    from tqdm.auto import tqdm
    lots = evaluate.validation_stream(a.start + a.num, exp)[a.start:]
    rows = []
    for j, (i, sc) in enumerate(tqdm(lots, desc="lots")):
        pr = problem.prepare(sc, cfg)
        pr_b = problem.prepare(sc, cfg_b) if planner_changed else pr
        order = [("hybrid", None, pr, cfg), ("A", guide_a, pr, cfg), ("B", guide_b, pr_b, cfg_b)]
        if planner_changed:
            order.append(("hybrid_b", None, pr_b, cfg_b))
        row = {"i": int(i)}
        for name, g, q, c in order[j % len(order):] + order[:j % len(order)]:
            r = evaluate.run(q, c) if g is None else evaluate.neural_run(q, c, g, 0)
            row[name] = evaluate.strip(r)
        rows.append(row)
    summary = {k: summarise(rows, k) for k in ("A", "B")}
    if planner_changed:
        summary["B_own"] = summarise(rows, "B", "hybrid_b")
        summary["hybrid_b"] = summarise(rows, "hybrid_b")
    pick = evaluate.choose_guidance([dict(summary[k], name=k) for k in ("A", "B")])["name"]
    differ = [r for r in rows if not all(same(r["A"][f], r["B"][f]) for f in ("success", "open_list", "cost", "fallback"))]
    names = {"A": "A / conventional A", "B": "B / conventional A",
             "B_own": "B / conventional B", "hybrid_b": "conventional B / conventional A"}
    print(report.table([dict(variant=names[k] if planner_changed else k, **summary[k]) for k in summary],
                       ["variant", "success_rate", "median_time_ratio", "median_open_list_ratio",
                        "median_cost_ratio", "mean_cost_ratio", "fallback_rate", "sum_time_s"]))
    print(f"conventional: success {summary['A']['baseline_success_rate']:.3f}, "
          f"summed time {sum(r['hybrid']['time_s'] for r in rows):.1f} s; "
          f"A and B differ on {len(differ)} of {len(rows)} lots; the tuning rule takes {pick}")
    if a.json:
        files.write_json(a.json, {"level": exp.level.name, "knobs_b": changed, "checkpoint_b": a.checkpoint_b,
                                  "planner_b": planner_b, "start": a.start,
                                  "summary": summary, "pick": pick, "rows": rows})
    return 0


def same(a, b) -> bool:
    """Equal, counting two NaNs (a failed plan's cost) as equal."""
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def changed_fields(a, b) -> dict:
    """The fields where config `b` differs from `a`, by dotted name, with b's values."""
    db = schema.to_dict(b)
    out = {}
    for name in schema.diff(schema.to_dict(a), db):
        v = db
        for part in name.split("."):
            v = v[part]
        out[name] = v
    return out


def summarise(rows: list[dict], k: str, base: str = "hybrid") -> dict:
    """Variant k's success, fallback and summed time, and its paired medians against the
    conventional planner `base` (the fields `evaluate.choose_guidance` reads among them)."""
    return {"success_rate": sum(r[k]["success"] for r in rows) / len(rows),
            "baseline_success_rate": sum(r[base]["success"] for r in rows) / len(rows),
            "all_valid": all(r[k]["valid"] for r in rows if r[k]["success"]),
            "fallback_rate": sum(bool(r[k]["fallback"]) for r in rows) / len(rows),
            "sum_time_s": sum(r[k]["time_s"] for r in rows),
            **evaluate.paired([{"hybrid": r[base], k: r[k]} for r in rows], k)}


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
