#!/usr/bin/env python
"""Choose tau and K on the validation split (never the test scenarios) and report map quality.

For every validation scenario of the dataset it decodes the distribution map and measures, per
threshold, the recall of expert-path pixels and the fraction of free space above it; then it
runs conventional and neural Hybrid A* on a subset for each tau and picks the (K, tau) with the
fewest median open-list nodes (within 0.02 of the best, the fastest) whose success rate matches
the baseline and whose median path-cost ratio is at most 1.05. Writes configs/guidance.json (with the sweep) and a figure.

Example: python scripts/tune_guidance.py --data data/train.npz
"""
import argparse
import dataclasses
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from nhastar_jax import cli, dataset, guidance, search, training  # noqa: E402
from nhastar_jax import config as config_lib  # noqa: E402
from nhastar_jax.evaluate import run_pair  # noqa: E402
from nhastar_jax.progress import Progress  # noqa: E402

THRESHOLDS = [0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default="data/train.npz")
    p.add_argument("--checkpoint", default=guidance.DEFAULT_CHECKPOINT)
    p.add_argument("--samples", type=int, nargs="+", default=[1, 4])
    p.add_argument("--plan-scenarios", type=int, default=60, help="validation scenarios planned per tau")
    p.add_argument("--out", default=guidance.DEFAULT_GUIDANCE_CONFIG)
    p.add_argument("--figure", default=os.path.join(cli.REPO, "docs", "figures", "map_quality.png"))
    p.add_argument("--json", help="write the full sweep here too")
    a = p.parse_args(argv)
    try:
        data = dataset.load(a.data)
        model = training.load_model(a.checkpoint)
    except (dataset.DatasetError, training.CheckpointError) as e:
        cli.fail(str(e))
    cfg = config_lib.load_planner_config(os.path.join(cli.REPO, "configs", "planner.json"))
    val = np.flatnonzero(data["split"] == 1)
    quality = {}
    maps = {}
    for k in a.samples:
        guide = guidance.Guide(model, guidance.GuidanceConfig(num_samples=k))
        acc = {t: {"recall": [], "free_above": []} for t in THRESHOLDS}
        bar = Progress(len(val), f"maps K={k}")
        for i in val:
            sc = dataset.scenario_at(data, i)
            dmap, _ = guide.distribution_map(sc, seed=int(i))
            maps[(k, int(i))] = dmap
            q = guidance.map_quality(dmap, data["target"][i], data["condition"][i], THRESHOLDS)
            for t in THRESHOLDS:
                acc[t]["recall"].append(q[t]["recall"])
                acc[t]["free_above"].append(q[t]["free_above"])
            bar.update(1)
        quality[k] = {t: {m: float(np.mean(v)) for m, v in acc[t].items()} for t in THRESHOLDS}
    rows = [{"K": k, "tau": t, "recall": quality[k][t]["recall"], "free_above": quality[k][t]["free_above"]}
            for k in a.samples for t in THRESHOLDS]
    print("Map quality on the validation split (mean over scenarios):")
    print(cli.table(rows, ["K", "tau", "recall", "free_above"]))

    latency = {}
    sc0 = dataset.scenario_at(data, int(val[0]))
    for k in sorted(set(a.samples) | {1}):
        g = guidance.Guide(model, guidance.GuidanceConfig(num_samples=k))
        g.warmup()
        ts = sorted(g.distribution_map(sc0, seed=j)[1] for j in range(20))
        latency[k] = {"median_ms": 1e3 * ts[10], "min_ms": 1e3 * ts[0]}
    print("\nDecoder latency after compilation (condition image + K decodes + mean), 20 runs:")
    print(cli.table([{"K": k, **v} for k, v in latency.items()], ["K", "median_ms", "min_ms"]))

    subset = val[:a.plan_scenarios]
    problems = [search.prepare(dataset.scenario_at(data, i), cfg) for i in subset]
    base = [run_pair(pr, cfg, None, 0) for pr in problems]
    sweep = []
    bar = Progress(len(a.samples) * len(THRESHOLDS) * len(subset), "tau sweep")
    for k in a.samples:
        guide = guidance.Guide(model, guidance.GuidanceConfig(num_samples=k))
        for t in THRESHOLDS:
            res = []
            for pr, b in zip(problems, base):
                g = guide.guidance_for(pr.scenario, seed=0, threshold=t)
                res.append(run_pair(pr, cfg, None, 0, guidance=g))
                bar.update(1)
            pairs = [(r, b) for r, b in zip(res, base) if r["success"] and b["success"]]
            sweep.append({
                "K": k, "tau": t, "success_rate": float(np.mean([r["success"] for r in res])),
                "baseline_success_rate": float(np.mean([b["success"] for b in base])),
                "median_open_list_ratio": float(np.median([r["open_list"] / b["open_list"] for r, b in pairs])),
                "median_time_ratio": float(np.median([r["time_s"] / b["time_s"] for r, b in pairs])),
                "median_cost_ratio": float(np.median([r["cost"] / b["cost"] for r, b in pairs])),
                "fallback_rate": float(np.mean([r["fallback"] for r in res])),
                "recall": quality[k][t]["recall"], "free_above": quality[k][t]["free_above"]})
    print(f"\nPlanner sweep on {len(subset)} validation scenarios (p=0.8):")
    print(cli.table(sweep, list(sweep[0])))
    ok = [s for s in sweep if s["success_rate"] >= s["baseline_success_rate"] and s["median_cost_ratio"] <= 1.05]
    # Algorithm 2 saves nodes; the decoder costs the same whatever tau. So: the fewest open-list
    # nodes among settings that keep success and path cost, and among those within 0.02 of the
    # best, the fastest (inference included). (Minimising time alone picks a tau that prunes
    # nothing, since every tau pays the same inference.)
    pool = ok or sweep
    best_ol = min(s["median_open_list_ratio"] for s in pool)
    chosen = min((s for s in pool if s["median_open_list_ratio"] <= best_ol + 0.02),
                 key=lambda s: s["median_time_ratio"])
    gcfg = guidance.GuidanceConfig(threshold=chosen["tau"], prob=0.8, num_samples=chosen["K"])
    guidance.save_guidance_config(gcfg, a.out, {"quality": {str(k): {str(t): v for t, v in q.items()}
                                                            for k, q in quality.items()},
                                                "planner": sweep, "latency": {str(k): v for k, v in latency.items()},
                                                "validation_scenarios": int(len(val)),
                                                "planned_scenarios": int(len(subset))})
    print(f"\nchosen: tau={gcfg.threshold}, p={gcfg.prob}, K={gcfg.num_samples} -> wrote {a.out}")
    if a.json:
        cli.write_json(a.json, {"quality": rows, "sweep": sweep, "chosen": dataclasses.asdict(gcfg)})
    _figure(data, val, maps, gcfg.num_samples, gcfg.threshold, a.figure)
    print(f"wrote {a.figure}")


def _figure(data, val, maps, k, tau, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    os.makedirs(os.path.dirname(path), exist_ok=True)
    pick = list(val[:4])
    fig, axes = plt.subplots(len(pick), 3, figsize=(14, 2.9 * len(pick)))
    for row, i in zip(axes, pick):
        for ax, img, title, cmap in ((row[0], data["condition"][i], "condition", "viridis"),
                                     (row[1], data["target"][i], "target (5 expert paths)", "Blues"),
                                     (row[2], maps[(k, int(i))], f"prediction (K={k}), tau={tau}", "Blues")):
            ax.imshow(img, origin="lower", cmap=cmap, interpolation="nearest")
            if title.startswith("prediction"):
                ax.contour(maps[(k, int(i))], levels=[tau], colors="red", linewidths=0.6)
            ax.set_title(f"val {int(data['index'][i])}: {title}")
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
