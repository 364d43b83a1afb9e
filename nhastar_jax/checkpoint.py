"""Orbax checkpoints with a JSON sidecar: atomic writes, checksums, and strict loading.

A checkpoint directory holds `state/` (Orbax) and `meta.json`: the format version, the kind
(`train` or `inference`), the full experiment config it was trained with, the dataset key, the
tuned guidance knobs and a SHA-256 of every file under `state/`. Loading verifies the
checksums before Orbax reads a byte, so an overwritten or truncated file is refused with one
clear line, and checks that every restored array is finite.
"""
from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from flax import nnx

from nhastar_jax import config as config_lib
from nhastar_jax import cvae, files, schema
from nhastar_jax.config import Experiment, GuidanceConfig, ModelConfig

FORMAT_VERSION = 2


class CheckpointError(schema.ConfigError):
    """A checkpoint is missing, corrupt or does not match the expected architecture."""


def _state_files(state_dir: str) -> list[str]:
    out = []
    for root, _, names in os.walk(state_dir):
        out += [os.path.relpath(os.path.join(root, n), state_dir) for n in names]
    return sorted(out)


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def is_checkpoint(path: str) -> bool:
    """Whether `path` is a folder this module wrote (meta.json and state/, nothing else)."""
    return (os.path.isdir(path) and os.path.isfile(os.path.join(path, "meta.json"))
            and os.path.isdir(os.path.join(path, "state"))
            and set(os.listdir(path)) <= {"meta.json", "state", "CARD.md"})


def check_replaceable(path: str, what: str = "checkpoint") -> None:
    """Refuse to write a checkpoint over anything but nothing, an empty folder or an earlier
    checkpoint: a folder of the user's is never moved aside or deleted.

    Raises:
      CheckpointError: `path` is a file, or a non-empty folder that is not a checkpoint.
    """
    if not os.path.exists(path) or is_checkpoint(path):
        return
    if not os.path.isdir(path):
        raise CheckpointError(f"{path}: {what} path is a file, not a checkpoint folder; refusing to replace it")
    if os.listdir(path):
        raise CheckpointError(f"{path}: {what} path is a non-empty folder that is not a checkpoint; "
                              f"refusing to replace it (give a new or empty folder)")


def save_checkpoint(path: str, state: dict, meta: dict) -> None:
    """Write an Orbax checkpoint of `state` plus meta.json (with checksums), atomically;
    `path` may hold nothing, an empty folder or an earlier checkpoint (`check_replaceable`)."""
    check_replaceable(path)
    path = os.path.abspath(path)
    tmp = path + f".tmp{os.getpid()}"
    try:
        if os.path.exists(tmp):
            shutil.rmtree(tmp)
        os.makedirs(tmp)
        ckptr = ocp.StandardCheckpointer()
        ckptr.save(os.path.join(tmp, "state"), jax.device_get(state))
        ckptr.wait_until_finished()
        state_dir = os.path.join(tmp, "state")
        sums = {f: _sha256(os.path.join(state_dir, f)) for f in _state_files(state_dir)}
        files.write_json(os.path.join(tmp, "meta.json"),
                         {"format_version": FORMAT_VERSION, **meta, "checksums": sums})
        old = path + f".old{os.getpid()}"
        if os.path.exists(path):
            os.replace(path, old)
        os.replace(tmp, path)
        if os.path.exists(old):
            shutil.rmtree(old)
    except OSError as e:
        raise CheckpointError(f"{path}: cannot write checkpoint ({e.strerror or e})") from e
    finally:
        if os.path.exists(tmp):
            shutil.rmtree(tmp, ignore_errors=True)


def read_meta(path: str) -> dict:
    """meta.json of a checkpoint, after checking that the state files match their checksums."""
    meta_path = os.path.join(path, "meta.json")
    state_dir = os.path.join(path, "state")
    if not os.path.isdir(path):
        raise CheckpointError(f"{path}: no checkpoint there (missing directory)")
    if not os.path.exists(meta_path) or not os.path.isdir(state_dir):
        raise CheckpointError(f"{path}: not an nhastar_jax checkpoint (meta.json or state/ missing)")
    meta = schema.read_json(meta_path, CheckpointError, "checkpoint metadata")
    if not isinstance(meta, dict) or meta.get("format_version") != FORMAT_VERSION:
        got = meta.get("format_version") if isinstance(meta, dict) else None
        raise CheckpointError(f"{path}: checkpoint format {got}, expected {FORMAT_VERSION}")
    sums = meta.get("checksums")
    if not isinstance(sums, dict) or not sums:
        raise CheckpointError(f"{path}: meta.json has no checksums")
    present = _state_files(state_dir)
    missing = sorted(set(sums) - set(present))
    if missing:
        raise CheckpointError(f"{path}: corrupt checkpoint: state/{missing[0]} is missing")
    for name, want in sums.items():
        if _sha256(os.path.join(state_dir, name)) != want:
            raise CheckpointError(f"{path}: corrupt checkpoint: state/{name} does not match its "
                                  f"checksum (overwritten or truncated)")
    return meta


def _abstract(tree):
    return jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, tree)


def restore_state(path: str, target: dict) -> dict:
    """Restore a state pytree shaped like `target` (checksums verified by `read_meta` first)."""
    try:
        restored = ocp.StandardCheckpointer().restore(os.path.join(os.path.abspath(path), "state"),
                                                      _abstract(target))
    except Exception as e:  # orbax raises many kinds (ValueError, KeyError, FileNotFoundError...)
        raise CheckpointError(f"{path}: the checkpoint's arrays do not fit this architecture "
                              f"({type(e).__name__})") from e
    got = jax.tree_util.tree_map(lambda a: (tuple(a.shape), str(a.dtype)), restored)
    want = jax.tree_util.tree_map(lambda a: (tuple(a.shape), str(a.dtype)), target)
    if got != want:
        raise CheckpointError(f"{path}: the checkpoint's arrays do not match the model's shapes")
    # in NumPy: an eager jnp op per array shape would compile once per shape (~2 s per model)
    bad = [k for k, a in jax.tree_util.tree_flatten_with_path(restored)[0]
           if jnp.issubdtype(a.dtype, jnp.floating) and not bool(np.isfinite(np.asarray(a, np.float32)).all())]
    if bad:
        raise CheckpointError(f"{path}: the checkpoint holds non-finite values "
                              f"({jax.tree_util.keystr(bad[0])})")
    return restored


@dataclasses.dataclass
class LoadedModel:
    """An inference model: graph, parameters, batch statistics, configs and metadata."""
    graphdef: object
    params: object
    stats: object
    config: ModelConfig
    experiment: Experiment | None
    guidance: GuidanceConfig
    meta: dict


def split_model(model: cvae.CVAE):
    return nnx.split(model, nnx.Param, nnx.BatchStat)


def save_inference_model(path: str, params, stats, experiment: Experiment, meta: dict,
                         guidance: GuidanceConfig | None = None, dtype=jnp.float16) -> None:
    """A small checkpoint for shipping: parameters and batch statistics only, cast to `dtype`."""
    cast = lambda t: jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), t)  # noqa: E731
    state = {"params": cast(nnx.to_pure_dict(params)), "stats": cast(nnx.to_pure_dict(stats))}
    save_checkpoint(path, state, {**meta, "kind": "inference", "dtype": jnp.dtype(dtype).name,
                                  "experiment": experiment.to_dict(),
                                  "guidance": schema.to_dict(guidance or experiment.guidance)})


def experiment_of(path: str, meta: dict) -> Experiment:
    try:
        return config_lib.from_dict(meta["experiment"], f"{path}/meta.json: experiment")
    except KeyError as e:
        raise CheckpointError(f"{path}: metadata has no experiment config") from e
    except schema.ConfigError as e:
        raise CheckpointError(str(e)) from e


def load_model(path: str, expect: ModelConfig | None = None) -> LoadedModel:
    """Restore an inference model (or the parameters of a training checkpoint) from `path`.

    Raises:
      CheckpointError: missing path, corrupt or non-finite files, or an architecture that
        differs from `expect` (or from the arrays on disk).
    """
    meta = read_meta(path)
    exp = experiment_of(path, meta)
    cfg = exp.model
    if expect is not None and cfg != expect:
        raise CheckpointError(f"{path}: checkpoint architecture differs from the expected one in "
                              f"{schema.diff(schema.to_dict(cfg), schema.to_dict(expect))}")
    # an abstract model (shapes only): Flax's eager initialisers would compile op by op
    # (~8 s for the full-size model) values that the checkpoint's replace at once
    graphdef, params, stats = split_model(nnx.eval_shape(lambda: cvae.make_model(cfg)))
    if meta.get("kind") == "inference":
        if meta.get("dtype", "float32") not in ("float16", "bfloat16", "float32"):
            raise CheckpointError(f"{path}/meta.json: field 'dtype' must be float16, bfloat16 or float32, "
                                  f"got {str(meta.get('dtype'))[:40]!r}")
        dtype = jnp.dtype(meta.get("dtype", "float32"))
        like = lambda t: jax.tree_util.tree_map(lambda a: jax.ShapeDtypeStruct(a.shape, dtype), t)  # noqa: E731
        got = restore_state(path, {"params": like(nnx.to_pure_dict(params)),
                                   "stats": like(nnx.to_pure_dict(stats))})
    elif meta.get("kind") == "train":
        from nhastar_jax import train_state
        got = restore_state(path, jax.eval_shape(
            lambda p, s: train_state.disk_template(graphdef, p, s, exp), params, stats))
    else:
        raise CheckpointError(f"{path}: unknown checkpoint kind {meta.get('kind')!r}")
    f32 = lambda t: jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a, np.float32)), t)  # noqa: E731
    nnx.replace_by_pure_dict(params, f32(got["params"]))
    nnx.replace_by_pure_dict(stats, f32(got["stats"]))
    gd = meta.get("guidance")
    guidance = schema.build(GuidanceConfig, gd, f"{path}/meta.json: guidance", CheckpointError) \
        if gd is not None else exp.guidance
    return LoadedModel(graphdef, params, stats, cfg, exp, guidance, meta)


def model_digest(params) -> str:
    """Hash of a model's parameter values (distinguishes shipped models in reports)."""
    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(nnx.to_pure_dict(params)):
        h.update(np.asarray(leaf, np.float32).tobytes())
    return h.hexdigest()[:16]


def write_meta(path: str, meta: dict) -> None:
    """Rewrite meta.json in place (atomically), keeping format version and checksums."""
    old = read_meta(path)
    files.write_json(os.path.join(path, "meta.json"),
                     {**meta, "format_version": FORMAT_VERSION, "checksums": old["checksums"]})


def store_guidance(path: str, knobs: dict) -> None:
    """Store tuned guidance knobs with a checkpoint: meta.json's `guidance` (what it plans
    with) and its experiment record's (training never reads them), so the config file that
    reproduces the model holds them too (`tests/test_levels.py`)."""
    meta = read_meta(path)
    write_meta(path, {**meta, "guidance": knobs, "experiment": {**meta["experiment"], "guidance": knobs}})


__all__ = ["CheckpointError", "check_replaceable", "is_checkpoint", "save_checkpoint", "read_meta", "restore_state", "LoadedModel",
           "save_inference_model", "load_model", "split_model", "store_guidance", "write_meta"]
