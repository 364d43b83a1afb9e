"""Evaluation: one planner run as a metrics row, the paper's Table I, and the held-out
comparison with ablations and the cost-matched conventional baseline (`tuning` chooses the
knobs on validation lots, `figures` draws the paper's figures, `benchmarking` runs groups).

Neural times always include inference (the condition image, the decoder and the transfer);
JIT compilation happens before any clock starts.
"""
from __future__ import annotations

import dataclasses
import math
import re

import numpy as np

from nhastar_jax import checker, dataset, levels, problem, search, world
from nhastar_jax.config import Experiment, PlannerConfig
from nhastar_jax.guidance import Guide, pose_recall, search_knobs
from nhastar_jax.search.pruning import Guidance, ready_map, threshold_for
from nhastar_jax.schema import ConfigError

#: Held-out scenarios use the entropy words [EVAL_STREAM, i, EVAL_TAG]; every dataset stream
#: ends in another tag word (dataset.SCENARIO_TAG / SPLIT_TAG), so no `make_dataset --seed`
#: run can ever produce a held-out scenario.
EVAL_STREAM = 424242
EVAL_TAG = 0x4556414C                 # "EVAL"
#: The hard subset: scenarios where conventional Hybrid A* expands at least this many nodes
#: (a property of the search, fixed before any run; never a measured time).
HARD_EXPANSIONS = 100


def run(pr: problem.Problem, cfg: PlannerConfig, guidance: Guidance | None = None,
        seed: int = 0) -> dict:
    """One planner run -> metrics row; the path is verified by the independent checker."""
    sc = pr.query                          # the path comes back in the scenario's own frame
    r = search.plan(pr, cfg, guidance=guidance, seed=seed)
    valid = bool(r.success and checker.check_path(sc, r.path).ok)
    return {"case": sc.name, "success": bool(r.success), "valid": valid, "reason": r.reason,
            "time_s": r.time_s, "search_time_s": r.search_time_s,
            "heuristic_time_s": r.heuristic_time_s, "inference_time_s": r.inference_time_s,
            "step_time_s": r.step_time_s, "shot_time_s": r.shot_time_s,
            "shortcut_time_s": r.shortcut_time_s, "search_cost": r.search_cost,
            "expanded": r.expanded_nodes, "open_list": r.open_list_nodes,
            "analytic_attempts": r.analytic_attempts, "escape_expansions": r.escape_expansions,
            "expansions_per_s": r.expanded_nodes / r.search_time_s if r.search_time_s > 0 else None,
            "length_m": r.path_length_m if r.success else math.nan,
            "cost": r.cost if r.success else math.nan, "gear_switches": r.gear_switches,
            "fallback": r.fallback, "map_time_s": pr.map_time_s, "result": r}


def strip(row: dict) -> dict:
    """A row without its heavy objects (the PlanResult, the decoded map): what is reported."""
    return {k: v for k, v in row.items() if k not in ("result", "dmap")}


def neural_run(pr: problem.Problem, cfg: PlannerConfig, guide: Guide, seed: int = 0, **kw) -> dict:
    """A guided run whose time includes the inference (or an unguided one where the model
    does not know the map, flagged `unsupported`); `kw` overrides threshold / prob."""
    if guide.supports(pr.scenario):
        search.prewarm(pr, cfg, guided=True)       # compile before the query's clock starts
    # the query: its inference is left for the search's first pruning expansion; the time is
    # the wall time from here to the path (search.plan)
    g = guide.guidance_for(pr.scenario, seed=seed, problem=pr, overlap=True, **kw)
    row = run(pr, cfg, g, seed)
    row["unsupported"] = g is None
    row["dmap"] = None if g is None else np.asarray(ready_map(g.dmap))
    return row


# ----------------------------------------------------------------------------- aggregates

def _median(v):
    v = [x for x in v if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return float(np.median(v)) if v else math.nan


def time_split(rows: list[dict]) -> dict:
    """Where a group's plan time went, per expanded node [us]: the jitted step calls, the
    analytic shots (and shots per expansion), the heuristic map, the inference, the shortcut
    pass (SearchConfig.shortcut_m), and the rest
    (the Python search loop, path reconstruction, escapes). Sums over the rows, so long plans
    weigh more; rows from before these timers existed count their time as the rest."""
    n = sum(r["expanded"] for r in rows)
    if not n:
        return {}
    total = sum(r["time_s"] for r in rows)
    part = {k: sum(r.get(f"{k}_time_s") or 0.0 for r in rows) for k in ("step", "shot", "heuristic", "inference", "shortcut")}
    per = lambda v: 1e6 * v / n          # noqa: E731
    return {"expanded": n, "total_us": per(total), **{f"{k}_us": per(v) for k, v in part.items()},
            "shots_per_expansion": sum(r["analytic_attempts"] for r in rows) / n,
            "rest_us": per(total - sum(part.values()))}


def aggregate(rows: list[dict]) -> dict:
    """Success, validity, time, node counts and path quality of a group of runs."""
    ok = [r for r in rows if r["success"]]
    st = sum(r["search_time_s"] for r in rows)
    t = [r["time_s"] for r in rows]
    return {"n": len(rows), "solved": len(ok),
            "success_rate": len(ok) / len(rows) if rows else math.nan,
            "all_valid": all(r["valid"] for r in ok),
            "median_time_s": _median(t), "median_time_solved_s": _median([r["time_s"] for r in ok]),
            "mean_time_s": float(np.mean(t)) if t else math.nan,
            "p90_time_s": float(np.percentile(t, 90)) if t else math.nan,
            "median_expanded": _median([r["expanded"] for r in rows]),
            "median_open_list": _median([r["open_list"] for r in rows]),
            "expansions_per_s_loop": sum(r["expanded"] for r in rows) / st if st > 0 else math.nan,
            "median_length_m": _median([r["length_m"] for r in ok]),
            "median_gear_switches": _median([r["gear_switches"] for r in ok]),
            "fallback_rate": float(np.mean([r["fallback"] for r in rows])) if rows else math.nan}


def paired(rows: list[dict], a: str, b: str = "hybrid") -> dict:
    """Per-scenario ratios a / b over the scenarios both solved, summarised by their medians."""
    both = [r for r in rows if r[a]["success"] and r[b]["success"]]

    def med(k):
        v = [r[a][k] / r[b][k] for r in both if r[b][k] > 0]
        return float(np.median(v)) if v else math.nan
    t, o = med("time_s"), med("open_list")
    cost = np.array([r[a]["cost"] / r[b]["cost"] for r in both if r[b]["cost"] > 0])
    return {"pairs": len(both), "median_time_ratio": t, "median_open_list_ratio": o,
            "median_expanded_ratio": med("expanded"), "median_cost_ratio": med("cost"),
            # the median hides a path-quality tail: a greedier search is costlier on some lots
            "mean_cost_ratio": float(cost.mean()) if cost.size else math.nan,
            "p90_cost_ratio": float(np.percentile(cost, 90)) if cost.size else math.nan,
            "median_time_reduction_pct": 100 * (1 - t), "median_open_list_reduction_pct": 100 * (1 - o)}


# ----------------------------------------------------------------------------- Table I

def table1(guide: Guide, cfg: PlannerConfig, runs: int = 5) -> dict:
    """The paper's Table I: mean time and open-list nodes over `runs` seeds, and reductions."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    out = {}
    for n in (1, 2, 3, 4):
        pr = problem.prepare(world.load_fixed_scenario(n), cfg)
        conv = [strip(run(pr, cfg, None, seed)) for seed in range(runs)]
        neur = [strip(neural_run(pr, cfg, guide, seed)) for seed in range(runs)]
        m = lambda rows, k: float(np.mean([r[k] for r in rows]))  # noqa: E731
        o = {"runs": runs, "hybrid_time_s": m(conv, "time_s"), "neural_time_s": m(neur, "time_s"),
             "neural_inference_s": m(neur, "inference_time_s"),
             "hybrid_open_list": m(conv, "open_list"), "neural_open_list": m(neur, "open_list"),
             "hybrid_expanded": m(conv, "expanded"), "neural_expanded": m(neur, "expanded"),
             "all_valid": all(r["valid"] for r in conv + neur)}
        o["time_reduction_pct"] = 100 * (1 - o["neural_time_s"] / o["hybrid_time_s"])
        o["node_reduction_pct"] = 100 * (1 - o["neural_open_list"] / o["hybrid_open_list"])
        out[n] = o
    return out


# ----------------------------------------------------------------------------- held-out study

def heldout_scenarios(n: int, exp: Experiment, random_heading_fraction: float = 0.5):
    """Held-out scenarios from a seed stream disjoint from every dataset run.

    A fraction gets a uniformly random start heading, outside the training distribution of
    the shipped paper-lot models (0 and 180 degrees only).
    """
    check = problem.make_pose_check(exp.planner)
    return [heldout_scenario(i, exp, check, random_heading_fraction) for i in range(n)]


def heldout_scenario(i: int, exp: Experiment, check=None, random_heading_fraction: float = 0.5):
    """Held-out scenario i (see `heldout_scenarios`)."""
    rng = np.random.default_rng([EVAL_STREAM, i, EVAL_TAG])
    heading = dataset.random_heading(rng, random_heading_fraction)
    if exp.level.name != "paper":
        heading = None                 # the hard levels draw any heading that fits the aisle
    return levels.sample(rng, exp, pose_ok=check or problem.make_pose_check(exp.planner),
                         start_heading=heading, name=f"eval-{i}")


def validation_stream(n: int, exp: Experiment, check=None,
                      random_heading_fraction: float = 0.5) -> list[tuple[int, "world.Scenario"]]:
    """The first `n` validation-stream lots of the experiment's level: the indices the dataset
    config assigns to validation (`dataset.split_of`), each drawn from its first seed stream
    ([seed, i, 0, SCENARIO_TAG]) whether or not the dataset kept that draw. Unlike the dataset's
    validation split, they include the lots its generation resampled (where the conventional
    planner failed): as hard as the held-out stream, and disjoint from it and from training.

    On the paper's lot, as in the held-out stream (`heldout_scenario`), a fraction of the lots
    gets a uniformly random start heading (drawn from a stream of its own,
    [seed, i, 0, SCENARIO_TAG, HEADING_TAG], so the goal slot and the parked cars are the same
    draw either way; `dataset.start_heading`): knobs are then chosen on the held-out stream's
    mix of headings. The hard levels draw any heading that fits the aisle already.

    Raises:
      ConfigError: the dataset config assigns no scenarios to validation.
    """
    d = exp.dataset
    if not d.val_fraction > 0:
        raise ConfigError(f"dataset: field 'val_fraction' is {d.val_fraction:g}: there is no validation stream to plan")
    check = check or problem.make_pose_check(exp.planner)
    out, i = [], 0
    while len(out) < n:
        if dataset.split_of(d.seed, i, d) == 1:
            rng = np.random.default_rng([d.seed, i, 0, dataset.SCENARIO_TAG])
            heading = dataset.start_heading(d.seed, i, 0, exp, random_heading_fraction)
            out.append((i, levels.sample(rng, exp, pose_ok=check, start_heading=heading, name=f"val-{i}")))
        i += 1
    return out


def oracle_map(pr: problem.Problem, exp: Experiment, seed: int = 0) -> np.ndarray:
    """The rasterised expert trajectories of this scenario (the dataset's recipe), as a map."""
    rng = np.random.default_rng([seed, 99, EVAL_TAG])
    paths = dataset.expert_paths(pr, exp.planner, rng, exp.dataset.trajectories, exp.dataset.cost_jitter)
    sc = pr.query
    return dataset.rasterise_paths(paths, sc.shape_hw, sc.origin, sc.resolution_m,
                                   exp.dataset.thickness_px).astype(np.float32)


ABLATIONS = ("oracle", "constant", "neural_p0.5", "neural_p1.0", "hybrid_weak", "neural_weak")
#: The conventional planner's heuristic weights the held-out study also runs (`heldout(weights=)`):
#: weighted A* buys speed with path cost, as the guide's pruning and boosts do, so the guided
#: planner is also compared with a conventional planner allowed the same cost (`cost_matched`).
BASELINE_WEIGHTS = (2.0, 3.0, 4.0, 6.0, 8.0)
_WEIGHTED = re.compile(r"^hybrid_w(\d[\d.]*)$")


def weighted_key(weight: float) -> str:
    """The row key of the conventional planner at heuristic weight `weight`: "hybrid_w3"."""
    return f"hybrid_w{weight:g}"


def with_weight(cfg: PlannerConfig, weight: float) -> PlannerConfig:
    """`cfg` with SearchConfig.heuristic_weight `weight` (weighted A*: f = g + w h)."""
    return dataclasses.replace(cfg, search=dataclasses.replace(cfg.search, heuristic_weight=float(weight)))


def extra_weights(weights, cfg: PlannerConfig) -> tuple:
    """The extra baseline weights of a held-out study: positive, other than the planner's own."""
    ws = tuple(dict.fromkeys(float(w) for w in (weights or ())))
    bad = [w for w in ws if not (math.isfinite(w) and w > 0)]
    if bad:
        raise ValueError(f"baseline weights must be finite and > 0, got {bad}")
    return tuple(w for w in ws if w != cfg.search.heuristic_weight)


def heldout(guide: Guide, exp: Experiment, n: int = 200, seed: int = 0, ablations=True,
            progress: bool = True, weights=()) -> dict:
    """Paired comparison on held-out scenarios, with the ablations (True: all of ABLATIONS;
    False: none; or a sequence of their names) and the conventional planner at each of the
    heuristic `weights` too (rows `weighted_key(w)`, run after the pair; see `summarise`).

    The oracle (the scenario's own expert paths as the map) and the constant map (pruning at
    random) carry no inference: they bound what a map can do, they are not planners one could run.
    """
    which = _ablations(ablations)
    from tqdm.auto import tqdm
    cfg = exp.planner
    weak = dataclasses.replace(cfg, search=dataclasses.replace(cfg.search, use_holonomic=False))
    weights = extra_weights(weights, cfg)
    tau, p = guide.cfg.threshold, guide.cfg.prob
    # the ablation maps get the model's fallback and boost, and a fixed tau (a per-map one
    # would be 0 on the constant map, which would then prune nothing)
    knobs = {**search_knobs(guide.cfg), "area": 0.0}
    rows = []
    for i, sc in enumerate(tqdm(heldout_scenarios(n, exp), desc="held-out", disable=not progress)):
        pr = problem.prepare(sc, cfg)
        conv = run(pr, cfg, None, seed)
        neur = neural_run(pr, cfg, guide, seed)
        row = {"i": i, "start_heading_deg": math.degrees(sc.start[2]),
               "hybrid": strip(conv), "neural": strip(neur)}
        # (of the search's own path, before any shortcut pass: the lattice path the map is for)
        cr = conv["result"]
        row["recall_of_hybrid_path"] = pose_recall(
            cr.path if cr.search_path is None else cr.search_path, neur["dmap"],
            threshold_for(neur["dmap"], tau, guide.cfg.area)) \
            if conv["success"] and neur["dmap"] is not None else math.nan
        if "oracle" in which:
            row["oracle"] = strip(run(pr, cfg, Guidance(oracle_map(pr, exp), 0.5, p, **knobs), seed))
        if "constant" in which:
            row["constant"] = strip(run(pr, cfg, Guidance(np.zeros(sc.shape_hw, np.float32), tau, p,
                                                          **knobs), seed))
        for q in (0.5, 1.0):
            if f"neural_p{q}" in which:
                row[f"neural_p{q}"] = strip(neural_run(pr, cfg, guide, seed, prob=q))
        if "hybrid_weak" in which:        # the weak pair goes together
            row["hybrid_weak"] = strip(run(pr, weak, None, seed))
            row["neural_weak"] = strip(neural_run(pr, weak, guide, seed))
        for w in weights:
            row[weighted_key(w)] = strip(run(pr, with_weight(cfg, w), None, seed))
        rows.append(row)
    return {"rows": rows, "summary": summarise(rows, which)}


def _ablations(ablations) -> tuple:
    if ablations is True:
        return ABLATIONS
    which = tuple(ablations or ())
    bad = [a for a in which if a not in ABLATIONS]
    if bad:
        raise ValueError(f"unknown ablations {bad}; known: {', '.join(ABLATIONS)}")
    if "neural_weak" in which and "hybrid_weak" not in which:
        which += ("hybrid_weak",)
    if "hybrid_weak" in which and "neural_weak" not in which:
        which += ("neural_weak",)
    return which


def conventional_study(exp: Experiment, n: int = 200, progress: bool = True) -> dict:
    """The conventional planner alone on the held-out scenarios of `exp`'s level: success,
    validity, expansions, time and why the failures failed (their reasons, counted)."""
    from collections import Counter

    from tqdm.auto import tqdm
    cfg = exp.planner
    rows = [strip(run(problem.prepare(sc, cfg), cfg)) for sc in
            tqdm(heldout_scenarios(n, exp), desc=f"held-out {exp.level.name}", disable=not progress)]
    kind = (lambda r: r["case"].rsplit("-", 1)[-1]) if exp.level.name != "paper" else (lambda r: "lot")
    kinds = {k: {"n": sum(kind(r) == k for r in rows), "solved": sum(kind(r) == k and r["success"] for r in rows)}
             for k in sorted({kind(r) for r in rows})}
    fails = Counter(r["reason"].split(": ")[-1] if r["reason"] else "" for r in rows if not r["success"])
    return {"level": exp.level.name, "aggregate": aggregate(rows), "failure_reasons": dict(fails),
            "max_failure_time_s": max([r["time_s"] for r in rows if not r["success"]], default=0.0),
            "rows": rows, "kinds": kinds}


def summarise(rows: list[dict], ablations=True) -> dict:
    """The held-out study's aggregates and paired medians; with conventional rows at other
    heuristic weights (`heldout(weights=)`) also `weighted_baselines` and `cost_matched`."""
    which = _ablations(ablations)
    weighted = sorted((k for k in (rows[0] if rows else {}) if _WEIGHTED.match(k)),
                      key=lambda k: float(_WEIGHTED.match(k).group(1)))
    keys = ["hybrid", "neural"] + [a for a in ABLATIONS if a in which] + weighted
    s = {"n": len(rows), "planners": {k: aggregate([r[k] for r in rows]) for k in keys},
         "paired_vs_hybrid": {k: paired(rows, k) for k in keys if k not in ("hybrid", "hybrid_weak")}}
    if weighted:
        s["weighted_baselines"] = {k: {"weight": float(_WEIGHTED.match(k).group(1)),
                                       "vs_hybrid": s["paired_vs_hybrid"][k]} for k in weighted}
        # the neural planner, and the oracle map (what any map could do here), each against
        # the conventional planner allowed its path cost
        s["cost_matched"] = {a: cost_matched(s, rows, a) for a in ("neural", "oracle") if a in keys}
    if "neural_weak" in which:
        s["paired_vs_hybrid"]["neural_weak"] = paired(rows, "neural_weak", "hybrid_weak")
    s["median_recall_of_hybrid_path"] = _median([r["recall_of_hybrid_path"] for r in rows])
    hard = [r for r in rows if r["hybrid"]["expanded"] >= HARD_EXPANSIONS]
    s["hard_subset"] = {"definition": f"conventional Hybrid A* expands >= {HARD_EXPANSIONS} nodes",
                        "n": len(hard), "paired": paired(hard, "neural")}
    ood = [r for r in rows if r["start_heading_deg"] not in (0.0, 180.0)]
    s["ood_heading"] = {"n": len(ood), "paired": paired(ood, "neural")}
    if any(r["hybrid"].get("search_cost") is not None for r in rows):
        s["neural_vs_unshortcut_hybrid"] = unshortcut_paired(rows, "neural")
    return s


def fastest_as_cheap(configured, weighted: list[tuple], mean_cost: float):
    """The conventional baseline allowed a planner's mean cost ratio `mean_cost`: `configured`
    (the planner as configured, always eligible: the issues' targets are against it) or, of the
    `weighted` (key, median time ratio, mean cost ratio) against it, the fastest whose mean cost
    ratio is no higher. The fastest is the hardest to beat, so the choice cannot flatter the
    guide. Returns the key."""
    eligible = [(configured, 1.0)] + [(k, t) for k, t, c in weighted if c <= mean_cost]
    return min(eligible, key=lambda kt: kt[1])[0]


def cost_matched(s: dict, rows: list[dict], a: str = "neural") -> dict:
    """The conventional baseline allowed planner `a`'s path cost (`fastest_as_cheap` over the
    weights run, median time and mean cost ratios against the configured planner), and `a`'s
    paired medians against it."""
    ref = s["paired_vs_hybrid"][a]["mean_cost_ratio"]
    wb = s.get("weighted_baselines", {})
    key = fastest_as_cheap("hybrid", [(k, b["vs_hybrid"]["median_time_ratio"], b["vs_hybrid"]["mean_cost_ratio"])
                                      for k, b in wb.items()], ref)
    b = wb.get(key)
    return {"planner": a, "baseline": key, "weight": None if b is None else b["weight"],
            "mean_cost_ratio": ref,
            "baseline_mean_cost_ratio": 1.0 if b is None else b["vs_hybrid"]["mean_cost_ratio"],
            "vs_baseline": paired(rows, a, key)}


def unshortcut_paired(rows: list[dict], a: str) -> dict:
    """With the shortcut pass on (SearchConfig.shortcut_m), `a` (pass included) against the
    conventional planner as it would have been without the pass: the same search, so its time
    less the pass's and its cost before it. The planner both could have been compared with."""
    both = [r for r in rows if r[a]["success"] and r["hybrid"]["success"]
            and r["hybrid"].get("search_cost") is not None]

    def med(f):
        v = [f(r[a], r["hybrid"]) for r in both]
        return float(np.median(v)) if v else math.nan
    return {"pairs": len(both),
            "median_time_ratio": med(lambda x, h: x["time_s"] / (h["time_s"] - h["shortcut_time_s"])),
            "median_cost_ratio": med(lambda x, h: x["cost"] / h["search_cost"]),
            "median_hybrid_shortcut_ms": 1e3 * med(lambda x, h: h["shortcut_time_s"]),
            "median_hybrid_cost_saved": med(lambda x, h: 1.0 - h["cost"] / h["search_cost"])}
