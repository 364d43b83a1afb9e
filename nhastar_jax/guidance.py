"""Neural guidance: the jitted CVAE decoder -> distribution map -> Algorithm 2's pruning rule.

This module owns the test-time sampler, the pruning rule and `Guide`, which turns a scenario
into a `Guidance` for the search. Importing it pulls in neither optax nor orbax: a checkpoint
is only read (through `nhastar_jax.checkpoint`) when `load_guide` is called.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from nhastar_jax import geometry, inference, world
from nhastar_jax.config import REPO, Experiment, GuidanceConfig, ModelConfig

DEFAULT_CHECKPOINT = os.path.join(REPO, "checkpoints", "cvae")
#: The paper's model (configs/train_paper.json: L2 + 0.1 KL, full-resolution decoder), for Table I.
PAPER_CHECKPOINT = os.path.join(REPO, "checkpoints", "cvae_paper")


@dataclasses.dataclass(frozen=True)
class Guidance:
    """Algorithm 2's pruning inputs: a distribution map on the scenario grid, tau and p.

    A query's pending inference carries `t_query` (the `time.perf_counter()` of the query) and
    a map not made yet: a `concurrent.futures.Future` of it, either an `InlineMap` (made on the
    search's thread when first asked for) or a worker thread's (GuidanceConfig.inference
    "thread": it runs beside the search's heuristic map), or a jax.Array still in flight. The
    search awaits it (`ready_map`) only at its first expansion that prunes (or, with `wait_for_map` False, not at all: it prunes
    once the map is there) and reports the wall time from `t_query`. Otherwise the map is
    ready and `inference_time_s` is what making it took.
    """
    dmap: object                   # (H, W) float32 in [0, 1] on the scenario grid (or its Future)
    threshold: float = 0.5
    prob: float = 0.8
    inference_time_s: float | None = 0.0
    t_query: float | None = None
    # overlapped only: False lets the search expand, unpruned, until the map is there
    wait_for_map: bool = True
    # GuidanceConfig.refine_guided: on an exhausted open list, refine the cells still guided
    refine_guided: bool = False
    # GuidanceConfig.resume_fallback: on an exhausted open list, restore the pruned successors
    # and go on unguided in the same tree instead of searching again from the start
    resume_fallback: bool = False
    # GuidanceConfig.escape_first: where the last guided stage runs dry at an end without
    # room, escape (escape.after_exhausted) before the unguided search
    escape_first: bool = False
    # GuidanceConfig.heuristic_boost: a below-threshold successor that survives pruning gets
    # its heuristic term multiplied by 1 + this
    heuristic_boost: float = 0.0
    # GuidanceConfig.ridge_boost: a successor at or above the threshold gets its heuristic
    # term multiplied by 1 + this * (1 - its map value)
    ridge_boost: float = 0.0
    # GuidanceConfig.area: tau from the map's own quantile (0: `threshold`)
    area: float = 0.0
    # GuidanceConfig.resume_threshold: a resumed search first goes on at this tau (0: unguided)
    resume_threshold: float = 0.0
    # GuidanceConfig.unguided_expansions: the first this many expansions prune nothing (and
    # ask for no map)
    unguided_expansions: int = 0
    # GuidanceConfig.keep_best: a node whose every successor left would be pruned keeps the
    # one the map rates highest
    keep_best: bool = False
    # GuidanceConfig.keep_all: such a node keeps all of them (prunes nothing there)
    keep_all: bool = False


def search_knobs(cfg: GuidanceConfig) -> dict:
    """The `Guidance` fields that a GuidanceConfig sets beside the map, tau and p: how the
    guided search falls back and orders what pruning keeps."""
    return dict(refine_guided=cfg.refine_guided, resume_fallback=cfg.resume_fallback,
                escape_first=cfg.escape_first,
                heuristic_boost=cfg.heuristic_boost, ridge_boost=cfg.ridge_boost, area=cfg.area,
                resume_threshold=cfg.resume_threshold,
                unguided_expansions=cfg.unguided_expansions, keep_best=cfg.keep_best,
                keep_all=cfg.keep_all)


def threshold_for(dmap, threshold: float, area: float) -> float:
    """The tau a query prunes with: `threshold`, or with `area` > 0 the map's own
    (`area_threshold`)."""
    return area_threshold(dmap, area) if area > 0 else threshold


def area_threshold(dmap, area: float) -> float:
    """The map value above which a fraction `area` of the map's pixels lie (GuidanceConfig.area):
    its (1 - area) quantile, the k-th smallest value for k = floor((1 - area) (n - 1))."""
    v = np.asarray(dmap, np.float32).ravel()
    k = int((1.0 - area) * (v.size - 1))
    return float(np.partition(v, k)[k])


class InlineMap(concurrent.futures.Future):
    """A map made on the thread that first asks for it (`result`): GuidanceConfig.inference
    "inline". Until then it is not `done`, like a running inference."""

    def __init__(self, make):
        super().__init__()
        self._make = make

    def result(self, timeout=None):
        if not self.done():
            try:
                self.set_result(self._make())
            except BaseException as e:           # re-raised below, as a worker's would be
                self.set_exception(e)
        return super().result(timeout)


def map_ready(dmap) -> bool:
    """True if an overlapped inference's map is available without waiting."""
    return dmap.done() if isinstance(dmap, concurrent.futures.Future) else True


def ready_map(dmap) -> np.ndarray | jax.Array:
    """The map of a Guidance, waiting for an overlapped inference to finish."""
    if isinstance(dmap, concurrent.futures.Future):
        dmap = dmap.result()
    return jax.block_until_ready(dmap)


def prune_mask(dmap: jax.Array, origin_xy: jax.Array, resolution_m: float, xy: jax.Array,
               threshold, prob, uniform: jax.Array) -> jax.Array:
    """Algorithm 2, lines 15-17, for all successors at once.

    Args:
      dmap: (H, W) distribution map; xy: (A, 2) successor positions [m];
      uniform: (A,) samples of U(0, 1).

    Returns:
      (A,) bool, True for successors skipped: map value below `threshold` and uniform < prob.
    """
    return prune_low(map_low(dmap, origin_xy, resolution_m, xy, threshold), prob, uniform)


def prune_low(low: jax.Array, prob, uniform: jax.Array) -> jax.Array:
    """`prune_mask` from the successors already known to be below tau (`low`): those whose
    draw falls below p (Algorithm 2's Rand() > 1 - p)."""
    return low & (uniform < prob)


def map_low(dmap: jax.Array, origin_xy: jax.Array, resolution_m: float, xy: jax.Array,
            threshold) -> jax.Array:
    """(A,) bool: the map value at each successor position is below the threshold."""
    return map_values(dmap, origin_xy, resolution_m, xy) < threshold


def map_values(dmap: jax.Array, origin_xy: jax.Array, resolution_m: float, xy: jax.Array) -> jax.Array:
    """(A,) the map value at each successor position (off the map: the nearest edge pixel)."""
    row, col, _ = geometry.pixel_index(xy, origin_xy, resolution_m, dmap.shape, jnp)
    return dmap[row, col]


def keep_best(keep: jax.Array, pruned: jax.Array, values: jax.Array, on, every=False) -> tuple[jax.Array, jax.Array]:
    """GuidanceConfig.keep_best (and keep_all) for all successors at once: where `on` and
    pruning removed every successor `keep` had left, the pruned one of highest map value is
    kept instead (with `every`: all the pruned ones). Returns (keep, pruned)."""
    best = jnp.argmax(jnp.where(pruned, values, -jnp.inf))
    rescue = on & ~jnp.any(keep) & pruned & ((jnp.arange(pruned.shape[0]) == best) | every)
    return keep | rescue, pruned & ~rescue


def make_sampler(graphdef, cfg: ModelConfig, num_samples: int, temperature: float = 1.0,
                 mirror: bool = False):
    """Jitted test-time decoder over the Flax module: (params, stats, condition (H, W) uint8,
    key) -> (H, W) map. The reference for `inference.make_sampler`, the faster pass `Guide` uses.

    The distribution map is the mean of `num_samples` decodings with z ~ p(z | c), its spread
    scaled by the temperature t (N(0, t^2 I) for the paper's prior; 1: the prior itself). The
    condition encoder runs once per query; only the decoder runs per sample (one batched
    call); a decoder of output stride s has each of its pixels repeated s x s. With `mirror`
    the map is averaged with the mirror image's (`inference.jit_sampler`).
    """
    from flax import nnx

    from nhastar_jax import cvae

    def sample_one(params, stats, condition, key):
        model = nnx.merge(graphdef, params, stats)
        model.eval()
        code, feats = model.condition(cvae.encode_condition_image(condition))
        z = model.sample_z(code, jax.random.normal(key, (num_samples, cfg.latent_dim)), temperature)
        logits = jax.vmap(lambda zi: model.decoder(code, zi, feats))(z)
        return cvae.to_map(jax.nn.sigmoid(logits).mean(axis=0), cfg)

    return inference.jit_sampler(sample_one, mirror)


class Guide:
    """A loaded model with its sampler; makes `Guidance` for the scenarios it was trained for."""

    def __init__(self, model, cfg: GuidanceConfig, level=None):
        self.model, self.cfg = model, cfg
        self.experiment: Experiment | None = model.experiment
        self.level = level          # the level the caller plans on (a LevelConfig), if known
        # the fast test-time pass (`inference`), the same function as `make_sampler`'s
        self._weights = inference.device_weights(model)
        self._fast = inference.make_sampler(model.config, cfg.num_samples, cfg.temperature, cfg.mirror)
        self._arrows = {}           # pixel size -> the query's arrows on the device (inference.make_arrows)
        self._warm = False
        self._executor: concurrent.futures.ThreadPoolExecutor | None = None
        self._process = None        # GuidanceConfig.inference "process": an InferenceProcess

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

    def _pool(self) -> concurrent.futures.ThreadPoolExecutor:
        if self._executor is None:
            from nhastar_jax import runtime      # the worker moves to the cores the search left free
            self._executor = concurrent.futures.ThreadPoolExecutor(
                1, thread_name_prefix="nhastar-inference", initializer=runtime.pin_inference_thread)
        return self._executor

    def inference_process(self):
        """The worker process of GuidanceConfig.inference "process" (started on first use,
        on the cores `runtime.pin_search` left free; ended with the Guide or `close`)."""
        if self._process is None:
            from nhastar_jax import inference_process, runtime
            self._process = inference_process.InferenceProcess(
                self.model.config, jax.tree.map(np.asarray, self._weights), self.cfg.num_samples,
                self.cfg.temperature, runtime.spare_cores(), self.cfg.mirror)
        return self._process

    def close(self) -> None:
        """End the Guide's worker thread and process, if it started them."""
        if self._process is not None:
            self._process.close()
            self._process = None
        if self._executor is not None:
            self._executor.shutdown()
            self._executor = None

    def _draw_arrows(self, resolution_m: float):
        if resolution_m not in self._arrows:
            self._arrows[resolution_m] = inference.make_arrows(resolution_m)
        return self._arrows[resolution_m]

    def warmup(self, resolution_m: float | None = None) -> None:
        m = self.model.config
        if self.cfg.inference == "process":
            self.inference_process()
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

        With `overlap` the map is only dispatched (see `Guidance`), or with
        `GuidanceConfig.inference` "inline" left for the search to make when it first needs
        it: call this as the query starts and plan at once.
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
            if self.cfg.inference == "inline":
                return Guidance(dmap=InlineMap(make), threshold=tau, prob=p, inference_time_s=None,
                                t_query=t0, wait_for_map=True, **search_knobs(self.cfg))
            if self.cfg.inference == "process":
                poses = (sc.start, sc.goal, np.asarray(sc.origin, np.float64))
                proc = self.inference_process()
                fut = (proc.submit(problem.occupancy, poses, sc.resolution_m, seed) if problem is not None
                       else proc.submit(world.condition_image(sc), poses, sc.resolution_m, seed, is_image=True))
                return Guidance(dmap=fut, threshold=tau, prob=p, inference_time_s=None, t_query=t0,
                                wait_for_map=self.cfg.wait_for_map, **search_knobs(self.cfg))
            return Guidance(dmap=self._pool().submit(make), threshold=tau, prob=p, inference_time_s=None,
                            t_query=t0, wait_for_map=self.cfg.wait_for_map, **search_knobs(self.cfg))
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
