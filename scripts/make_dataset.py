#!/usr/bin/env python
"""Generate the expert dataset: random lot scenarios, Hybrid A* trajectories, rasterised images.

The dataset section of the experiment config (--config) says what to make; the flags below
override it. Interrupted runs resume from their chunks (OUT's sibling folder OUT.chunks/ by
default), and the merged file is byte-identical whatever the number of workers.

Example (the paper's size):
  python scripts/make_dataset.py --num-scenarios 1000 --trajectories 5 --seed 0 --out data/train.npz
"""
import dataclasses
import json
import time

from nhastar_jax import cli, dataset, schema


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--num-scenarios", type=cli.pos_int)
    p.add_argument("--trajectories", type=cli.pos_int)
    p.add_argument("--seed", type=cli.nonneg_int)
    p.add_argument("--chunk-size", type=cli.pos_int)
    p.add_argument("--thickness-px", type=cli.nonneg_int)
    p.add_argument("--out", default="data/train.npz")
    p.add_argument("--workers", type=cli.pos_int, default=None,
                   help="processes, or the local Ray instance's CPUs (default: all cores)")
    p.add_argument("--backend", choices=dataset.BACKENDS, default="local",
                   help="local processes, or Ray tasks (pip install -e '.[cluster]')")
    p.add_argument("--ray-address", default=None,
                   help="join this Ray cluster (e.g. ray://head:10001 or auto) instead of "
                        "starting a local instance; needs --backend ray")
    p.add_argument("--workdir", default=None, help="chunk folder (default: OUT minus .npz + .chunks)")
    p.add_argument("--diversity", type=cli.nonneg_int, default=100,
                   help="report the trajectories' mean pairwise IoU over this many scenarios")
    a = p.parse_args(argv)
    exp = cli.experiment_from_args(a)
    over = {k: getattr(a, k) for k in ("num_scenarios", "trajectories", "seed", "chunk_size", "thickness_px")
            if getattr(a, k) is not None}
    exp = dataclasses.replace(exp, dataset=dataclasses.replace(exp.dataset, **over))
    schema.check(exp.dataset, "dataset", dataset.DatasetError)
    t0 = time.perf_counter()
    meta = dataset.generate(exp, a.out, workers=a.workers, workdir=a.workdir, progress=True,
                            backend=a.backend, ray_address=a.ray_address, pin=True)
    wall = time.perf_counter() - t0
    summary = {k: meta[k] for k in ("num_scenarios", "counts", "resampled_unsolvable", "config_key")}
    summary["wall_time_s"] = wall
    if meta["chunks_generated_this_run"]:
        summary["scenarios_per_s"] = exp.dataset.num_scenarios / wall
    print(json.dumps(summary, indent=1))
    if a.diversity and exp.dataset.trajectories > 1:
        div = dataset.diversity(dataset.load(a.out), a.diversity)
        print(f"diversity over the first {div['n']} scenarios: mean pairwise IoU of the trajectories "
              f"{div['mean_iou']:.3f}; all identical in {div['identical']} of {div['n']}")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    cli.run_main(main)
