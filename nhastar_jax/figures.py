"""The paper's figures for our scenarios: maps, expanded nodes and trajectories (Figs. 4-8),
one per hard level, and the decoder's samples."""
from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from nhastar_jax import dataset, files, problem, search, world
from nhastar_jax.config import Experiment
from nhastar_jax.evaluate import heldout_scenario
from nhastar_jax.guidance import Guide


def nodes_figure(pr: problem.Problem, cfg, g, title: str, path: str) -> str:
    """Neural (with the guidance `g`) beside conventional on one problem: the distribution map,
    the expanded nodes and the paths (Figs. 5-8's top rows)."""
    import matplotlib.pyplot as plt

    from nhastar_jax import plot
    sc = pr.scenario
    neural = search.plan(pr, cfg, guidance=g, seed=0)
    conv = search.plan(pr, cfg, seed=0)
    fig, axes = plt.subplots(1, 2, figsize=(15, 4.9) if sc.width_m > 1.2 * sc.height_m else (12, 6.5))
    for ax, r, name in ((axes[0], neural, "Neural Hybrid A*"), (axes[1], conv, "Hybrid A*")):
        plot.draw_dmap(ax, sc, g.dmap, g.threshold)
        plot.draw_scenario(ax, sc)
        plot.draw_result(ax, sc, r, outlines=False)
        ax.set_title(f"{name}: {r.expanded_nodes} expanded, {r.open_list_nodes} open-list nodes, "
                     f"{1e3 * r.time_s:.1f} ms" + ("" if r.success else " (failed)"), fontsize=9)
    fig.suptitle(f"{title}: distribution map (blue), expanded nodes (yellow), path")
    return files.save_figure(fig, path)


def level_figure(guide: Guide, exp: Experiment, outdir: str, index: int = 0) -> str:
    """`nodes_figure` for held-out sample `index` of the experiment's level (chosen before any
    run: the first one by default)."""
    cfg = exp.planner
    sc = heldout_scenario(index, exp, problem.make_pose_check(cfg))
    pr = problem.prepare(sc, cfg)
    g = guide.guidance_for(sc, seed=0, problem=pr)
    if g is None:
        raise ValueError(f"the model cannot guide the {exp.level.name} level: {guide.why_unsupported(sc)}")
    return nodes_figure(pr, cfg, g, f"{exp.level.name} level, held-out sample {index}",
                        os.path.join(outdir, f"level_{exp.level.name}_nodes.png"))


def figures(guide: Guide, exp: Experiment, outdir: str, runs: int = 5) -> list[str]:
    """Figs. 4-8 of the paper for our scenarios; returns the written paths."""
    import matplotlib.pyplot as plt

    from nhastar_jax import plot
    cfg = exp.planner
    os.makedirs(outdir, exist_ok=True)
    written = []
    for n in (1, 2, 3, 4):
        sc = world.load_fixed_scenario(n)
        pr = problem.prepare(sc, cfg)
        g = guide.guidance_for(sc, seed=0)
        written.append(nodes_figure(pr, cfg, g, f"Scenario {n}", os.path.join(outdir, f"scenario{n}_nodes.png")))
        fig, axes = plt.subplots(1, 2, figsize=(15, 4.9))
        colors = plt.get_cmap("tab10").colors
        for ax, neural_flag, name in ((axes[0], True, "Neural Hybrid A*"), (axes[1], False, "Hybrid A*")):
            plot.draw_dmap(ax, sc, g.dmap)
            plot.draw_scenario(ax, sc)
            for seed in range(runs):
                gg = guide.guidance_for(sc, seed=seed) if neural_flag else None
                # the conventional planner is deterministic; shuffled action orders are the
                # paper's way of drawing its five trajectories
                order = None if neural_flag or seed == 0 else \
                    np.random.default_rng(seed).permutation(2 * cfg.motion.n_steer)
                r = search.plan(pr, cfg, guidance=gg, seed=seed, action_order=order)
                if r.success:
                    ax.plot(r.path[:, 0], r.path[:, 1], c=colors[seed % 10], lw=1.3)
            ax.set_title(f"{name}: {runs} runs")
        written.append(files.save_figure(fig, os.path.join(outdir, f"scenario{n}_trajectories.png")))
    # Fig. 4: same start and slot, goal heading +90 vs -90 degrees
    base = world.load_fixed_scenario(1)
    fig, axes = plt.subplots(1, 2, figsize=(15, 4.9))
    lot = exp.lot
    slot = int((base.goal[0] - lot.slot_x0) // lot.slot_width_m)
    for ax, head in zip(axes, (math.pi / 2, -math.pi / 2)):
        sc = dataclasses.replace(base, goal=world.goal_pose(lot, slot, head, base.vehicle_or_default))
        dmap, _ = guide.distribution_map(sc, 0)
        plot.draw_dmap(ax, sc, dmap)
        plot.draw_scenario(ax, sc)
        ax.set_title(f"goal heading {math.degrees(head):+.0f} deg")
    written.append(files.save_figure(fig, os.path.join(outdir, "goal_heading_pm90.png")))
    return written


def samples_figure(guide: Guide, data: dict, path: str, n: int = 2, k: int = 4) -> str:
    """Does the decoder use z? For the first `n` validation scenarios whose expert paths differ
    most (lowest mean pairwise IoU of their traces: a property of the data, fixed before any
    run), the expert paths beside `k` maps decoded from single draws of z ~ p(z | c)."""
    import matplotlib.pyplot as plt

    from nhastar_jax.config import GuidanceConfig
    val = np.flatnonzero(data["split"] == 1)[:40]
    res = dataset.experiment_of(data).lot.resolution_m
    iou = [dataset.pairwise_overlap(dataset.scenario_paths(data, int(i)), data["condition"].shape[1:],
                                    (0.0, 0.0), res) for i in val]
    pick = [int(val[j]) for j in np.argsort(iou, kind="stable")[:n]]
    single = Guide(guide.model, GuidanceConfig(num_samples=1))
    fig, axes = plt.subplots(len(pick), k + 1, figsize=(3.2 * (k + 1), 2.3 * len(pick)), squeeze=False)
    for row, i in zip(axes, pick):
        sc = dataset.scenario_at(data, i)
        row[0].imshow(data["condition"][i] == 1, origin="lower", cmap="Greys", alpha=0.5)
        for pth in dataset.scenario_paths(data, i):
            row[0].plot(pth[:, 0] / res, pth[:, 1] / res, lw=1)
        row[0].set_title(f"val {int(data['index'][i])}: expert paths")
        for j, ax in enumerate(row[1:]):
            dmap, _ = single.distribution_map(sc, seed=j)
            ax.imshow(dmap, origin="lower", cmap="Blues", vmin=0, vmax=1)
            ax.imshow(np.ma.masked_where(data["condition"][i] != 1, data["condition"][i]), origin="lower",
                      cmap="Greys", alpha=0.4)
            ax.set_title(f"z sample {j + 1}")
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle("Maps decoded from single draws of z: they differ where the expert paths differ")
    return files.save_figure(fig, path, dpi=90)


