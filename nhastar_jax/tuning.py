"""Choosing the guidance knobs on validation lots: map quality, a sweep over any
GuidanceConfig fields, and the rule that picks the setting to ship.

`guidance_sweep` plans every setting of a grid {GuidanceConfig field: values} on validation
scenarios (never the test split), each neural run paired with a conventional run of the same
lot; `choose_guidance` applies the rule. `scripts/tune_guidance.py --sweep KEY=v1,v2 ...`
drives it and stores the chosen knobs with the checkpoint.
"""
from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from nhastar_jax import dataset, problem, schema
from nhastar_jax.config import Experiment, GuidanceConfig
from nhastar_jax.evaluate import fastest_as_cheap, neural_run, paired, run, with_weight, extra_weights
from nhastar_jax.guidance import Guide

RULES = ("nodes", "matched")
MAX_FALLBACK = 0.05       #: the bound on the share of guided searches that fall back


def choose_guidance(sweep: list[dict], rule: str = "nodes") -> dict:
    """The (K, tau) to ship from a validation sweep.

    Both rules keep the settings that keep the baseline's success and a median path-cost ratio
    <= 1.05, and of those the ones whose fallback rate is at most MAX_FALLBACK where any is
    (the issue's bounds: a fallback is a guided search that failed and was run again).
    "nodes" (the paper's measure): Algorithm 2 saves nodes and the decoder costs the same
    whatever tau, so those within 0.02 of the fewest median open-list nodes, and of those
    the fastest (inference included); minimising time against the configured planner alone
    would pick a tau that prunes nothing. "matched": the fastest against the conventional
    planner allowed the setting's mean path cost (`matched_time_ratio`, from a sweep with
    baseline weights): speed bought with path cost, which a heuristic weight buys too, does
    not count, and a tau that prunes nothing is no faster than the conventional planner.
    """
    if not sweep:
        raise ValueError("empty sweep")
    if rule not in RULES:
        raise ValueError(f"unknown rule {rule!r}; known: {', '.join(RULES)}")
    ok = [s for s in sweep if s["success_rate"] >= s["baseline_success_rate"] and s["median_cost_ratio"] <= 1.05]
    pool = [s for s in ok if s.get("fallback_rate", 0.0) <= MAX_FALLBACK] or ok or sweep
    if rule == "matched":
        if any(s.get("matched_time_ratio") is None for s in pool):
            raise ValueError("the matched rule needs a sweep with baseline weights (matched_time_ratio)")
        return min(pool, key=lambda s: s["matched_time_ratio"])
    best_ol = min(s["median_open_list_ratio"] for s in pool)
    return min((s for s in pool if s["median_open_list_ratio"] <= best_ol + 0.02),
               key=lambda s: s["median_time_ratio"])


def split_map_quality(guide: Guide, data: dict, idx, thresholds, progress: bool = False,
                      desc: str = "maps") -> tuple[dict, dict]:
    """Mean map quality over dataset scenarios `idx`: per threshold, the recall of the
    conventional planner's path (the dataset's trajectory 0) and the free-space fraction
    above it. Returns (quality, {index: map})."""
    from tqdm.auto import tqdm

    from nhastar_jax.guidance import map_quality
    res = dataset.experiment_of(data).lot.resolution_m
    acc = {t: {"recall": [], "free_above": []} for t in thresholds}
    maps = {}
    for i in tqdm(idx, desc=desc, disable=not progress):
        dmap, _ = guide.distribution_map(dataset.scenario_at(data, int(i)), seed=int(i))
        maps[int(i)] = dmap
        q = map_quality(dmap, dataset.scenario_paths(data, int(i))[0], data["condition"][i],
                        thresholds, res)
        for t in thresholds:
            for m in ("recall", "free_above"):
                acc[t][m].append(q[t][m])
    return {float(t): {m: float(np.mean(v)) for m, v in acc[t].items()} for t in thresholds}, maps


def area_bounded_recall(quality: dict, max_free_above: float = 0.15) -> dict:
    """The threshold of highest recall whose free-space fraction above it is at most
    `max_free_above` (the issue's map-quality target: recall >= 0.9 there)."""
    ok = [(q["recall"], -t, t) for t, q in quality.items() if q["free_above"] <= max_free_above]
    if not ok:
        return {"tau": math.nan, "recall": math.nan, "free_above": math.nan}
    _, _, t = max(ok)
    return {"tau": t, **quality[t]}


THRESHOLDS = (0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5)


def matched_time(rows: list[dict], ladder: list[dict], w0: float) -> dict:
    """A sweep setting against the conventional planner allowed its path cost. `rows`: the
    setting's {"hybrid", "neural"} runs per lot (paired in time); `ladder`: per lot the
    conventional runs {weight: run} made together (`w0` the configured weight). The baseline
    is `fastest_as_cheap` over the ladder (median time and mean cost ratios to `w0`); the
    setting's time ratio against it is the median over lots of (neural / hybrid) x (w0 / w),
    each factor measured in one go."""
    ok = [i for i, r in enumerate(rows) if r["neural"]["success"] and r["hybrid"]["success"]
          and all(x["success"] for x in ladder[i].values())]
    if not ok:
        return {"matched_weight": None, "matched_time_ratio": math.nan}
    mean_cost = float(np.mean([rows[i]["neural"]["cost"] / rows[i]["hybrid"]["cost"] for i in ok]))

    def vs(w, k):
        return [ladder[i][w][k] / ladder[i][w0][k] for i in ok]
    w = fastest_as_cheap(w0, [(w, np.median(vs(w, "time_s")), np.mean(vs(w, "cost")))
                              for w in ladder[ok[0]] if w != w0], mean_cost)
    ratio = np.median([rows[i]["neural"]["time_s"] / rows[i]["hybrid"]["time_s"]
                       * ladder[i][w0]["time_s"] / ladder[i][w]["time_s"] for i in ok])
    return {"matched_weight": float(w), "matched_time_ratio": float(ratio)}


#: The grid a sweep covers where the caller names no values for these fields.
DEFAULT_GRID = {"num_samples": (1, 2, 4), "temperature": (1.0, 0.5, 0.0), "threshold": THRESHOLDS}


def settings(grid: dict, base: GuidanceConfig) -> list[GuidanceConfig]:
    """Every GuidanceConfig of the grid's product over `base` (unnamed fields keep the base's),
    without the ones that cannot differ: at temperature 0 all samples are the prior's mode (the
    least K only), and with `area` > 0 tau comes from the map (`threshold` is the base's)."""
    names = list(grid)
    bad = [k for k in names if k not in {f.name for f in dataclasses.fields(GuidanceConfig)}]
    if bad:
        raise ValueError(f"unknown guidance fields {bad}")
    out = []
    least_k = min(grid.get("num_samples", (base.num_samples,)))
    for values in itertools.product(*(grid[k] for k in names)):
        cfg = dataclasses.replace(base, **dict(zip(names, values)))
        if cfg.temperature == 0 and cfg.num_samples != least_k:
            continue
        if cfg.area > 0:
            cfg = dataclasses.replace(cfg, threshold=base.threshold)
        if cfg not in out:
            out.append(cfg)
    return out


def guidance_sweep(model, data: dict, exp: Experiment, grid: dict | None = None, n_plan: int = 60,
                   progress: bool = True, guidance_base: GuidanceConfig | None = None, plan_problems=None,
                   weights=(), rule: str = "nodes") -> dict:
    """Map quality, inference latency and a planner sweep over `grid` ({GuidanceConfig field:
    values}, `DEFAULT_GRID` for K, temperature and tau where it names none) on the validation
    split. `weights` also runs the conventional planner at those heuristic weights on every
    planned lot (once, before the sweep) and gives each row `matched_time_ratio`
    (`matched_time`), which `rule` "matched" minimises. `plan_problems`, if given, are planned
    instead of the first `n_plan` validation scenarios of `data` (e.g. `validation_stream` lots).

    Each neural run is paired with a conventional run of the same scenario made just before it
    (the machine's speed drifts). Returns the quality table, the latencies, the sweep rows (each
    with its setting's fields), the chosen GuidanceConfig (`choose_guidance`) and the maps.
    """
    from tqdm.auto import tqdm

    from nhastar_jax.benchmarking import median_of
    val = np.flatnonzero(data["split"] == 1)
    if len(val) == 0:
        raise ValueError("the dataset has no validation scenarios")
    cfg = exp.planner
    base = guidance_base or exp.guidance
    grid = {**DEFAULT_GRID, **(grid or {})}
    todo = settings(grid, base)
    thresholds = tuple(grid["threshold"])
    quality, maps, guides = {}, {}, {}
    for k, temp in dict.fromkeys((c.num_samples, c.temperature) for c in todo):
        guides[(k, temp)] = Guide(model, dataclasses.replace(base, num_samples=k, temperature=temp))
        quality[(k, temp)], m = split_map_quality(guides[(k, temp)], data, val, thresholds, progress,
                                                  f"maps K={k} T={temp}")
        maps.update({(k, temp, i): v for i, v in m.items()})
    sc0 = dataset.scenario_at(data, int(val[0]))
    pr0 = problem.prepare(sc0, cfg)
    latency = {k: {"median_ms": 1e3 * median_of(lambda: g.distribution_map(sc0, 0, problem=pr0), 20)}
               for (k, _), g in guides.items()}
    problems = plan_problems if plan_problems is not None else \
        [problem.prepare(dataset.scenario_at(data, i), cfg) for i in val[:n_plan]]
    w0, weights = cfg.search.heuristic_weight, extra_weights(weights, cfg)
    if rule == "matched" and not weights:
        raise ValueError("the matched rule needs baseline weights")
    ladder = [{w: run(pr, with_weight(cfg, w)) for w in (w0, *weights)}
              for pr in tqdm(problems if weights else [], desc="weight ladder", disable=not progress)]
    swept = [k for k, v in grid.items() if len(v) > 1 or k in ("num_samples", "temperature", "threshold")]
    sweep = []
    with tqdm(total=len(todo) * len(problems), desc="sweep", disable=not progress) as bar:
        for g_cfg in todo:
            guide = guides[(g_cfg.num_samples, g_cfg.temperature)].with_knobs(g_cfg)
            rows = []
            for pr in problems:
                rows.append({"hybrid": run(pr, cfg), "neural": neural_run(pr, cfg, guide, 0)})
                bar.update(1)
            pair = paired(rows, "neural")
            q = quality[(g_cfg.num_samples, g_cfg.temperature)].get(g_cfg.threshold) if g_cfg.area <= 0 else None
            sweep.append({**{k: getattr(g_cfg, k) for k in swept},
                          "success_rate": float(np.mean([r["neural"]["success"] for r in rows])),
                          "baseline_success_rate": float(np.mean([r["hybrid"]["success"] for r in rows])),
                          "median_open_list_ratio": pair["median_open_list_ratio"],
                          "median_time_ratio": pair["median_time_ratio"],
                          "median_cost_ratio": pair["median_cost_ratio"],
                          "mean_cost_ratio": pair["mean_cost_ratio"],
                          "fallback_rate": float(np.mean([r["neural"]["fallback"] for r in rows])),
                          **(q or {"recall": math.nan, "free_above": math.nan})})
            if ladder:
                sweep[-1].update(matched_time(rows, ladder, w0))
    best = choose_guidance(sweep, rule)
    chosen = dataclasses.replace(base, **{k: best[k] for k in swept})
    return {"quality": quality, "latency": latency, "sweep": sweep, "chosen": chosen, "maps": maps,
            "validation_scenarios": int(len(val)), "planned_scenarios": len(problems)}


def recall_at_area(quality: list[dict], area: float) -> float:
    """Recall of the conventional paths at a fixed fraction of free space above τ, linearly
    interpolated along τ (`quality`: a sweep's rows of one K and temperature, each with
    "recall" and "free_above"); NaN when `area` lies outside the rows' span."""
    pts = sorted((q["free_above"], q["recall"]) for q in quality)
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    if not pts or not xs[0] <= area <= xs[-1]:
        return math.nan
    return float(np.interp(area, xs, ys))


def check_sweep(sw, where: str, need_chosen: bool) -> dict:
    """A `tune_guidance.py` results file's contents, checked for what `learning_curve` reads;
    a missing or malformed field is a `schema.ConfigError` naming `where` and the field."""
    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    if not isinstance(sw, dict):
        raise schema.ConfigError(f"{where}: not a tune_guidance.py results file (a JSON object)")
    if not isinstance(sw.get("checkpoint"), str):
        raise schema.ConfigError(f"{where}: field 'checkpoint' must name the model's checkpoint folder")
    for key, fields in (("sweep", ("threshold",)), ("quality", ("recall", "free_above"))):
        rows = sw.get(key)
        if not isinstance(rows, list) or not all(isinstance(r, dict) and all(number(r.get(f)) for f in fields)
                                                 for r in rows):
            raise schema.ConfigError(f"{where}: field '{key}' must be a list of rows with {' and '.join(fields)}")
    if need_chosen and not (isinstance(sw.get("chosen"), dict) and number(sw["chosen"].get("threshold"))):
        raise schema.ConfigError(f"{where}: field 'chosen' must hold the chosen threshold (or give --threshold)")
    return sw


def learning_curve(sweeps: list[dict], metas: list[dict], threshold: float | None = None,
                   area: float = 0.15) -> list[dict]:
    """One row per model trained on a dataset of another size, from its sweep (`guidance_sweep`
    output, all on the same validation lots) and its checkpoint's meta: the training-split
    size, the recall at `area` of free space (of the setting's K and temperature) and the
    planning figures of the (first) setting at `threshold`, or with None at the τ the tuning
    rule chose for that model (a model's probabilities are its own: a small dataset's model
    may never reach a τ a large one's passes), smallest dataset first."""
    rows = []
    for sw, meta in zip(sweeps, metas):
        tau = sw["chosen"]["threshold"] if threshold is None else threshold
        at = [s for s in sw["sweep"] if math.isclose(s["threshold"], tau)]
        if not at:
            raise schema.ConfigError(f"{sw.get('checkpoint')}: its sweep has no setting at threshold {tau}")
        s = at[0]
        # the map quality of the setting's K and temperature (a sweep holds a row per K, T and τ)
        same = [q for q in sw["quality"] if q.get("K", s.get("num_samples")) == s.get("num_samples")
                and q.get("temperature", s.get("temperature")) == s.get("temperature")]
        rows.append({"checkpoint": sw.get("checkpoint"), "train_scenarios": int(meta["dataset_counts"]["train"]),
                     "dataset": meta.get("dataset"), "recall_at_area": recall_at_area(same, area), "area": area,
                     "threshold": tau, "validation_scenarios": sw.get("validation_scenarios"),
                     **{k: s.get(k) for k in ("median_open_list_ratio", "median_time_ratio", "mean_cost_ratio",
                                              "fallback_rate", "matched_weight", "matched_time_ratio", "recall",
                                              "free_above")}})
    return sorted(rows, key=lambda r: r["train_scenarios"])
