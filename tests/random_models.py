"""A CVAE with random weights, made fast: tests that need a full-size model but not Flax's
initialisers (which compile op by op, ~8-11 s for the 150 x 250 model) use it."""
import jax
import numpy as np
from flax import nnx

from nhastar_jax import checkpoint, cvae


def random_model(cfg, seed):
    """(graphdef, params, stats) of a CVAE with random weights and random BatchNorm statistics
    and affine parameters (so folding is tested with something other than the identity); drawn
    in NumPy on the abstract model, which is much faster than Flax's eager initialisers."""
    rng = np.random.default_rng(seed)
    gd, params, stats = checkpoint.split_model(nnx.eval_shape(lambda: cvae.make_model(cfg)))

    def draw(path, a):
        name = str(path[-1].key if hasattr(path[-1], "key") else path[-1])
        n = a.shape
        if name == "kernel":
            return rng.normal(0, 1.5 / np.sqrt(np.prod(n[:-1])), n).astype(np.float32)
        if name == "var":
            return rng.uniform(0.2, 3.0, n).astype(np.float32)
        if name == "scale":
            return rng.uniform(0.5, 2.0, n).astype(np.float32)
        return rng.normal(0, 0.3, n).astype(np.float32)        # bias, mean

    for state in (params, stats):
        nnx.replace_by_pure_dict(state, jax.tree_util.tree_map_with_path(draw, nnx.to_pure_dict(state)))
    return gd, params, stats


def random_module(cfg, seed):
    """The same as a merged `cvae.CVAE` module."""
    return nnx.merge(*random_model(cfg, seed))
