"""Algorithm 2's pruning rule, as the planner receives it: a query's map and the rule's knobs.

`Guidance` is the planner's guidance input (`nhastar_jax.guidance.Guide` makes it from a
model); the map may still be pending (`PendingMap`), made on the search's thread when its
first pruning expansion needs it. `Rule` is the part the jitted step reads: tau, p, the two
boosts and keep_best, one float32 vector (a jitted call's every leaf costs dispatch), and
`apply` turns a node's successors' map values into the keep mask and the heuristic scale.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nhastar_jax import geometry
from nhastar_jax.config import GuidanceConfig
from nhastar_jax.runtime import device_f32


#: The GuidanceConfig fields a query's `Guidance` carries beside its map, tau and p: how the
#: guided search orders what pruning keeps and how it falls back (defined once, in config).
KNOBS = ("refine_guided", "resume_fallback", "escape_first", "heuristic_boost", "ridge_boost", "area", "keep_best")

Guidance = dataclasses.make_dataclass(
    "Guidance",
    [("dmap", object), ("threshold", float, dataclasses.field(default=0.5)),
     ("prob", float, dataclasses.field(default=0.8)),
     ("inference_time_s", "float | None", dataclasses.field(default=0.0)),
     ("t_query", "float | None", dataclasses.field(default=None))]
    + [(f.name, f.type, dataclasses.field(default=f.default)) for f in dataclasses.fields(GuidanceConfig)
       if f.name in KNOBS],
    frozen=True)
Guidance.__module__ = __name__
Guidance.__doc__ = """One query's guidance: its distribution map on the scenario grid, tau, p and the knobs
(`KNOBS`, GuidanceConfig's). A query's map may still be pending: then `dmap` is a `PendingMap`
and `t_query` is the `time.perf_counter()` of the query, from which the plan's time counts.
Otherwise the map is ready and `inference_time_s` is what making it took."""


def knobs_of(cfg: GuidanceConfig) -> dict:
    """The `Guidance` fields a GuidanceConfig sets beside the map, tau and p."""
    return {k: getattr(cfg, k) for k in KNOBS}


class PendingMap:
    """A query's map, made on the thread that first asks for it (`result`)."""

    def __init__(self, make):
        self._make, self._map = make, None

    def done(self) -> bool:
        return self._map is not None

    def result(self):
        if self._map is None:
            self._map = self._make()
        return self._map


def map_ready(dmap) -> bool:
    """True if a query's map is there without making it."""
    return dmap.done() if isinstance(dmap, PendingMap) else True


def ready_map(dmap) -> np.ndarray | jax.Array:
    """The map of a Guidance, made now if it is still pending."""
    if isinstance(dmap, PendingMap):
        dmap = dmap.result()
    return jax.block_until_ready(dmap)


class Rule(NamedTuple):
    """The rule's knobs as the step reads them: one (5,) float32 vector."""
    v: jax.Array          # tau, p, heuristic boost, ridge boost, keep_best (0 / 1)

    tau = property(lambda self: self.v[0])
    prob = property(lambda self: self.v[1])
    boost = property(lambda self: self.v[2])
    ridge = property(lambda self: self.v[3])
    keep_best = property(lambda self: self.v[4])


def rule(tau: float = 0.0, prob: float = 0.0, boost: float = 0.0, ridge: float = 0.0,
         keep_best: bool = False) -> Rule:
    """A Rule on the device (made once per distinct set of values). tau 0 prunes nothing."""
    return Rule(device_f32(float(tau), float(prob), float(boost), float(ridge), float(keep_best)))


#: the rule of an unguided search
NONE = dict(tau=0.0, prob=0.0, boost=0.0, ridge=0.0, keep_best=False)


def rule_for(g: Guidance, dmap) -> Rule:
    """The rule a query prunes with, given its map (for tau from the map's area)."""
    return rule(threshold_for(dmap, g.threshold, g.area), g.prob, g.heuristic_boost, g.ridge_boost, g.keep_best)


def unguided(r: Rule) -> Rule:
    """The same rule pruning nothing (tau 0) and without the ridge boost: a resumed search's."""
    v = np.asarray(r.v).copy()
    v[0] = v[3] = 0.0
    return Rule(device_f32(*map(float, v)))


def apply(r: Rule, values: jax.Array, keep: jax.Array, uniform: jax.Array):
    """Algorithm 2, lines 15-17, for all successors of a node at once.

    Args:
      values: (A,) the map at each successor; keep: (A,) successors free and reachable;
      uniform: (A,) U(0, 1) draws.

    Returns:
      keep, pruned: (A,) bool; scale: (A,) the factor on each successor's heuristic term
      (1 + boost below tau, 1 + ridge (1 - v) at or above it).
    """
    low = values < r.tau
    pruned = keep & prune_low(low, r.prob, uniform)
    keep, pruned = keep_best(keep & ~pruned, pruned, values, r.keep_best > 0.5)
    return keep, pruned, jnp.where(low, 1.0 + r.boost, 1.0 + r.ridge * (1.0 - values))


def prune_low(low: jax.Array, prob, uniform: jax.Array) -> jax.Array:
    """The successors below tau (`low`) whose draw falls below p (Algorithm 2's Rand() > 1 - p)."""
    return low & (uniform < prob)


def keep_best(keep: jax.Array, pruned: jax.Array, values: jax.Array, on) -> tuple[jax.Array, jax.Array]:
    """GuidanceConfig.keep_best: where `on` and pruning removed every successor `keep` had
    left, the pruned one of highest map value is kept instead. Returns (keep, pruned)."""
    best = jnp.argmax(jnp.where(pruned, values, -jnp.inf))
    rescue = on & ~jnp.any(keep) & pruned & (jnp.arange(pruned.shape[0]) == best)
    return keep | rescue, pruned & ~rescue


def prune_mask(dmap: jax.Array, origin_xy: jax.Array, resolution_m: float, xy: jax.Array,
               threshold, prob, uniform: jax.Array) -> jax.Array:
    """Algorithm 2, lines 15-17, as the paper writes it: (A,) True for the successors skipped,
    map value below `threshold` and uniform < prob."""
    return prune_low(map_values(dmap, origin_xy, resolution_m, xy) < threshold, prob, uniform)


def map_values(dmap: jax.Array, origin_xy: jax.Array, resolution_m: float, xy: jax.Array) -> jax.Array:
    """(A,) the map value at each successor position (off the map: the nearest edge pixel)."""
    row, col, _ = geometry.pixel_index(xy, origin_xy, resolution_m, dmap.shape, jnp)
    return dmap[row, col]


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
