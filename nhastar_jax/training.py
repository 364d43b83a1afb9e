"""CVAE training: vmap-batched jitted train step, Orbax checkpoints, resume, model loading."""
from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
from flax import nnx

from nhastar_jax import cvae
from nhastar_jax.cvae import ModelConfig

FORMAT_VERSION = 1


class TrainingError(RuntimeError):
    """Training cannot go on (non-finite loss, bad data)."""


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt or does not match the expected architecture."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    model: ModelConfig = ModelConfig()
    learning_rate: float = 1e-3
    batch_size: int = 32
    epochs: int = 20
    seed: int = 0
    flip_augment: bool = True

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["model"] = self.model.to_dict()
        return d

    @staticmethod
    def from_dict(d: dict, where: str = "config") -> "TrainConfig":
        d = dict(d)
        d.pop("description", None)
        d.pop("log_every", None)     # written by the first release (training logs every epoch)
        known = {f.name for f in dataclasses.fields(TrainConfig)}
        if set(d) - known:
            raise ValueError(f"{where}: unknown keys {sorted(set(d) - known)}; known: {sorted(known)}")
        model = ModelConfig.from_dict({**ModelConfig().to_dict(), **d.pop("model", {})})
        cfg = TrainConfig(model=model, **d)
        if cfg.learning_rate <= 0 or cfg.batch_size < 1 or cfg.epochs < 1:
            raise ValueError(f"{where}: learning_rate, batch_size and epochs must be positive")
        return cfg


# ----------------------------------------------------------------------------- pure functions

def split_model(model: cvae.CVAE):
    return nnx.split(model, nnx.Param, nnx.BatchStat)


def make_train_step(graphdef, cfg: TrainConfig, tx: optax.GradientTransformation):
    """A jitted step over one batch; the loss is written per example and vmapped."""
    beta = cfg.model.beta

    def one(params, stats, c, xi, eps):
        model = nnx.merge(graphdef, params, stats)
        model.train()
        recon, mu, logvar = model(c, xi, eps)
        loss, rec, kl = cvae.example_loss(recon, xi, mu, logvar, beta, cfg.model.rec_reduction)
        return (loss, rec, kl), nnx.state(model, nnx.BatchStat)

    batched = jax.vmap(one, in_axes=(None, None, 0, 0, 0), out_axes=(0, None),
                       axis_name=cvae.BATCH_AXIS)

    def loss_fn(params, stats, c, xi, eps):
        (loss, rec, kl), new_stats = batched(params, stats, c, xi, eps)
        return loss.mean(), (new_stats, rec.mean(), kl.mean())

    @jax.jit
    def train_step(state, cond, target, key):
        k_eps, k_flip = jax.random.split(key)
        eps = jax.random.normal(k_eps, (cond.shape[0], cfg.model.latent_dim))
        c = jax.vmap(cvae.encode_condition_image)(cond)
        xi = jnp.asarray(target, jnp.float32)
        if cfg.flip_augment:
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

    return train_step


def make_eval_step(graphdef, cfg: TrainConfig):
    """Validation metrics with running batch statistics (eval mode), per example, vmapped.

    Returns sums over the batch of: the training loss and its two terms (z from the
    posterior), and the test-time error: L2 of the map decoded from z ~ N(0, I), which is what
    the planner uses and what selects the best checkpoint.
    """
    beta = cfg.model.beta

    def one(params, stats, cond, xi, eps):
        model = nnx.merge(graphdef, params, stats)
        model.eval()
        c = cvae.encode_condition_image(cond)
        recon, mu, logvar = model(c, xi, eps)
        loss, rec, kl = cvae.example_loss(recon, xi, mu, logvar, beta, cfg.model.rec_reduction)
        prior = model.generate(c, eps)
        return loss, rec, kl, jnp.mean((prior - xi) ** 2)

    @jax.jit
    def eval_step(params, stats, cond, target, key):
        eps = jax.random.normal(key, (cond.shape[0], cfg.model.latent_dim))
        loss, rec, kl, prior = jax.vmap(one, in_axes=(None, None, 0, 0, 0))(
            params, stats, cond, jnp.asarray(target, jnp.float32), eps)
        return loss.sum(), rec.sum(), kl.sum(), prior.sum()

    return eval_step


def make_sampler(graphdef, cfg: ModelConfig, num_samples: int):
    """Jitted test-time decoder: (params, stats, condition (H, W) uint8, key) -> (H, W) map.

    The distribution map is the mean of `num_samples` decodings with z ~ N(0, I); only the
    condition encoder and the decoder run.
    """
    def gen(params, stats, c, z):
        model = nnx.merge(graphdef, params, stats)
        model.eval()
        return model.generate(c, z)

    @jax.jit
    def sample(params, stats, condition, key):
        c = cvae.encode_condition_image(condition)
        z = jax.random.normal(key, (num_samples, cfg.latent_dim))
        return jax.vmap(gen, in_axes=(None, None, None, 0))(params, stats, c, z).mean(axis=0)

    return sample


# ----------------------------------------------------------------------------- checkpoints

def _abstract(tree):
    return jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, tree)


def save_checkpoint(path: str, state: dict, meta: dict) -> None:
    """Write an Orbax checkpoint of `state` plus a JSON sidecar (config, metrics) atomically."""
    path = os.path.abspath(path)
    tmp = path + ".tmp"
    if os.path.exists(tmp):
        shutil.rmtree(tmp)
    os.makedirs(tmp)
    ckptr = ocp.StandardCheckpointer()
    ckptr.save(os.path.join(tmp, "state"), jax.device_get(state))
    ckptr.wait_until_finished()
    with open(os.path.join(tmp, "meta.json"), "w") as f:
        json.dump({"format_version": FORMAT_VERSION, **meta}, f, indent=1)
    if os.path.exists(path):
        shutil.rmtree(path)
    os.replace(tmp, path)


def read_meta(path: str) -> dict:
    meta_path = os.path.join(path, "meta.json")
    if not os.path.isdir(path):
        raise CheckpointError(f"{path}: no checkpoint there (missing directory)")
    if not os.path.exists(meta_path) or not os.path.isdir(os.path.join(path, "state")):
        raise CheckpointError(f"{path}: not an nhastar_jax checkpoint (meta.json or state/ missing)")
    try:
        with open(meta_path) as f:
            meta = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path}: corrupt checkpoint metadata ({e})") from e
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format {meta.get('format_version')}, expected {FORMAT_VERSION}")
    return meta


def restore_checkpoint(path: str, target: dict) -> dict:
    """Restore a state pytree shaped like `target`; mismatches raise CheckpointError."""
    try:
        ckptr = ocp.StandardCheckpointer()
        restored = ckptr.restore(os.path.join(os.path.abspath(path), "state"), _abstract(target))
    except Exception as e:  # orbax raises many kinds (ValueError, KeyError, FileNotFoundError...)
        raise CheckpointError(f"{path}: cannot restore checkpoint into this architecture "
                              f"({type(e).__name__}: {str(e)[:300]})") from e
    got = jax.tree_util.tree_map(lambda a: (tuple(a.shape), str(a.dtype)), restored)
    want = jax.tree_util.tree_map(lambda a: (tuple(a.shape), str(a.dtype)), target)
    if got != want:
        raise CheckpointError(f"{path}: checkpoint arrays do not match the model's shapes")
    return restored


@dataclasses.dataclass
class LoadedModel:
    """An inference model: graph, parameters, batch statistics, its config and metadata."""
    graphdef: object
    params: object
    stats: object
    config: ModelConfig
    meta: dict

    def sampler(self, num_samples: int):
        return make_sampler(self.graphdef, self.config, num_samples)


def save_inference_model(path: str, params, stats, cfg: ModelConfig, meta: dict,
                         dtype=jnp.float16) -> None:
    """A small checkpoint for shipping: parameters and batch statistics only, cast to `dtype`."""
    cast = lambda t: jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), t)  # noqa: E731
    state = {"params": cast(nnx.to_pure_dict(params)), "stats": cast(nnx.to_pure_dict(stats))}
    save_checkpoint(path, state, {**meta, "kind": "inference", "dtype": jnp.dtype(dtype).name,
                                  "model": cfg.to_dict()})


def load_model(path: str, expect: ModelConfig | None = None) -> LoadedModel:
    """Restore an inference model (or the params of a training checkpoint) from `path`.

    Raises:
      CheckpointError: missing path, corrupt files, or an architecture that differs from
        `expect` (or from the arrays on disk).
    """
    meta = read_meta(path)
    try:
        cfg = ModelConfig.from_dict(meta["model"])
    except (KeyError, TypeError) as e:
        raise CheckpointError(f"{path}: metadata has no valid model config ({e})") from e
    if expect is not None and cfg != expect:
        raise CheckpointError(f"{path}: checkpoint architecture {cfg} does not match the "
                              f"expected {expect}")
    graphdef, params, stats = split_model(cvae.make_model(cfg))
    dtype = jnp.dtype(meta.get("dtype", "float32"))
    cast = lambda t: jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, dtype), t)  # noqa: E731
    if meta.get("kind") == "inference":
        target = {"params": cast(nnx.to_pure_dict(params)), "stats": cast(nnx.to_pure_dict(stats))}
        got = restore_checkpoint(path, target)
        p, s = got["params"], got["stats"]
    else:
        tx = optax.adam(1e-3)
        target = _to_disk({"params": params, "stats": stats, "opt": tx.init(params),
                           "step": jnp.zeros((), jnp.int32)}, jax.random.key(0))
        got = restore_checkpoint(path, target)
        p, s = got["params"], got["stats"]
    f32 = lambda t: jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), t)  # noqa: E731
    nnx.replace_by_pure_dict(params, f32(p))
    nnx.replace_by_pure_dict(stats, f32(s))
    return LoadedModel(graphdef, params, stats, cfg, meta)


# ----------------------------------------------------------------------------- the loop

def _epoch_order(seed: int, epoch: int, n: int) -> np.ndarray:
    return np.random.default_rng([seed, epoch]).permutation(n)


def train_and_evaluate(cfg: TrainConfig, data: dict, workdir: str, resume: bool = False,
                       progress_factory=None, log=print) -> dict:
    """Train on the dataset's train split, validate on its val split, checkpoint into workdir.

    `workdir/latest` holds the full training state after every epoch, `workdir/best` the one
    with the lowest validation error of maps decoded from the prior (the test-time use); `workdir/history.json` and `workdir/loss.png` the curves.
    With `resume`, training continues from `workdir/latest` and reaches the same result as an
    uninterrupted run (data order and noise are functions of (seed, epoch, step)).

    Raises:
      TrainingError: a non-finite loss (the last good checkpoint is kept).
    """
    os.makedirs(workdir, exist_ok=True)
    split = data["split"]
    tr = np.flatnonzero(split == 0)
    va = np.flatnonzero(split == 1)
    if len(tr) == 0:
        raise TrainingError("the dataset has no training examples (split == 0)")
    cond, targ = data["condition"], data["target"]
    if cond.shape[1:] != (cfg.model.height, cfg.model.width):
        raise TrainingError(f"dataset images are {cond.shape[1:]}, the model expects "
                            f"{(cfg.model.height, cfg.model.width)}")
    model = cvae.make_model(cfg.model, cfg.seed)
    graphdef, params, stats = split_model(model)
    tx = optax.adam(cfg.learning_rate)
    opt_tree = jax.tree_util.tree_structure(tx.init(params))
    jstate = {"params": params, "stats": stats, "opt": tx.init(params),
              "step": jnp.zeros((), jnp.int32)}
    base_key = jax.random.key(cfg.seed)
    history, start_epoch, best = [], 0, math.inf
    latest, best_dir = os.path.join(workdir, "latest"), os.path.join(workdir, "best")
    if resume:
        meta = read_meta(latest)
        if meta.get("train_config") != cfg.to_dict():
            raise CheckpointError(f"{latest}: was trained with a different config; resume "
                                  f"needs the same --config/--seed")
        got = restore_checkpoint(latest, _to_disk(jstate, base_key))
        jstate = _from_disk(got, params, stats, opt_tree)
        base_key = jax.random.wrap_key_data(jnp.asarray(got["key"]))
        history, start_epoch, best = meta["history"], meta["epoch"] + 1, meta["best_val_prior_l2"]
        log(f"resumed from {latest} at epoch {start_epoch}")
    train_step = make_train_step(graphdef, cfg, tx)
    eval_step = make_eval_step(graphdef, cfg)
    bs = cfg.batch_size
    steps_per_epoch = max(1, len(tr) // bs)
    result = {}
    for epoch in range(start_epoch, cfg.epochs):
        t0 = time.perf_counter()
        order = tr[_epoch_order(cfg.seed, epoch, len(tr))]
        bar = progress_factory(steps_per_epoch, f"epoch {epoch + 1}/{cfg.epochs}") if progress_factory else None
        sums = np.zeros(3)
        for i in range(steps_per_epoch):
            idx = np.sort(order[i * bs:(i + 1) * bs])
            key = jax.random.fold_in(jax.random.fold_in(base_key, epoch), i)
            new_state, m = train_step(jstate, cond[idx], targ[idx], key)
            m = {k: float(v) for k, v in m.items()}
            if not all(math.isfinite(v) for v in m.values()):
                raise TrainingError(f"non-finite loss at epoch {epoch + 1}, step {i + 1} ({m}); "
                                    f"stopped, last good checkpoint kept in {latest}")
            jstate = new_state
            sums += [m["loss"], m["rec"], m["kl"]]
            if bar:
                bar.update(1, loss=m["loss"])
        train_m = sums / steps_per_epoch
        val_m = np.zeros(4)
        if len(va):
            vkey = jax.random.fold_in(base_key, 10 ** 6)
            for j in range(0, len(va), bs):
                idx = va[j:j + bs]
                val_m += np.array([float(v) for v in eval_step(jstate["params"], jstate["stats"],
                                                                cond[idx], targ[idx], vkey)])
            val_m /= len(va)
        else:
            val_m = np.r_[train_m, train_m[1]]
        ep_time = time.perf_counter() - t0
        row = {"epoch": epoch + 1, "train_loss": train_m[0], "train_rec": train_m[1],
               "train_kl": train_m[2], "val_loss": val_m[0], "val_rec": val_m[1],
               "val_kl": val_m[2], "val_prior_l2": val_m[3], "epoch_time_s": ep_time}
        history.append(row)
        log(f"epoch {epoch + 1}: train {train_m[0]:.5g} (rec {train_m[1]:.5g}, kl {train_m[2]:.4g}) "
            f"val {val_m[0]:.5g} (rec {val_m[1]:.5g}, kl {val_m[2]:.4g}; prior-sample L2 "
            f"{val_m[3]:.5g})  {ep_time:.1f}s")
        full = _to_disk(jstate, base_key)
        # Select on the test-time error: the recognition encoder's KL in eval mode is unstable
        # (its batch statistics lag) and it plays no part at test time.
        is_best = val_m[3] < best
        best = min(best, val_m[3])
        meta = {"kind": "train", "train_config": cfg.to_dict(), "model": cfg.model.to_dict(),
                "epoch": epoch, "history": history, "best_val_prior_l2": best,
                "dataset": data.get("metadata", {}).get("config_key")}
        save_checkpoint(latest, full, meta)
        if is_best:
            save_checkpoint(best_dir, full, meta)
        _write_history(workdir, history)
        result = {"params": jstate["params"], "stats": jstate["stats"], "history": history,
                  "graphdef": graphdef}
    if not result:
        result = {"params": jstate["params"], "stats": jstate["stats"], "history": history,
                  "graphdef": graphdef}
    return result


def _to_disk(jstate: dict, key) -> dict:
    """Training state as plain arrays: pure dicts for NNX state, a leaf list for Adam."""
    return {"params": nnx.to_pure_dict(jstate["params"]), "stats": nnx.to_pure_dict(jstate["stats"]),
            "opt": jax.tree_util.tree_leaves(jstate["opt"]), "step": jstate["step"],
            "key": jax.random.key_data(key)}


def _from_disk(d: dict, params, stats, opt_tree) -> dict:
    p, s = nnx.clone(params), nnx.clone(stats)
    nnx.replace_by_pure_dict(p, d["params"])
    nnx.replace_by_pure_dict(s, d["stats"])
    return {"params": p, "stats": s, "opt": jax.tree_util.tree_unflatten(opt_tree, list(d["opt"])),
            "step": jnp.asarray(d["step"])}


def _write_history(workdir: str, history: list) -> None:
    with open(os.path.join(workdir, "history.json"), "w") as f:
        json.dump(history, f, indent=1)
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        ep = [h["epoch"] for h in history]
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
        for k, ax in zip(("rec", "kl"), axes):
            ax.plot(ep, [h[f"train_{k}"] for h in history], "o-", label="train")
            ax.plot(ep, [h[f"val_{k}"] for h in history], "s-", label="validation")
            ax.set_xlabel("epoch")
            ax.set_title({"rec": "L2 reconstruction", "kl": "KL divergence"}[k])
            ax.legend()
        fig.tight_layout()
        fig.savefig(os.path.join(workdir, "loss.png"), dpi=110)
        plt.close(fig)
    except Exception:  # plotting is a convenience; the JSON history is the record
        pass
