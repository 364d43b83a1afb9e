"""CVAE training: vmap-batched jitted train step, Orbax checkpoints, resume and export.

`train_and_evaluate` trains on a dataset's train split and validates on its val split;
`workdir/latest` holds the full state after every epoch and `workdir/best` the epoch with the
lowest validation loss (`SELECT_METRIC`; the history also records the error of maps decoded
from the prior, the test-time use). Data order and noise
are functions of (seed, epoch, step), so a resumed run reaches the same parameters as an
uninterrupted one, and `--epochs` may grow on resume.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx
from jax.sharding import NamedSharding, PartitionSpec

from nhastar_jax import checkpoint, cvae, files, schema
from nhastar_jax.train_state import _from_disk, _initial_state, _optimizer, _to_disk, disk_template  # noqa: F401
from nhastar_jax import dataset as dataset_lib
from nhastar_jax import config as config_lib
from nhastar_jax.checkpoint import CheckpointError, split_model
from nhastar_jax.config import Experiment

#: Sections of the experiment a resumed run may change: more epochs, another description, and
#: the guidance knobs (which play no part in training).
RESUMABLE_CHANGES = ("description", "train.epochs") + tuple(
    f"guidance.{f.name}" for f in dataclasses.fields(config_lib.GuidanceConfig))


class TrainingError(RuntimeError):
    """Training cannot go on (non-finite loss, bad data)."""


# ----------------------------------------------------------------------------- pure functions

def _prepare_target(xi, exp: Experiment):
    """uint8 (H, W) trace -> the float target on the map grid (soft if configured)."""
    return cvae.soft_target(xi, exp.train.target_sigma_m / exp.lot.resolution_m)


def data_mesh(devices=None) -> jax.sharding.Mesh:
    """A 1-D mesh ("data") over the given devices (default: every visible one)."""
    devs = jax.devices() if devices is None else list(devices)
    return jax.sharding.Mesh(np.asarray(devs), (DATA_AXIS,))


def shard_batch(mesh: jax.sharding.Mesh, x):
    """Put a host batch on the mesh, split along its first axis (whole on every device if the
    batch does not divide evenly)."""
    spec = PartitionSpec(DATA_AXIS) if x.shape[0] % mesh.size == 0 else PartitionSpec()
    return jax.device_put(x, NamedSharding(mesh, spec))


def replicate(mesh: jax.sharding.Mesh, tree):
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec()))


def make_train_step(graphdef, exp: Experiment, tx: optax.GradientTransformation,
                    mesh: jax.sharding.Mesh | None = None):
    """A jitted step over one batch; the loss is written per example and vmapped.

    With `mesh`, data-parallel: the state is replicated and each batch split over the mesh
    (see `shard_batch`); XLA partitions the vmapped step, so BatchNorm's statistics and the
    loss are still over the whole batch and the step computes what it computes on one device.
    """
    m = exp.model

    def one(params, stats, c, xi, eps):
        model = nnx.merge(graphdef, params, stats)
        model.train()
        logits, mu, logvar = model(c, xi, eps)
        loss, rec, kl = cvae.example_loss(logits, cvae.target_on_output(xi, m), mu, logvar, m)
        return (loss, rec, kl), nnx.state(model, nnx.BatchStat)

    batched = jax.vmap(one, in_axes=(None, None, 0, 0, 0), out_axes=(0, None),
                       axis_name=cvae.BATCH_AXIS)

    def loss_fn(params, stats, c, xi, eps):
        (loss, rec, kl), new_stats = batched(params, stats, c, xi, eps)
        return loss.mean(), (new_stats, rec.mean(), kl.mean())

    def train_step(state, cond, target, key):
        k_eps, k_flip = jax.random.split(key)
        eps = jax.random.normal(k_eps, (cond.shape[0], m.latent_dim))
        c = jax.vmap(cvae.encode_condition_image)(cond)
        xi = jax.vmap(lambda t: _prepare_target(t, exp))(target)
        if exp.train.flip_augment:
            # The lot is mirror-symmetric across x = W/2: a mirrored scenario (headings
            # pi - theta, arrows mirrored with it) is another valid scenario with mirrored paths.
            flip = jax.random.bernoulli(k_flip, 0.5, (cond.shape[0],))
            c = jnp.where(flip[:, None, None, None], c[:, :, ::-1], c)
            xi = jnp.where(flip[:, None, None], xi[:, :, ::-1], xi)
        (loss, (stats, rec, kl)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state["params"], state["stats"], c, xi, eps)
        updates, opt_state = tx.update(grads, state["opt"], state["params"])
        params = optax.apply_updates(state["params"], updates)
        new = {"params": params, "stats": stats, "opt": opt_state, "step": state["step"] + 1}
        return new, {"loss": loss, "rec": rec, "kl": kl}

    if mesh is None:
        return jax.jit(train_step)
    repl = NamedSharding(mesh, PartitionSpec())
    return jax.jit(train_step, out_shardings=(repl, repl))


def make_eval_step(graphdef, exp: Experiment):
    """Validation metrics with running batch statistics (eval mode), per example, vmapped.

    Returns sums over the batch of: the training loss (it selects the checkpoint) and its ELBO
    terms (z from the posterior), the reconstruction term of the map decoded from z ~ p(z)
    (the test-time use), and the spread of that map over two prior samples (mean absolute
    difference: 0 when the decoder ignores z).
    """
    m = exp.model

    def one(params, stats, cond, xi, eps):
        model = nnx.merge(graphdef, params, stats)
        model.eval()
        c = cvae.encode_condition_image(cond)
        # one encoding for both decodings
        code = model.condition_code(c)
        mu, logvar = model.posterior(c, xi)
        logits = model.decoder(code, mu + jnp.exp(0.5 * logvar) * eps[0])
        target = cvae.target_on_output(xi, m)
        loss, rec, kl = cvae.example_loss(logits, target, mu, logvar, m)
        prior_logits = jax.vmap(lambda z: model.decoder(code, z))(eps)
        prior_rec = cvae.reconstruction(prior_logits[0], target, m)
        probs = jax.nn.sigmoid(prior_logits)
        return loss, rec, kl, prior_rec, jnp.mean(jnp.abs(probs[0] - probs[1]))

    @jax.jit
    def eval_step(params, stats, cond, target, key):
        eps = jax.random.normal(key, (cond.shape[0], 2, m.latent_dim))
        xi = jax.vmap(lambda t: _prepare_target(t, exp))(target)
        out = jax.vmap(one, in_axes=(None, None, 0, 0, 0))(params, stats, cond, xi, eps)
        return tuple(v.sum() for v in out)

    return eval_step


EVAL_METRICS = ("val_loss", "val_rec", "val_kl", "val_prior_rec", "val_z_spread")


def evaluate_split(graphdef, params, stats, exp: Experiment, cond, target, idx, key,
                   eval_step=None) -> dict:
    """Mean validation metrics over examples `idx` (batched like training); `target` holds
    the traces to compare with (the conventional planner's path, trajectory 0). Pass the
    `make_eval_step` of a training run as `eval_step` to compile it once, not every epoch."""
    eval_step = eval_step or make_eval_step(graphdef, exp)
    tot = np.zeros(len(EVAL_METRICS))
    bs = exp.train.batch_size
    for j in range(0, len(idx), bs):
        sel = idx[j:j + bs]
        tot += np.array([float(v) for v in eval_step(params, stats, cond[sel], target[sel], key)])
    tot /= max(1, len(idx))
    return dict(zip(EVAL_METRICS, tot.tolist()))


def training_targets(data: dict, exp: Experiment) -> tuple[np.ndarray, np.ndarray]:
    """(traces, counts): the per-trajectory traces (N, T, H, W) for "single" targets, or the
    dataset's union image as the one trajectory for "union"."""
    if exp.train.target == "union":
        return data["target"][:, None], np.ones(len(data["target"]), np.int64)
    return dataset_lib.trajectory_images(data)


def batch_targets(traces, counts, idx, rng: np.random.Generator) -> np.ndarray:
    """One trajectory per example, drawn uniformly among the scenario's paths."""
    j = np.floor(rng.random(len(idx)) * counts[idx]).astype(np.int64)
    return traces[idx, j]


# ----------------------------------------------------------------------------- configs

def experiment_for_data(exp: Experiment, data_meta: dict, where: str = "dataset") -> Experiment:
    """The experiment a model trained on this dataset carries: the dataset's own generating
    sections (vehicle, lot, planner, dataset) with the model, training and guidance of `exp`."""
    try:
        gen = config_lib.from_dict(data_meta["experiment"], f"{where}: metadata experiment")
    except KeyError as e:
        raise TrainingError(f"{where}: no generating experiment in its metadata (made by an "
                            f"older version; regenerate it with scripts/make_dataset.py)") from e
    return dataclasses.replace(gen, description=exp.description, model=exp.model, train=exp.train,
                               guidance=exp.guidance)


def check_resumable(saved: dict, exp: Experiment, saved_data_key, data_key, where: str) -> None:
    """Refuse a resume that would change what was already trained, naming the fields.

    Fields the saved run's code did not have yet count as their defaults (what it ran with).
    """
    try:
        saved = config_lib.from_dict(saved, where).to_dict()
    except schema.ConfigError:
        pass                                     # not a readable experiment: diff it raw
    changed = [f for f in schema.diff(saved, exp.to_dict()) if f not in RESUMABLE_CHANGES]
    if changed:
        raise CheckpointError(f"{where}: cannot resume: {', '.join(changed)} differ from the run "
                              f"being resumed (only train.epochs may change); use another --workdir")
    if saved_data_key != data_key:
        raise CheckpointError(f"{where}: cannot resume: it was trained on dataset {saved_data_key}, "
                              f"--data is {data_key}")


# ----------------------------------------------------------------------------- the loop

#: The mesh axis a batch is split along in data-parallel training.
DATA_AXIS = "data"

#: The checkpoint kept in WORKDIR/best: lowest validation loss (the training objective in eval
#: mode: the negative ELBO, plus the hybrid term if the model has one).
SELECT_METRIC = "val_loss"


def _epoch_order(seed: int, epoch: int, n: int) -> np.ndarray:
    return np.random.default_rng([seed, epoch]).permutation(n)


def check_splits(data: dict, where: str = "dataset") -> None:
    """Refuse a dataset without training or validation examples (the checkpoint is chosen on
    the validation loss, and a card reports it): one line naming the file."""
    split = np.asarray(data["split"])
    counts = {name: int(np.sum(split == k)) for k, name in enumerate(("train", "val", "test"))}
    for name in ("train", "val"):
        if counts[name] == 0:
            raise TrainingError(f"{where}: split: no {name} scenarios ({counts['train']} train, {counts['val']} val, "
                                f"{counts['test']} test of {len(split)}); make a larger dataset or raise "
                                f"dataset.val_fraction")


def train_and_evaluate(exp: Experiment, data: dict, workdir: str, resume: bool = False,
                       progress: bool = True, log=print, devices=None) -> dict:
    """Train `exp.model` on the dataset's train split, validate on its val split.

    Each batch is split over `devices` (default: all visible ones; see `make_train_step`).

    Returns a dict with the final params, stats, graphdef and the history.

    Raises:
      TrainingError: no training examples, wrong image size or a non-finite loss (the last
        good checkpoint is kept).
      CheckpointError: a resume that would change what was trained.
    """
    from tqdm.auto import tqdm
    check_splits(data)
    split = data["split"]
    tr, va = np.flatnonzero(split == 0), np.flatnonzero(split == 1)
    cond = data["condition"]
    m, t = exp.model, exp.train
    if cond.shape[1:] != (m.height, m.width):
        raise TrainingError(f"dataset images are {cond.shape[1:]}, the model expects {(m.height, m.width)}")
    data_key = data["metadata"].get("config_key")
    traces, counts = training_targets(data, exp)
    val_targets = traces[:, 0]
    graphdef, params, stats = split_model(cvae.make_model(m, t.seed))
    tx = _optimizer(exp)
    mesh = data_mesh(devices)
    if t.batch_size % mesh.size:
        raise TrainingError(f"train.batch_size {t.batch_size} does not split evenly over "
                            f"{mesh.size} devices")
    jstate = _initial_state(params, stats, exp)
    opt_tree = jax.tree_util.tree_structure(jstate["opt"])
    base_key = jax.random.key(t.seed)
    history, start_epoch, best = [], 0, math.inf
    latest, best_dir = os.path.join(workdir, "latest"), os.path.join(workdir, "best")
    if resume:
        meta = checkpoint.read_meta(latest)
        check_resumable(meta.get("experiment", {}), exp, meta.get("dataset"), data_key, latest)
        got = checkpoint.restore_state(latest, _to_disk(jstate, base_key))
        jstate = _from_disk(got, params, stats, opt_tree)
        base_key = jax.random.wrap_key_data(jnp.asarray(got["key"]))
        history, start_epoch, best = meta["history"], meta["epoch"] + 1, meta["best_" + SELECT_METRIC]
        log(f"resumed from {latest} after epoch {start_epoch}")
    os.makedirs(workdir, exist_ok=True)
    jstate = replicate(mesh, jstate)
    train_step = make_train_step(graphdef, exp, tx, mesh)
    eval_step = make_eval_step(graphdef, exp)
    bs = t.batch_size
    steps_per_epoch = max(1, len(tr) // bs)
    for epoch in range(start_epoch, t.epochs):
        t0 = time.perf_counter()
        order = tr[_epoch_order(t.seed, epoch, len(tr))]
        sums = np.zeros(3)
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{t.epochs}", disable=not progress,
                   leave=False)
        for i in bar:
            idx = np.sort(order[i * bs:(i + 1) * bs])
            key = jax.random.fold_in(jax.random.fold_in(base_key, epoch), i)
            rng = np.random.default_rng([t.seed, epoch, i])
            new_state, mt = train_step(jstate, shard_batch(mesh, cond[idx]),
                                       shard_batch(mesh, batch_targets(traces, counts, idx, rng)), key)
            mt = {k: float(v) for k, v in mt.items()}
            if not all(math.isfinite(v) for v in mt.values()):
                raise TrainingError(f"non-finite loss at epoch {epoch + 1}, step {i + 1} ({mt}); "
                                    f"stopped, last good checkpoint kept in {latest}")
            jstate = new_state
            sums += [mt["loss"], mt["rec"], mt["kl"]]
            bar.set_postfix(loss=f"{mt['loss']:.4g}")
        train_m = sums / steps_per_epoch
        if len(va):
            val = evaluate_split(graphdef, jstate["params"], jstate["stats"], exp, cond, val_targets, va,
                                 jax.random.fold_in(base_key, 10 ** 6), eval_step)
        else:
            val = {"val_loss": train_m[0], "val_rec": train_m[1], "val_kl": train_m[2],
                   "val_prior_rec": math.nan, "val_z_spread": math.nan}
        row = {"epoch": epoch + 1, "train_loss": train_m[0], "train_rec": train_m[1],
               "train_kl": train_m[2], **val, "epoch_time_s": time.perf_counter() - t0}
        history.append(row)
        log(f"epoch {epoch + 1}: train {train_m[0]:.5g} (rec {train_m[1]:.5g}, kl {train_m[2]:.4g}) "
            f"val {val['val_loss']:.5g} (rec {val['val_rec']:.5g}, kl {val['val_kl']:.4g}; prior "
            f"rec {val['val_prior_rec']:.5g}, z spread {val['val_z_spread']:.3g})  "
            f"{row['epoch_time_s']:.1f}s")
        is_best = val[SELECT_METRIC] < best
        best = min(best, val[SELECT_METRIC])
        meta = {"kind": "train", "experiment": exp.to_dict(), "epoch": epoch, "history": history,
                "best_" + SELECT_METRIC: best, "dataset": data_key}
        full = _to_disk(jstate, base_key)
        checkpoint.save_checkpoint(latest, full, meta)
        if is_best:
            checkpoint.save_checkpoint(best_dir, full, {**meta, "selected_epoch": epoch + 1})
        write_history(workdir, history)
    return {"params": jstate["params"], "stats": jstate["stats"], "history": history,
            "graphdef": graphdef}


def write_history(workdir: str, history: list) -> None:
    """history.json and loss.png (train and validation curves) in `workdir`."""
    files.write_json(os.path.join(workdir, "history.json"), history)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ep = [h["epoch"] for h in history]
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.5))
    for k, ax in zip(("rec", "kl"), axes):
        ax.plot(ep, [h[f"train_{k}"] for h in history], "o-", label="train")
        ax.plot(ep, [h[f"val_{k}"] for h in history], "s-", label="validation (eval mode)")
        ax.set_yscale("log")
        ax.set_title({"rec": "reconstruction", "kl": "KL divergence"}[k])
    axes[2].plot(ep, [h["val_prior_rec"] for h in history], "s-", c="tab:green",
                 label="decoded from z ~ p(z | c)")
    axes[2].plot(ep, [h["val_rec"] for h in history], "o-", c="tab:gray",
                 label="decoded from z ~ q(z | c, xi)")
    axes[2].set_title("validation reconstruction term")
    axes[2].legend()
    for ax in axes:
        ax.set_xlabel("epoch")
    axes[0].legend()
    files.save_figure(fig, os.path.join(workdir, "loss.png"))
