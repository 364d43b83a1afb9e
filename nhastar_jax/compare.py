"""Paired comparisons of guidance variants on validation-stream lots (never held-out ones).

A variant is the shipped guide with some changes: GuidanceConfig knobs (`threshold=0.5`),
planner fields (`search.start_refined=false`, for its conventional twin too) or another model
(`checkpoint=DIR`, with its own stored knobs). `compare` runs the conventional planner(s) and
every variant on each lot, in an order that rotates from lot to lot, and `summary` gives each
variant's paired medians against the conventional planner with its own planner config.
"""
from __future__ import annotations

import dataclasses
import json
import math

from nhastar_jax import evaluate, guidance, problem, schema
from nhastar_jax.config import GuidanceConfig, PlannerConfig
from nhastar_jax.tuning import matched_time


@dataclasses.dataclass(frozen=True)
class Variant:
    name: str
    knobs: dict                    # GuidanceConfig field -> value
    planner: dict                  # "section.field" -> value
    checkpoint: str | None = None


def value_of(text: str):
    """An override's value: JSON, or else a bare word as a string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_variant(spec: str) -> Variant:
    """'NAME: key=value key=value ...' -> Variant (keys: GuidanceConfig fields, planner
    'section.field's, or 'checkpoint'); checked before any work.

    Raises:
      ConfigError: a malformed spec, an unknown field or a bad value.
    """
    name, sep, rest = spec.partition(":")
    if not sep or not name.strip() or not rest.split():
        raise schema.ConfigError(f"--variant {spec!r}: expected 'NAME: key=value ...', e.g. 'b: ridge_boost=2'")
    knobs, planner, ckpt = {}, {}, None
    for kv in rest.split():
        key, eq, text = kv.partition("=")
        if not eq:
            raise schema.ConfigError(f"--variant {name}: {kv!r} is not key=value")
        if key == "checkpoint":
            ckpt = text
        elif "." in key:
            planner[key] = value_of(text)
        else:
            knobs[key] = value_of(text)
    v = Variant(name.strip(), knobs, planner, ckpt)
    with_knobs(GuidanceConfig(), v)
    planner_of(PlannerConfig(), v)
    if ckpt is not None:
        from nhastar_jax import checkpoint
        checkpoint.read_meta(ckpt)
    return v


def with_knobs(base: GuidanceConfig, v: Variant) -> GuidanceConfig:
    return schema.build(GuidanceConfig, {**dataclasses.asdict(base), **v.knobs}, f"--variant {v.name}")


def planner_of(base: PlannerConfig, v: Variant) -> PlannerConfig:
    d = schema.to_dict(base)
    for key, value in v.planner.items():
        section, _, field = key.partition(".")
        if section not in d:
            raise schema.ConfigError(f"--variant {v.name}: unknown planner section '{section}'; known: {sorted(d)}")
        d[section][field] = value
    return schema.build(PlannerConfig, d, f"--variant {v.name}")


def compare(lots, exp, guide: guidance.Guide, variants: list[Variant], progress: bool = True,
            weights=()) -> list[dict]:
    """Per lot: the conventional planner per distinct planner config ('hybrid', 'hybrid_NAME'),
    the stored guide ('stored') and each variant, in an order rotating from lot to lot; then the
    conventional planner at each heuristic weight of `weights` ('hybrid_w3', for `summary`'s
    cost-matched ratio)."""
    from tqdm.auto import tqdm
    cfg = exp.planner
    runs = [("hybrid", None, cfg), ("stored", guide, cfg)]
    for v in variants:
        g = guidance.load_guide(v.checkpoint, level=exp.level) if v.checkpoint else guide
        c = planner_of(cfg, v)
        runs.append((v.name, guidance.Guide(g.model, with_knobs(g.cfg, v), level=exp.level), c))
        if c != cfg:
            runs.append((f"hybrid_{v.name}", None, c))
    rows = []
    for j, (i, sc) in enumerate(tqdm(lots, desc="lots", disable=not progress)):
        preps = {}
        row = {"i": int(i)}
        for name, g, c in runs[j % len(runs):] + runs[:j % len(runs)]:
            if c not in preps:
                preps[c] = problem.prepare(sc, c)
            pr = preps[c]
            row[name] = evaluate.strip(evaluate.run(pr, c) if g is None else evaluate.neural_run(pr, c, g, 0))
        for w in weights:
            row[evaluate.weighted_key(w)] = evaluate.strip(evaluate.run(preps[cfg], evaluate.with_weight(cfg, w)))
        rows.append(row)
    return rows


def summary(rows: list[dict], k: str, base: str = "hybrid", weights=(), w0: float = 1.5) -> dict:
    """Variant k's success, fallback and summed time, and its paired medians against the
    conventional planner `base` (the fields `tuning.choose_guidance` reads among them); with
    the rows' conventional runs at `weights` (`compare(weights=)`, `w0` the configured weight)
    also its time against the fastest of them whose mean path cost is no higher than k's
    (`tuning.matched_time`: matched_weight, matched_time_ratio). The weights run the configured
    planner, so the matched ratio is always against it, also for a variant with planner fields
    (whose twin `base` the other ratios are against)."""
    matched = {} if not weights else matched_time(
        [{"hybrid": r["hybrid"], "neural": r[k]} for r in rows],
        [{w0: r["hybrid"], **{w: r[evaluate.weighted_key(w)] for w in weights}} for r in rows], w0)
    return {**matched, "success_rate": sum(r[k]["success"] for r in rows) / len(rows),
            "baseline_success_rate": sum(r[base]["success"] for r in rows) / len(rows),
            "all_valid": all(r[k]["valid"] for r in rows if r[k]["success"]),
            "fallback_rate": sum(bool(r[k]["fallback"]) for r in rows) / len(rows),
            "sum_time_s": sum(r[k]["time_s"] for r in rows),
            **evaluate.paired([{"hybrid": r[base], k: r[k]} for r in rows], k)}


def differ(rows: list[dict], a: str, b: str) -> int:
    """Lots where two variants' searches differ (success, open-list nodes, cost or fallback)."""
    def same(x, y):
        return x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))
    return sum(not all(same(r[a][f], r[b][f]) for f in ("success", "open_list", "cost", "fallback")) for r in rows)
