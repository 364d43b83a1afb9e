"""Neural guidance: a trained CVAE -> a query's distribution map -> the planner's `Guidance`.

This module owns the test-time sampler and `Guide`, which turns a scenario into a `Guidance`
for the search (the rule itself is the planner's, `search.pruning`). Importing it pulls in neither optax nor orbax: a checkpoint
is only read (through `nhastar_jax.checkpoint`) when `load_guide` is called.
"""
from __future__ import annotations

import copy
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from nhastar_jax import geometry, inference, world
from nhastar_jax.search.pruning import Guidance, PendingMap
from nhastar_jax.search.pruning import knobs_of as search_knobs  # the Guidance fields a GuidanceConfig sets
from nhastar_jax.config import REPO, Experiment, GuidanceConfig, ModelConfig

DEFAULT_CHECKPOINT = os.path.join(REPO, "checkpoints", "cvae")
#: The paper's model (configs/train_paper.json: L2 + 0.1 KL, full-resolution decoder), for Table I.
PAPER_CHECKPOINT = os.path.join(REPO, "checkpoints", "cvae_paper")


def make_sampler(graphdef, cfg: ModelConfig, num_samples: int, temperature: float = 1.0):
    """Jitted test-time decoder over the Flax module: (params, stats, condition (H, W) uint8,
    key) -> (H, W) map. The reference for `inference.make_sampler`, the faster pass `Guide` uses.

    The distribution map is the mean of `num_samples` decodings with z ~ N(0, t^2 I), t the
    temperature (1: the paper's prior itself). The condition encoder runs once per query; only
    the decoder runs per sample (one batched call); a decoder of output stride s has each of
    its pixels repeated s x s.
    """
    from flax import nnx

    from nhastar_jax import cvae

    def sample_one(params, stats, condition, key):
        model = nnx.merge(graphdef, params, stats)
        model.eval()
        code = model.condition_code(cvae.encode_condition_image(condition))
        z = temperature * jax.random.normal(key, (num_samples, cfg.latent_dim))
        logits = jax.vmap(lambda zi: model.decoder(code, zi))(z)
        return cvae.to_map(jax.nn.sigmoid(logits).mean(axis=0), cfg)

    return jax.jit(sample_one)


class Guide:
    """A loaded model with its sampler; makes `Guidance` for the scenarios it was trained for."""

    def __init__(self, model, cfg: GuidanceConfig, level=None):
        self.model, self.cfg = model, cfg
        self.experiment: Experiment | None = model.experiment
        self.level = level          # the level the caller plans on (a LevelConfig), if known
        # the fast test-time pass (`inference`), the same function as `make_sampler`'s
        self._weights = inference.device_weights(model)
        self._fast = inference.make_sampler(model.config, cfg.num_samples, cfg.temperature)
        self._arrows = {}           # pixel size -> the query's arrows on the device (inference.make_arrows)
        self._warm = False

    def with_knobs(self, cfg: GuidanceConfig) -> "Guide":
        """The same model and sampler with other pruning knobs (K and the temperature, which
        the sampler is compiled for, must be the same)."""
        if (cfg.num_samples, cfg.temperature) != (self.cfg.num_samples, self.cfg.temperature):
            raise ValueError("with_knobs: K and the temperature are the sampler's; make a new Guide")
        other = copy.copy(self)
        other.cfg = cfg
        return other

    def _sample(self, condition, key) -> jax.Array:
        """(H, W) uint8 condition image, key -> the (H, W) map on the device (not waited for)."""
        return self._fast(self._weights, condition, key)

    def why_unsupported(self, sc: world.Scenario) -> str | None:
        """None if the model was trained for this map geometry and vehicle, else the reason."""
        m = self.model.config
        if sc.shape_hw != (m.height, m.width):
            return (f"the model knows {m.width} x {m.height} px maps, this one is "
                    f"{sc.shape_hw[1]} x {sc.shape_hw[0]}")
        exp = self.experiment
        if exp is not None:
            if self.level is not None and self.level != exp.level:
                return (f"the model was trained for the {exp.level.name} level"
                        + (" (another config of it)" if self.level.name == exp.level.name else
                           f", not {self.level.name}"))
            if abs(sc.resolution_m - exp.lot.resolution_m) > 1e-9 or tuple(sc.origin) != (0.0, 0.0):
                return f"the model knows {exp.lot.resolution_m} m pixels from origin (0, 0)"
            if sc.vehicle_or_default != exp.vehicle:
                return "the model was trained for another vehicle"
        return None

    def supports(self, sc: world.Scenario) -> bool:
        return self.why_unsupported(sc) is None

    def _draw_arrows(self, resolution_m: float):
        if resolution_m not in self._arrows:
            self._arrows[resolution_m] = inference.make_arrows(resolution_m)
        return self._arrows[resolution_m]

    def warmup(self, resolution_m: float | None = None) -> None:
        m = self.model.config
        if not self._warm:
            np.asarray(self._sample(np.zeros((m.height, m.width), np.uint8), inference.query_key(0)))
            self._warm = True
        if resolution_m is not None and resolution_m not in self._arrows:
            pose = np.zeros(3, np.float32)
            np.asarray(self._draw_arrows(resolution_m)(jnp.zeros((m.height, m.width), jnp.uint8), pose, pose,
                                                       np.zeros(2, np.float32)))

    def _dispatch(self, sc: world.Scenario, problem, seed: int) -> jax.Array:
        """The query's map on the device (not waited for). With `problem` (map building made
        the obstacle raster and put it on the device) the arrows are drawn there
        (`inference.make_arrows`), else in NumPy on a raster made again."""
        if problem is None:
            return self._sample(world.condition_image(sc), inference.query_key(int(seed)))
        condition = self._draw_arrows(sc.resolution_m)(
            problem.occupancy_device, *(np.asarray(v, np.float32) for v in (sc.start, sc.goal, sc.origin)))
        return self._sample(condition, inference.query_key(int(seed)))

    def distribution_map(self, sc: world.Scenario, seed: int = 0, problem=None) -> tuple[np.ndarray, float]:
        """(H, W) float32 map and the seconds it took, after warm-up: the condition image
        (only its arrows if `problem`, the map building, gives the obstacle raster), the
        samples and the transfer to the host."""
        self.warmup(None if problem is None else sc.resolution_m)
        t0 = time.perf_counter()
        dmap = np.asarray(self._dispatch(sc, problem, seed))
        return dmap, time.perf_counter() - t0

    def guidance_for(self, sc: world.Scenario, seed: int = 0, threshold: float | None = None,
                     prob: float | None = None, problem=None, overlap: bool = False) -> Guidance | None:
        """Guidance for `sc`, or None where the map geometry is not the model's (run unguided).

        With `overlap` the map is left pending (`PendingMap`), for the search to make when its
        first pruning expansion needs it: call this as the query starts and plan at once.
        """
        if not self.supports(sc):
            return None
        tau = self.cfg.threshold if threshold is None else threshold
        p = self.cfg.prob if prob is None else prob
        if overlap:
            self.warmup(None if problem is None else sc.resolution_m)
            t0 = time.perf_counter()
            # the map stays on the device, where the search reads it (a host copy would be sent
            # back by the step's constants, ~40 us); the block keeps the network's time in the
            # inference, not the first step
            make = lambda: jax.block_until_ready(self._dispatch(sc, problem, seed))      # noqa: E731
            return Guidance(dmap=PendingMap(make), threshold=tau, prob=p, inference_time_s=None,
                            t_query=t0, **search_knobs(self.cfg))
        dmap, t = self.distribution_map(sc, seed, problem)
        return Guidance(dmap=dmap, threshold=tau, prob=p, inference_time_s=t, **search_knobs(self.cfg))


def checkpoint_for(level_name: str = "paper") -> str:
    """The shipped model of a level: checkpoints/cvae for the paper's lot, checkpoints/cvae_LEVEL
    for a hard level when it ships (else the default, which then refuses the level)."""
    path = os.path.join(REPO, "checkpoints", f"cvae_{level_name}")
    return path if level_name != "paper" and os.path.isdir(path) else DEFAULT_CHECKPOINT


def load_guide(path: str | None = None, cfg: GuidanceConfig | None = None, level=None) -> Guide:
    """Load the shipped (or given) checkpoint; guidance knobs from `cfg`, else the ones tuned
    for the model on its validation split (stored with it). With `level` (the LevelConfig the
    caller plans on), a model trained for another level refuses every scenario (plan unguided).

    Raises:
      checkpoint.CheckpointError: missing, corrupt or mismatched checkpoint.
    """
    from nhastar_jax import checkpoint
    model = checkpoint.load_model(path or DEFAULT_CHECKPOINT)
    if cfg is None:
        cfg = model.guidance
    return Guide(model, cfg, level)


def map_quality(dmap: np.ndarray, path: np.ndarray, condition: np.ndarray, thresholds,
                resolution_m: float = 0.1) -> dict:
    """Per threshold: the recall of the conventional path's poses (the map at or above it
    there) and the fraction of free space above it (what pruning keeps)."""
    free = condition == 0
    return {float(t): {"recall": pose_recall(path, dmap, t, resolution_m=resolution_m),
                       "free_above": float(np.mean(dmap[free] >= t))} for t in thresholds}


def pose_recall(path: np.ndarray, dmap: np.ndarray, threshold: float, origin_xy=(0.0, 0.0),
                resolution_m: float = 0.1) -> float:
    """Fraction of a path's poses whose map value is at or above the threshold."""
    if len(path) == 0:
        return float("nan")
    row, col, _ = geometry.pixel_index(np.asarray(path)[:, :2], np.asarray(origin_xy, np.float64),
                                       resolution_m, dmap.shape)
    return float(np.mean(dmap[row, col] >= threshold))
