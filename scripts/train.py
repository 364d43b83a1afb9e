#!/usr/bin/env python
"""Train the CVAE on an expert dataset and write Orbax checkpoints.

The model, train and guidance sections come from the experiment config (--config); the
vehicle, lot and planner sections from the dataset itself (what generated it), so that the
checkpoint carries the config it was really trained with.

Example:
  python scripts/make_dataset.py --out data/train.npz     # once
  python scripts/train.py --data data/train.npz --workdir runs/cvae --export checkpoints/cvae
  python scripts/train.py --data data/train.npz --workdir runs/cvae --resume --epochs 30

Writes WORKDIR/latest and WORKDIR/best (full training state), history.json and loss.png;
--export PATH also writes a small inference checkpoint (float16) of the best model with a card.
--resume continues WORKDIR/latest, also to a larger --epochs; it refuses any other change.

Data-parallel: each batch is split over every visible device (jax.sharding, a 1-D mesh; GPUs
with the .[cuda] extra, or several CPU devices with
XLA_FLAGS=--xla_force_host_platform_device_count=N); the result is the same as on one device.
"""
import dataclasses
import json
import os
import time

import jax

from nhastar_jax import checkpoint, cli, dataset, export, files, training


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--data", default="data/train.npz")
    p.add_argument("--workdir", default="runs/cvae")
    p.add_argument("--epochs", type=cli.pos_int, help="override the config's train.epochs")
    p.add_argument("--seed", type=cli.nonneg_int, help="override the config's train.seed")
    p.add_argument("--resume", action="store_true", help="continue from WORKDIR/latest")
    p.add_argument("--export", help="write an inference checkpoint of the best model here")
    p.add_argument("--export-from", help="skip training: export this training checkpoint "
                                         "(e.g. WORKDIR/latest) to --export, measuring its validation error")
    a = p.parse_args(argv)
    exp = cli.experiment_from_args(a)
    over = {k: getattr(a, k) for k in ("epochs", "seed") if getattr(a, k) is not None}
    exp = dataclasses.replace(exp, train=dataclasses.replace(exp.train, **over))
    if a.export:
        files.check_output(a.export, "--export", allow_dir=True)
        checkpoint.check_replaceable(a.export, "--export")
    if a.export_from and not a.export:
        cli.fail("--export-from needs --export PATH")
    if os.path.isfile(a.workdir):
        cli.fail(f"{a.workdir}: --workdir is a file")
    data = dataset.load(a.data)
    training.check_splits(data, a.data)
    if a.export_from:
        out = export.export_model(a.export_from, a.export, data, a.data)
        print(json.dumps({"exported": a.export_from, "epoch": out["selected_epoch"], **out["export_val"]}, indent=1))
        print(f"wrote {a.export}")
        return 0
    exp = training.experiment_for_data(exp, data["metadata"], a.data)
    devs = jax.devices()
    print(f"training on {len(devs)} {devs[0].platform.upper()} device{'s' if len(devs) > 1 else ''} "
          f"(each batch of {exp.train.batch_size} split over them)")
    t0 = time.perf_counter()
    res = training.train_and_evaluate(exp, data, a.workdir, resume=a.resume)
    hist = res["history"]
    best = min(hist, key=lambda h: h[training.SELECT_METRIC]) if hist else None
    print(json.dumps({"epochs": len(hist), "wall_time_s_this_run": time.perf_counter() - t0,
                      "mean_epoch_time_s": sum(h["epoch_time_s"] for h in hist) / max(1, len(hist)),
                      "best": best}, indent=1))
    if a.export:
        export.export_model(os.path.join(a.workdir, "best"), a.export, data, a.data)
        print(f"wrote {a.export}")
    return 0


if __name__ == "__main__":
    cli.run_main(main)
