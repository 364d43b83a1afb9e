"""Evaluation: the paper's Table I, a held-out comparison with ablations, and the figures."""
from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from nhastar_jax import checker, dataset, search, world
from nhastar_jax.guidance import Guide
from nhastar_jax.progress import Progress

EVAL_STREAM = 424242   # scenario seeds for held-out evaluation: never used by make_dataset


def run_pair(problem: search.Problem, cfg: search.PlannerConfig, guide: Guide | None, seed: int,
             guidance: search.Guidance | None = None, threshold=None, prob=None) -> dict:
    """One planner run -> metrics row (neural when guide or guidance is given)."""
    sc = problem.scenario
    if guidance is None and guide is not None:
        guidance = guide.guidance_for(sc, seed=seed, threshold=threshold, prob=prob)
    r = search.plan(problem, cfg, guidance=guidance, seed=seed)
    ok = bool(r.success and checker.check_path(sc, r.path).ok)
    return {"success": bool(r.success), "valid": ok, "time_s": r.time_s,
            "inference_time_s": r.inference_time_s, "expanded": r.expanded_nodes,
            "open_list": r.open_list_nodes, "length_m": r.path_length_m if r.success else math.nan,
            "cost": r.cost if r.success else math.nan, "gear_switches": r.gear_switches,
            "fallback": r.fallback, "result": r}


def strip(row: dict) -> dict:
    return {k: v for k, v in row.items() if k != "result"}


def table1(guide: Guide, cfg: search.PlannerConfig, runs: int = 5) -> dict:
    """The paper's Table I: mean time and open-list nodes over `runs` seeds, and reductions."""
    out = {}
    for n in (1, 2, 3, 4):
        pr = search.prepare(world.load_fixed_scenario(n), cfg)
        conv, neur = [], []
        for seed in range(runs):
            conv.append(strip(run_pair(pr, cfg, None, seed)))
            neur.append(strip(run_pair(pr, cfg, guide, seed)))
        m = lambda rows, k: float(np.mean([r[k] for r in rows]))  # noqa: E731
        out[n] = {"hybrid_time_s": m(conv, "time_s"), "neural_time_s": m(neur, "time_s"),
                  "neural_inference_s": m(neur, "inference_time_s"),
                  "hybrid_open_list": m(conv, "open_list"), "neural_open_list": m(neur, "open_list"),
                  "hybrid_expanded": m(conv, "expanded"), "neural_expanded": m(neur, "expanded"),
                  "all_valid": all(r["valid"] for r in conv + neur)}
        o = out[n]
        o["time_reduction_pct"] = 100 * (1 - o["neural_time_s"] / o["hybrid_time_s"])
        o["node_reduction_pct"] = 100 * (1 - o["neural_open_list"] / o["hybrid_open_list"])
    return out


def heldout_scenarios(n: int, cfg: search.PlannerConfig, random_heading_fraction: float = 0.5):
    """Held-out scenarios from a seed stream disjoint from every dataset run.

    A fraction gets a uniformly random start heading, outside the training distribution
    (which only has 0 and 180 degrees).
    """
    check = search.make_pose_check(cfg)
    out = []
    for i in range(n):
        rng = np.random.default_rng([EVAL_STREAM, i])
        heading = float(rng.uniform(-math.pi, math.pi)) if rng.random() < random_heading_fraction else None
        out.append(world.sample_scenario(rng, pose_ok=check, start_heading=heading, name=f"eval-{i}"))
    return out


def oracle_map(sc: world.Scenario, cfg: search.PlannerConfig, trajectories: int = 5, seed: int = 0):
    """The rasterised expert trajectories of this scenario (the dataset's recipe), as a map."""
    problem = search.prepare(sc, cfg)
    rng = np.random.default_rng([seed, 99])
    paths = []
    for k in range(trajectories):
        pc = cfg if k == 0 else dataset._jittered(cfg, rng, dataset.DatasetConfig().cost_jitter)
        order = None if k == 0 else rng.permutation(2 * cfg.motion.n_steer)
        r = search.plan(problem, pc, action_order=order)
        if r.success:
            paths.append(r.path)
    return dataset.rasterise_paths(paths, sc.shape_hw, sc.origin, sc.resolution_m, 1).astype(np.float32)


def cell_recall(path: np.ndarray, dmap: np.ndarray, threshold: float, res: float = 0.1) -> float:
    """Fraction of a path's poses whose map value is at or above the threshold."""
    if len(path) == 0:
        return math.nan
    c = np.clip((path[:, 0] / res).astype(int), 0, dmap.shape[1] - 1)
    r = np.clip((path[:, 1] / res).astype(int), 0, dmap.shape[0] - 1)
    return float(np.mean(dmap[r, c] >= threshold))


def heldout(guide: Guide, cfg: search.PlannerConfig, n: int = 200, seed: int = 0,
            ablations: bool = True, progress: bool = True) -> dict:
    """Paired comparison on held-out scenarios, with the ablations of the issue."""
    scen = heldout_scenarios(n, cfg)
    weak = dataclasses.replace(cfg, search=dataclasses.replace(cfg.search, use_holonomic=False))
    rows = []
    bar = Progress(n, "held-out") if progress else None
    tau = guide.cfg.threshold
    for i, sc in enumerate(scen):
        pr = search.prepare(sc, cfg)
        row = {"i": i, "start_heading_deg": math.degrees(sc.start[2])}
        conv = run_pair(pr, cfg, None, seed)
        g = guide.guidance_for(sc, seed=seed)
        neur = run_pair(pr, cfg, None, seed, guidance=g)
        dmap = g.dmap
        row["hybrid"], row["neural"] = strip(conv), strip(neur)
        row["recall_of_hybrid_path"] = cell_recall(conv["result"].path, dmap, tau) if conv["success"] else math.nan
        if ablations:
            omap = oracle_map(sc, cfg)
            row["oracle"] = strip(run_pair(pr, cfg, None, seed, guidance=search.Guidance(
                dmap=omap, threshold=0.5, prob=guide.cfg.prob)))
            row["constant"] = strip(run_pair(pr, cfg, None, seed, guidance=search.Guidance(
                dmap=np.zeros_like(dmap), threshold=tau, prob=guide.cfg.prob)))
            for p in (0.5, 1.0):
                row[f"neural_p{p}"] = strip(run_pair(pr, cfg, guide, seed, prob=p))
            row["hybrid_weak"] = strip(run_pair(pr, weak, None, seed))
            row["neural_weak"] = strip(run_pair(pr, weak, guide, seed))
        rows.append(row)
        if bar:
            bar.update(1)
    return {"rows": rows, "summary": summarise(rows, ablations)}


def _stats(rows, key):
    ok = [r[key] for r in rows]
    succ = [x for x in ok if x["success"]]
    t = np.array([x["time_s"] for x in ok])
    return {"success_rate": float(np.mean([x["success"] for x in ok])),
            "valid_rate_of_successes": float(np.mean([x["valid"] for x in succ])) if succ else math.nan,
            "median_time_s": float(np.median(t)), "p90_time_s": float(np.percentile(t, 90)),
            "median_expanded": float(np.median([x["expanded"] for x in ok])),
            "median_open_list": float(np.median([x["open_list"] for x in ok])),
            "median_length_m": float(np.median([x["length_m"] for x in succ])) if succ else math.nan,
            "median_gear_switches": float(np.median([x["gear_switches"] for x in succ])) if succ else math.nan,
            "fallback_rate": float(np.mean([x["fallback"] for x in ok]))}


def _paired(rows, a, b="hybrid"):
    both = [r for r in rows if r[a]["success"] and r[b]["success"]]
    ratio = lambda k: [r[a][k] / r[b][k] for r in both if r[b][k] > 0]  # noqa: E731
    t, o, c = ratio("time_s"), ratio("open_list"), ratio("cost")
    return {"pairs": len(both),
            "median_time_ratio": float(np.median(t)) if t else math.nan,
            "median_open_list_ratio": float(np.median(o)) if o else math.nan,
            "median_expanded_ratio": float(np.median(ratio("expanded"))) if both else math.nan,
            "median_cost_ratio": float(np.median(c)) if c else math.nan,
            "median_time_reduction_pct": 100 * (1 - float(np.median(t))) if t else math.nan,
            "median_open_list_reduction_pct": 100 * (1 - float(np.median(o))) if o else math.nan}


def summarise(rows, ablations: bool = True) -> dict:
    keys = ["hybrid", "neural"] + (["oracle", "constant", "neural_p0.5", "neural_p1.0",
                                     "hybrid_weak", "neural_weak"] if ablations else [])
    s = {"n": len(rows), "planners": {k: _stats(rows, k) for k in keys},
         "paired_vs_hybrid": {k: _paired(rows, k) for k in keys if k not in ("hybrid", "hybrid_weak")}}
    if ablations:
        s["paired_vs_hybrid"]["neural_weak"] = _paired(rows, "neural_weak", "hybrid_weak")
    rec = [r["recall_of_hybrid_path"] for r in rows if not math.isnan(r["recall_of_hybrid_path"])]
    s["median_recall_of_hybrid_path"] = float(np.median(rec)) if rec else math.nan
    hard = [r for r in rows if r["hybrid"]["time_s"] >= 0.1]
    s["hard_subset"] = {"definition": "conventional plan time >= 100 ms", "n": len(hard),
                        "paired": _paired(hard, "neural")}
    s["ood_heading"] = {
        "n": int(sum(1 for r in rows if r["start_heading_deg"] not in (0.0, 180.0))),
        "paired": _paired([r for r in rows if r["start_heading_deg"] not in (0.0, 180.0)], "neural")}
    return s


# ----------------------------------------------------------------------------- figures

def figures(guide: Guide, cfg: search.PlannerConfig, outdir: str, runs: int = 5) -> list[str]:
    """Figs. 4-8 of the paper for our scenarios; returns the written paths."""
    import matplotlib.pyplot as plt

    from nhastar_jax import plot
    os.makedirs(outdir, exist_ok=True)
    written = []
    for n in (1, 2, 3, 4):
        sc = world.load_fixed_scenario(n)
        pr = search.prepare(sc, cfg)
        g = guide.guidance_for(sc, seed=0)
        neural = search.plan(pr, cfg, guidance=g, seed=0)
        conv = search.plan(pr, cfg, seed=0)
        fig, axes = plt.subplots(1, 2, figsize=(15, 4.9))
        for ax, r, name in ((axes[0], neural, "Neural Hybrid A*"), (axes[1], conv, "Hybrid A*")):
            plot.draw_dmap(ax, sc, g.dmap, g.threshold)
            plot.draw_scenario(ax, sc)
            plot.draw_result(ax, sc, r, outlines=False)
            ax.set_title(f"{name}: {r.expanded_nodes} expanded, {r.open_list_nodes} open-list nodes, "
                         f"{1e3 * r.time_s:.1f} ms")
        fig.suptitle(f"Scenario {n}: distribution map (blue), expanded nodes (yellow), path")
        written.append(_save(fig, os.path.join(outdir, f"scenario{n}_nodes.png")))
        fig, axes = plt.subplots(1, 2, figsize=(15, 4.9))
        colors = plt.get_cmap("tab10").colors
        for ax, neural_flag, name in ((axes[0], True, "Neural Hybrid A*"), (axes[1], False, "Hybrid A*")):
            plot.draw_dmap(ax, sc, g.dmap)
            plot.draw_scenario(ax, sc)
            for seed in range(runs):
                gg = guide.guidance_for(sc, seed=seed) if neural_flag else None
                # the conventional planner is deterministic; shuffled action orders are the
                # paper's way of drawing its five trajectories
                order = None if neural_flag or seed == 0 else np.random.default_rng(seed).permutation(18)
                r = search.plan(pr, cfg, guidance=gg, seed=seed, action_order=order)
                if r.success:
                    ax.plot(r.path[:, 0], r.path[:, 1], c=colors[seed], lw=1.3)
            ax.set_title(f"{name}: {runs} runs")
        written.append(_save(fig, os.path.join(outdir, f"scenario{n}_trajectories.png")))
    # Fig. 4: same start and slot, goal heading +90 vs -90 degrees
    base = world.load_fixed_scenario(1)
    fig, axes = plt.subplots(1, 2, figsize=(15, 4.9))
    for ax, head in zip(axes, (math.pi / 2, -math.pi / 2)):
        v = base.vehicle_or_default
        cx = base.goal[0]
        lot = world.LotConfig()
        goal = world.goal_pose(lot, int((cx - lot.slot_x0) // lot.slot_width_m), head, v)
        sc = dataclasses.replace(base, goal=goal)
        dmap, _ = guide.distribution_map(sc, 0)
        plot.draw_dmap(ax, sc, dmap)
        plot.draw_scenario(ax, sc)
        ax.set_title(f"goal heading {math.degrees(head):+.0f} deg")
    written.append(_save(fig, os.path.join(outdir, "goal_heading_pm90.png")))
    return written


def _save(fig, path: str) -> str:
    import matplotlib.pyplot as plt
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
