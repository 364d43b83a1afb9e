#!/usr/bin/env python
"""Train the CVAE on an expert dataset and write Orbax checkpoints.

Example:
  python scripts/make_dataset.py --out data/train.npz     # once
  python scripts/train.py --data data/train.npz --workdir runs/cvae
  python scripts/train.py --data data/train.npz --workdir runs/cvae --resume   # continue

Writes WORKDIR/latest and WORKDIR/best (full training state), history.json and loss.png;
--export PATH also writes a small inference checkpoint (float16) of the best model.
"""
import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from nhastar_jax import cli, dataset, training  # noqa: E402
from nhastar_jax.config import ConfigError, read_json  # noqa: E402
from nhastar_jax.progress import Progress  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default=os.path.join(cli.REPO, "configs", "train.json"))
    p.add_argument("--data", default="data/train.npz")
    p.add_argument("--workdir", default="runs/cvae")
    p.add_argument("--epochs", type=int, help="override the config's epochs")
    p.add_argument("--seed", type=int, help="override the config's seed")
    p.add_argument("--resume", action="store_true", help="continue from WORKDIR/latest")
    p.add_argument("--export", help="write an inference checkpoint of the best model here")
    p.add_argument("--export-from", help="skip training: export this training checkpoint "
                                         "(e.g. WORKDIR/latest) to --export, measuring its validation error")
    a = p.parse_args(argv)
    try:
        d = read_json(a.config)
        if a.epochs is not None:
            d["epochs"] = a.epochs
        if a.seed is not None:
            d["seed"] = a.seed
        try:
            cfg = training.TrainConfig.from_dict(d, a.config)
        except (TypeError, ValueError) as e:
            raise ConfigError(str(e)) from e
        if not os.path.exists(a.data):
            raise dataset.DatasetError(f"{a.data}: no dataset there; make one with scripts/make_dataset.py")
        data = dataset.load(a.data)
        if a.export_from:
            if not a.export:
                raise ConfigError("--export-from needs --export PATH")
            return export_from(a.export_from, a.export, a.data, data, cfg)
        t0 = time.perf_counter()
        res = training.train_and_evaluate(cfg, data, a.workdir, resume=a.resume,
                                          progress_factory=lambda n, desc: Progress(n, desc))
    except (ConfigError, dataset.DatasetError, training.CheckpointError, training.TrainingError) as e:
        cli.fail(str(e))
    wall = time.perf_counter() - t0
    hist = res["history"]
    best = min(hist, key=lambda h: h["val_prior_l2"]) if hist else None
    summary = {"epochs": len(hist), "wall_time_s": wall,
               "mean_epoch_time_s": sum(h["epoch_time_s"] for h in hist) / max(1, len(hist)),
               "best": best}
    print(json.dumps(summary, indent=1))
    if a.export:
        m = training.load_model(os.path.join(a.workdir, "best"))
        meta = {"dataset": data["metadata"].get("config_key"), "dataset_counts": data["metadata"]["counts"],
                "train_config": cfg.to_dict(), "history": hist, "best": best}
        training.save_inference_model(a.export, m.params, m.stats, m.config, meta)
        write_card(a.export, a.data, data["metadata"], cfg, hist, best, wall)
        print(f"wrote {a.export}")


def export_from(src, dst, data_path, data, cfg):
    """Export a training checkpoint, with its history and a freshly measured validation error."""
    import jax
    import numpy as np
    meta = training.read_meta(src)
    m = training.load_model(src)
    ev = training.make_eval_step(m.graphdef, training.TrainConfig(model=m.config))
    va = np.flatnonzero(data["split"] == 1)
    tot = np.zeros(4)
    for j in range(0, len(va), 32):
        idx = va[j:j + 32]
        tot += [float(v) for v in ev(m.params, m.stats, data["condition"][idx], data["target"][idx],
                                      jax.random.key(10 ** 6))]
    tot /= len(va)
    hist = meta["history"]
    best = dict(hist[meta["epoch"]])
    best.update(val_loss=tot[0], val_rec=tot[1], val_kl=tot[2], val_prior_l2=tot[3])
    out = {"dataset": data["metadata"].get("config_key"), "dataset_counts": data["metadata"]["counts"],
           "train_config": meta["train_config"], "history": hist, "best": best, "exported_from": src}
    training.save_inference_model(dst, m.params, m.stats, m.config, out)
    wall = sum(h["epoch_time_s"] for h in hist)
    note = (f"Exported with `--export-from {os.path.basename(os.path.dirname(src))}/{os.path.basename(src)}`"
            f" (epoch {best['epoch']}); its validation L2 of maps decoded from z ~ N(0, I), measured at "
            f"export: {tot[3]:.5f}. Epochs without that column were trained before checkpoints were "
            f"selected on it; their validation loss is dominated by the recognition encoder's eval-mode "
            f"KL, which is unstable and plays no part at test time.")
    write_card(dst, data_path, data["metadata"], training.TrainConfig.from_dict(meta["train_config"]),
               hist, best, wall, note)
    print(json.dumps({"exported": src, "epoch": best["epoch"], "val_prior_l2": tot[3]}, indent=1))
    print(f"wrote {dst}")


def write_card(path, data_path, dmeta, cfg, hist, best, wall, selection_note=None):
    """A short model card beside the exported checkpoint."""
    lines = [
        "# CVAE checkpoint card", "",
        f"* Written: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by `scripts/train.py --export`.",
        f"* Dataset: `{os.path.basename(data_path)}`, {dmeta['num_scenarios']} scenarios "
        f"(train {dmeta['counts']['train']}, val {dmeta['counts']['val']}, test {dmeta['counts']['test']}), "
        f"{dmeta['config']['trajectories']} expert trajectories each, seed {dmeta['seed']}, "
        f"generator v{dmeta['generator_version']} (config key `{dmeta['config_key']}`).",
        f"* Training: seed {cfg.seed}, {len(hist)} epochs of batch {cfg.batch_size}, Adam lr {cfg.learning_rate}, "
        f"beta {cfg.model.beta}, mirror augmentation {cfg.flip_augment}; {wall / 60:.1f} min on this "
        f"2-core CPU ({sum(h['epoch_time_s'] for h in hist) / max(1, len(hist)):.0f} s per epoch).",
        "* Selected: " + (selection_note or
                          f"epoch {best['epoch']}, lowest validation L2 of maps decoded from z ~ N(0, I) "
                          f"({best['val_prior_l2']:.5f}).") +
        f" Validation loss {best['val_loss']:.5g} (L2 {best['val_rec']:.5f} + 0.1 x KL {best['val_kl']:.4g})."
        " Parameters and batch statistics, stored as float16 (restored to float32).",
        "", "| epoch | train loss | train L2 | train KL | val loss | val L2 | val KL | val prior-sample L2 |",
        "|---|---|---|---|---|---|---|---|"]
    for h in hist:
        lines.append(f"| {h['epoch']} | {h['train_loss']:.5f} | {h['train_rec']:.5f} | {h['train_kl']:.4f} | "
                     f"{h['val_loss']:.5g} | {h['val_rec']:.5f} | {h['val_kl']:.4g} | "
                     f"{h.get('val_prior_l2', float('nan')):.5f} |")
    with open(os.path.join(path, "CARD.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
