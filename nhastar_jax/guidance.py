"""Neural guidance: the jitted CVAE decoder -> distribution map -> Algorithm 2's pruning rule.

This module owns the test-time sampler, the pruning rule and `Guide`, which turns a scenario
into a `Guidance` for the search. Importing it pulls in neither optax nor orbax: a checkpoint
is only read (through `nhastar_jax.checkpoint`) when `load_guide` is called.
"""
from __future__ import annotations

import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from nhastar_jax import geometry, world
from nhastar_jax.config import REPO, Experiment, GuidanceConfig, ModelConfig

DEFAULT_CHECKPOINT = os.path.join(REPO, "checkpoints", "cvae")


@dataclasses.dataclass(frozen=True)
class Guidance:
    """Algorithm 2's pruning inputs: a distribution map on the scenario grid, tau and p."""
    dmap: np.ndarray          # (H, W) float32 in [0, 1], same grid as the scenario
    threshold: float = 0.5
    prob: float = 0.8
    inference_time_s: float = 0.0


def prune_mask(dmap: jax.Array, origin_xy: jax.Array, resolution_m: float, xy: jax.Array,
               threshold, prob, uniform: jax.Array) -> jax.Array:
    """Algorithm 2, lines 15-17, for all successors at once.

    Args:
      dmap: (H, W) distribution map; xy: (A, 2) successor positions [m];
      uniform: (A,) samples of U(0, 1).

    Returns:
      (A,) bool, True for successors skipped: map value below `threshold` and uniform < prob.
    """
    row, col, _ = geometry.pixel_index(xy, origin_xy, resolution_m, dmap.shape, jnp)
    return (dmap[row, col] < threshold) & (uniform < prob)


def make_sampler(graphdef, cfg: ModelConfig, num_samples: int):
    """Jitted test-time decoder: (params, stats, condition (H, W) uint8, key) -> (H, W) map.

    The distribution map is the mean of `num_samples` decodings with z ~ N(0, I); only the
    condition encoder and the decoder run.
    """
    from flax import nnx

    from nhastar_jax import cvae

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


class Guide:
    """A loaded model with its sampler; makes `Guidance` for the scenarios it was trained for."""

    def __init__(self, model, cfg: GuidanceConfig):
        self.model, self.cfg = model, cfg
        self.experiment: Experiment | None = model.experiment
        self._sample = make_sampler(model.graphdef, model.config, cfg.num_samples)
        self._warm = False

    def why_unsupported(self, sc: world.Scenario) -> str | None:
        """None if the model was trained for this map geometry and vehicle, else the reason."""
        m = self.model.config
        if sc.shape_hw != (m.height, m.width):
            return (f"the model knows {m.width} x {m.height} px maps, this one is "
                    f"{sc.shape_hw[1]} x {sc.shape_hw[0]}")
        exp = self.experiment
        if exp is not None:
            if abs(sc.resolution_m - exp.lot.resolution_m) > 1e-9 or tuple(sc.origin) != (0.0, 0.0):
                return f"the model knows {exp.lot.resolution_m} m pixels from origin (0, 0)"
            if sc.vehicle_or_default != exp.vehicle:
                return "the model was trained for another vehicle"
        return None

    def supports(self, sc: world.Scenario) -> bool:
        return self.why_unsupported(sc) is None

    def warmup(self) -> None:
        if not self._warm:
            m = self.model.config
            np.asarray(self._sample(self.model.params, self.model.stats,
                                    np.zeros((m.height, m.width), np.uint8), jax.random.key(0)))
            self._warm = True

    def distribution_map(self, sc: world.Scenario, seed: int = 0) -> tuple[np.ndarray, float]:
        """(H, W) float32 map and the seconds it took (condition image + decoder), after warm-up."""
        self.warmup()
        t0 = time.perf_counter()
        cond = world.condition_image(sc)
        dmap = np.asarray(self._sample(self.model.params, self.model.stats, cond,
                                       jax.random.key(seed)))
        return dmap, time.perf_counter() - t0

    def guidance_for(self, sc: world.Scenario, seed: int = 0, threshold: float | None = None,
                     prob: float | None = None) -> Guidance | None:
        """Guidance for `sc`, or None where the map geometry is not the model's (run unguided)."""
        if not self.supports(sc):
            return None
        dmap, t = self.distribution_map(sc, seed)
        return Guidance(dmap=dmap, threshold=self.cfg.threshold if threshold is None else threshold,
                        prob=self.cfg.prob if prob is None else prob, inference_time_s=t)


def load_guide(path: str | None = None, cfg: GuidanceConfig | None = None) -> Guide:
    """Load the shipped (or given) checkpoint; guidance knobs from `cfg`, else the ones tuned
    for the model on its validation split (stored with it).

    Raises:
      checkpoint.CheckpointError: missing, corrupt or mismatched checkpoint.
    """
    from nhastar_jax import checkpoint
    model = checkpoint.load_model(path or DEFAULT_CHECKPOINT)
    if cfg is None:
        cfg = model.guidance
    return Guide(model, cfg)


def map_quality(dmap: np.ndarray, target: np.ndarray, condition: np.ndarray, thresholds) -> dict:
    """Recall of expert-path pixels and fraction of free space above each threshold."""
    path = target > 0
    free = condition == 0
    return {float(t): {"recall": float(np.mean(dmap[path] >= t)) if path.any() else float("nan"),
                       "free_above": float(np.mean(dmap[free] >= t))} for t in thresholds}


def pose_recall(path: np.ndarray, dmap: np.ndarray, threshold: float, origin_xy=(0.0, 0.0),
                resolution_m: float = 0.1) -> float:
    """Fraction of a path's poses whose map value is at or above the threshold."""
    if len(path) == 0:
        return float("nan")
    row, col, _ = geometry.pixel_index(np.asarray(path)[:, :2], np.asarray(origin_xy, np.float64),
                                       resolution_m, dmap.shape)
    return float(np.mean(dmap[row, col] >= threshold))
