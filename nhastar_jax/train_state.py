"""A training run's state as it is written to and read from disk: the parameters, batch
statistics, Adam's state, the step and the PRNG key as plain arrays (`checkpoint` restores a
training checkpoint through `disk_template`)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from nhastar_jax.config import Experiment


def _optimizer(exp: Experiment):
    return optax.adam(exp.train.learning_rate)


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


def _initial_state(params, stats, exp: Experiment) -> dict:
    return {"params": params, "stats": stats, "opt": _optimizer(exp).init(params),
            "step": jnp.zeros((), jnp.int32)}


def disk_template(graphdef, params, stats, exp: Experiment) -> dict:
    """The on-disk pytree of a training checkpoint, for restoring."""
    return _to_disk(_initial_state(params, stats, exp), jax.random.key(0))
