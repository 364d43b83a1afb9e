"""Matplotlib figures: scenarios, condition images, planned paths, distribution maps."""
from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon as MplPolygon  # noqa: E402

from nhastar_jax import files, geometry  # noqa: E402
from nhastar_jax.world import Scenario  # noqa: E402


def _extent(s: Scenario):
    ox, oy = s.origin
    return (ox, ox + s.width_m, oy, oy + s.height_m)


def draw_scenario(ax, s: Scenario, show_grid: bool = False):
    """Obstacles (grey), map boundary, start (green) and goal (red) arrows with body outlines."""
    ox, oy = s.origin
    ax.add_patch(MplPolygon([[ox, oy], [ox + s.width_m, oy], [ox + s.width_m, oy + s.height_m],
                             [ox, oy + s.height_m]], closed=True, fill=False, ec="k", lw=1))
    for p in s.obstacles:
        ax.add_patch(MplPolygon(p, closed=True, fc="0.55", ec="0.3", lw=0.8))
    for line in s.polylines:
        line = np.asarray(line)
        if len(line) == 2 and np.array_equal(line[0], line[1]):
            ax.plot(line[0, 0], line[0, 1], ".", c="0.25", ms=3)
        else:
            ax.plot(line[:, 0], line[:, 1], "-", c="0.25", lw=1.2)
    v = s.vehicle_or_default
    for pose, col in ((s.start, "tab:green"), (s.goal, "tab:red")):
        rect = geometry.footprint_corners(pose[None], v.length_m, v.width_m, v.rear_overhang_m)[0]
        ax.add_patch(MplPolygon(rect, closed=True, fill=False, ec=col, lw=1.5))
        ax.arrow(pose[0], pose[1], 1.5 * math.cos(pose[2]), 1.5 * math.sin(pose[2]),
                 head_width=0.5, head_length=0.5, fc=col, ec=col, length_includes_head=True)
    ax.set_xlim(ox - 0.5, ox + s.width_m + 0.5)
    ax.set_ylim(oy - 0.5, oy + s.height_m + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def draw_dmap(ax, s: Scenario, dmap: np.ndarray, threshold: float | None = None):
    """Distribution map in blue (transparent where zero), optional threshold contour."""
    cmap = plt.get_cmap("Blues").with_extremes(under=(0.0, 0.0, 0.0, 0.0))
    ax.imshow(np.asarray(dmap), origin="lower", extent=_extent(s), cmap=cmap, vmin=1e-3,
              vmax=1.0, alpha=0.8, interpolation="nearest")
    if threshold is not None:
        xs = s.origin[0] + (np.arange(dmap.shape[1]) + 0.5) * s.resolution_m
        ys = s.origin[1] + (np.arange(dmap.shape[0]) + 0.5) * s.resolution_m
        ax.contour(xs, ys, dmap, levels=[threshold], colors="tab:blue", linewidths=0.6)


def draw_result(ax, s: Scenario, result, color="tab:purple", outlines: bool = True,
                expanded: bool = True):
    """Expanded nodes (yellow), the path and body outlines along it."""
    if expanded and len(result.expanded_xy):
        ax.scatter(result.expanded_xy[:, 0], result.expanded_xy[:, 1], s=9, c="gold",
                   edgecolors="darkgoldenrod", linewidths=0.3, zorder=3, label="expanded nodes")
    if result.success:
        p = result.path
        ax.plot(p[:, 0], p[:, 1], "-", c=color, lw=1.6, zorder=4)
        if outlines:
            v = s.vehicle_or_default
            idx = np.unique(np.r_[np.arange(0, len(p), 12), len(p) - 1])
            for rect in geometry.footprint_corners(p[idx, :3], v.length_m, v.width_m, v.rear_overhang_m):
                ax.add_patch(MplPolygon(rect, closed=True, fill=False, ec=color, lw=0.5, alpha=0.5))


def result_figure(s: Scenario, result, path: str, title: str = "", dmap=None, threshold=None):
    fig, ax = plt.subplots(figsize=(9, 5.8 * s.height_m / max(s.width_m, 1) + 1.2))
    if dmap is not None:
        draw_dmap(ax, s, dmap, threshold)
    draw_scenario(ax, s)
    draw_result(ax, s, result)
    ax.set_title(title or s.name)
    fig.tight_layout()
    files.save_figure(fig, path, dpi=130)


def scenario_figure(s: Scenario, condition: np.ndarray, path: str):
    """The scenario in metres beside its condition image (0/1/2/3)."""
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.6))
    draw_scenario(axes[0], s)
    axes[0].set_title(f"{s.name}: polygons")
    im = axes[1].imshow(condition, origin="lower", extent=_extent(s), cmap="viridis", vmin=0,
                        vmax=3, interpolation="nearest")
    axes[1].set_title("condition image (0 free, 1 obstacle, 2 start, 3 goal)")
    axes[1].set_aspect("equal")
    fig.colorbar(im, ax=axes[1], ticks=[0, 1, 2, 3], fraction=0.03)
    fig.tight_layout()
    files.save_figure(fig, path, dpi=120)


def map_quality_figure(data: dict, maps: dict, k: int, tau: float, path: str, n: int = 4):
    """Condition, target and predicted map for the first `n` validation scenarios of a dataset."""
    val = [int(i) for i in np.flatnonzero(data["split"] == 1)[:n]]
    fig, axes = plt.subplots(len(val), 3, figsize=(14, 2.9 * len(val)), squeeze=False)
    for row, i in zip(axes, val):
        for ax, img, title, cmap in ((row[0], data["condition"][i], "condition", "viridis"),
                                     (row[1], data["target"][i], "target (expert paths)", "Blues"),
                                     (row[2], maps[(k, i)], f"prediction (K={k}), tau={tau}", "Blues")):
            ax.imshow(img, origin="lower", cmap=cmap, interpolation="nearest")
            if title.startswith("prediction"):
                ax.contour(maps[(k, i)], levels=[tau], colors="red", linewidths=0.6)
            ax.set_title(f"val {int(data['index'][i])}: {title}")
            ax.set_xticks([])
            ax.set_yticks([])
    files.save_figure(fig, path, dpi=100)


def levels_figure(samples: dict, path: str, results: dict | None = None):
    """One row per level ({name: [Scenario, ...]}), optionally with each sample's plan
    ({name: [PlanResult | None, ...]}) drawn on it."""
    rows, cols = len(samples), max(len(v) for v in samples.values())
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.0 * rows), squeeze=False)
    for r, (name, scs) in enumerate(samples.items()):
        for c, sc in enumerate(scs):
            ax = axes[r, c]
            draw_scenario(ax, sc)
            res = (results or {}).get(name, [None] * len(scs))[c]
            if res is not None and res.success:
                draw_result(ax, sc, res, outlines=False)
            title = f"{name}: {sc.name}"
            if res is not None:
                title += f"\n{res.expanded_nodes} expanded" if res.success else "\nunsolved"
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("")
            ax.set_ylabel("")
    return files.save_figure(fig, path, dpi=80)


def tradeoff_figure(summaries: dict, path: str, title: str = "") -> str:
    """Speed against path cost on the held-out lots: the conventional planner at each heuristic
    weight run (a line through weighted A*'s trade-off) and each model's neural planner (a
    star), as paired median time ratio against mean cost ratio, both against the conventional
    planner as configured (the line and the oracle from the first summary's run). A star below
    the line is faster than a conventional planner of the same mean path cost. `summaries`:
    {model name: `evaluate.summarise` output}."""
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    first = next(iter(summaries.values()))
    wb = first.get("weighted_baselines", {})
    xs = [1.0] + [b["vs_hybrid"]["mean_cost_ratio"] for b in wb.values()]
    ys = [1.0] + [b["vs_hybrid"]["median_time_ratio"] for b in wb.values()]
    labels = ["as configured"] + [f"w {b['weight']:g}" for b in wb.values()]
    ax.plot(xs, ys, "o-", c="tab:gray", label="conventional Hybrid A* (heuristic weight)")
    for x, y, t in zip(xs, ys, labels):
        ax.annotate(t, (x, y), textcoords="offset points", xytext=(5, 4), fontsize=8)
    for (name, s), c in zip(summaries.items(), plt.get_cmap("tab10").colors[1:]):
        p = s["paired_vs_hybrid"]["neural"]
        ax.plot([p["mean_cost_ratio"]], [p["median_time_ratio"]], "*", ms=14, c=c,
                label=f"neural, {name} (inference included)")
    o = first["paired_vs_hybrid"].get("oracle")
    if o:
        ax.plot([o["mean_cost_ratio"]], [o["median_time_ratio"]], "D", ms=7, c="black",
                label="oracle map (no inference)")
    ax.set_xlabel("mean path-cost ratio (against the conventional planner as configured)")
    ax.set_ylabel("median time ratio")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "speed against path cost, held-out lots", fontsize=10)
    return files.save_figure(fig, path)


def learning_curve_figure(rows: list[dict], path: str, title: str = "") -> str:
    """`tuning.learning_curve` rows -> against the training-split size: the map's recall at a
    fixed area (left) and the planning ratios, against the conventional planner as configured
    and against its cost-matched weight (right)."""
    n = [r["train_scenarios"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(9.6, 3.8))
    a.plot(n, [r["recall_at_area"] for r in rows], "o-")
    a.set_ylabel(f"recall at {100 * rows[0]['area']:.0f} % of free space")
    b.plot(n, [r["median_time_ratio"] for r in rows], "o-", label="time vs weight 1.5")
    b.plot(n, [r["matched_time_ratio"] for r in rows], "s-", label="time vs the cost-matched weight")
    b.plot(n, [r["median_open_list_ratio"] for r in rows], "^-", label="open list vs weight 1.5")
    b.axhline(1.0, c="gray", lw=0.8)
    b.legend(fontsize=8, loc="best")
    taus = [f"{r['threshold']:g}" for r in rows]                # each model's own τ, or one for all
    b.set_ylabel(f"median ratio (τ {' / '.join(taus) if len(set(taus)) > 1 else taus[0]})")
    for ax in (a, b):
        ax.set_xscale("log")
        ax.minorticks_off()
        ax.set_xticks(n, [str(v) for v in n])
        ax.set_xlabel("training scenarios")
        ax.grid(alpha=0.3)
    fig.suptitle(title or "learning curve, validation lots", fontsize=10)
    return files.save_figure(fig, path)
