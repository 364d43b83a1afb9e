#!/usr/bin/env python
"""Generate the expert dataset: random lot scenarios, Hybrid A* trajectories, rasterised images.

Example (the paper's size):
  python scripts/make_dataset.py --num-scenarios 1000 --trajectories 5 --seed 0 --out data/train.npz

Interrupted runs resume from their chunks (in OUT's sibling folder OUT.chunks/ by default).
"""
import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from nhastar_jax import cli, dataset  # noqa: E402
from nhastar_jax import config as config_lib  # noqa: E402
from nhastar_jax.progress import Progress  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-scenarios", type=int, default=1000)
    p.add_argument("--trajectories", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="data/train.npz")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--workdir", default=None, help="chunk folder (default: OUT minus .npz + .chunks)")
    p.add_argument("--chunk-size", type=int, default=25)
    p.add_argument("--thickness-px", type=int, default=1)
    p.add_argument("--diversity", type=int, default=100,
                   help="report the trajectories' mean pairwise IoU over this many scenarios")
    p.add_argument("--config", default=os.path.join(cli.REPO, "configs", "planner.json"),
                   help="planner config of the expert")
    a = p.parse_args(argv)
    try:
        cfg = dataset.DatasetConfig(num_scenarios=a.num_scenarios, trajectories=a.trajectories,
                                    seed=a.seed, chunk_size=a.chunk_size, thickness_px=a.thickness_px)
        cfg.validate()
        planner = config_lib.load_planner_config(a.config)
        bar = Progress(a.num_scenarios, "scenarios")
        t0 = time.perf_counter()
        meta = dataset.generate(cfg, a.out, workers=a.workers, workdir=a.workdir, planner=planner,
                                progress=bar)
    except (dataset.DatasetError, config_lib.ConfigError) as e:
        cli.fail(str(e))
    wall = time.perf_counter() - t0
    meta["wall_time_s"] = wall
    if meta["chunks_generated_this_run"]:
        meta["scenarios_per_s"] = a.num_scenarios / wall
    print(json.dumps({k: meta[k] for k in ("num_scenarios", "counts", "resampled_unsolvable",
                                           "wall_time_s") + (("scenarios_per_s",) if "scenarios_per_s" in meta else ())}, indent=1))
    d = dataset.load(a.out)
    n = min(a.diversity, len(d["split"]))
    if n and a.trajectories > 1:
        ious = [dataset.pairwise_overlap(dataset.scenario_paths(d, i), (150, 250), (0.0, 0.0), 0.1,
                                         a.thickness_px) for i in range(n)]
        print(f"diversity over the first {n} scenarios: mean pairwise IoU of the trajectories "
              f"{sum(ious) / n:.3f}; all {a.trajectories} identical in "
              f"{sum(v > 0.999 for v in ious)} of {n}")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
