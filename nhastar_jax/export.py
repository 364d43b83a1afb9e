"""Exporting a trained model: a small float16 inference checkpoint of a training checkpoint,
its validation error measured again, and the model card beside it."""
from __future__ import annotations

import json
import os

import jax
import numpy as np

from nhastar_jax import checkpoint, files
from nhastar_jax.checkpoint import CheckpointError
from nhastar_jax.config import Experiment
from nhastar_jax.training import SELECT_METRIC, evaluate_split, training_targets


def export_model(src: str, dst: str, data: dict, data_path: str) -> dict:
    """Export a training checkpoint as a small float16 inference model with a card.

    The validation error of the exported weights is measured again (with their batch
    statistics) and written to the card, beside the history it was trained with.
    """
    meta = checkpoint.read_meta(src)
    if meta.get("kind") != "train":
        raise CheckpointError(f"{src}: --export-from needs a training checkpoint (WORKDIR/latest "
                              f"or WORKDIR/best), this one is kind {meta.get('kind')!r}")
    model = checkpoint.load_model(src)
    exp = model.experiment
    if meta.get("dataset") != data["metadata"].get("config_key"):
        raise CheckpointError(f"{src}: trained on dataset {meta.get('dataset')}, {data_path} is "
                              f"{data['metadata'].get('config_key')}")
    va = np.flatnonzero(data["split"] == 1)
    val = evaluate_split(model.graphdef, model.params, model.stats, exp, data["condition"],
                         training_targets(data, exp)[0][:, 0], va, jax.random.key(10 ** 6))
    hist = meta["history"]
    epoch = meta["epoch"] + 1
    out = {"dataset": meta["dataset"], "dataset_counts": data["metadata"]["counts"],
           "history": hist, "selected_epoch": epoch, "export_val": val,
           "exported_from": os.path.abspath(src)}
    checkpoint.save_inference_model(dst, model.params, model.stats, exp, out)
    write_card(dst, data_path, data["metadata"], exp, hist, epoch, val)
    return out


def write_card(path: str, data_path: str, dmeta: dict, exp: Experiment, hist: list, epoch: int,
               val: dict) -> None:
    """A model card beside an exported checkpoint: what it was trained on and how it was picked."""
    t, m = exp.train, exp.model
    wall = sum(h["epoch_time_s"] for h in hist)
    best_epoch = min(hist, key=lambda h: h[SELECT_METRIC])["epoch"] if hist else None
    rule = ("the epoch with the lowest validation loss (the training objective in eval mode)"
            if epoch == best_epoch else "the last epoch trained (not the one of lowest validation loss)")
    gen = {k: dmeta["experiment"][k] for k in ("vehicle", "lot", "motion", "search", "costs", "dataset")
           if k in dmeta.get("experiment", {})}
    rec = {"l2": "squared error", "bce": "binary cross-entropy"}[m.loss]
    fb = f" (free bits {m.free_bits} nats per latent dimension)" if m.free_bits > 0 else ""
    lines = [
        "# CVAE checkpoint card", "",
        f"* Dataset: `{os.path.basename(data_path)}`, {dmeta['num_scenarios']} scenarios (train "
        f"{dmeta['counts']['train']}, val {dmeta['counts']['val']}, test {dmeta['counts']['test']}), "
        f"generator v{dmeta['generator_version']}, dataset key `{dmeta['config_key']}`: a hash of "
        f"the generating config below (vehicle, lot, planner, dataset) and the generator version. "
        f"A dataset with another key is refused.",
        f"* Model: channels {list(m.channels)}, kernel {m.kernel}, code {m.code_dim}, latent "
        f"{m.latent_dim}, decoder output stride {m.output_stride} "
        f"({m.output_hw[1]} x {m.output_hw[0]} px), log-variance capped smoothly at {m.logvar_max}.",
        "* Prior p(z | c): N(0, I).",
        f"* Loss: {rec}, {m.rec_reduction} over pixels, + {m.beta} x KL{fb}; target: "
        f"{'one expert path per step' if t.target == 'single' else 'the union of the expert paths'}"
        f"{f', soft with sigma {t.target_sigma_m} m' if t.target_sigma_m > 0 else ', binary trace'}.",
        f"* Training: seed {t.seed}, batch {t.batch_size}, Adam lr {t.learning_rate}, mirror "
        f"augmentation {t.flip_augment}; {len(hist)} epochs up to the exported checkpoint (the "
        f"run may have gone on past it, see the workdir's history.json), {wall / 60:.1f} min on "
        f"this machine ({wall / max(1, len(hist)):.0f} s per epoch).",
        f"* Selected: epoch {epoch}, {rule}. Measured again at export against the conventional "
        f"planner's path (trajectory 0): validation loss {val['val_loss']:.5g} (reconstruction "
        f"{val['val_rec']:.5g}, KL {val['val_kl']:.4g}), reconstruction of maps decoded from the "
        f"prior {val['val_prior_rec']:.5g}, mean |difference| of two prior samples "
        f"{val['val_z_spread']:.4g}. Stored as float16, restored to float32.",
        "", "| epoch | train loss | train rec | train KL | val loss | val rec | val KL | val prior rec | z spread |",
        "|---|---|---|---|---|---|---|---|---|"]
    for h in hist:
        lines.append(f"| {h['epoch']} | {h['train_loss']:.5g} | {h['train_rec']:.5g} | {h['train_kl']:.4g} | "
                     f"{h['val_loss']:.5g} | {h['val_rec']:.5g} | {h['val_kl']:.4g} | "
                     f"{h['val_prior_rec']:.5g} | {h['val_z_spread']:.3g} |")
    lines += ["", "Generating config of the dataset:", "", "```json",
              json.dumps(gen, indent=1), "```"]
    files.write_text(os.path.join(path, "CARD.md"), "\n".join(lines) + "\n")
