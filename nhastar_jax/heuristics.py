"""Heuristics: obstacle-aware holonomic cost-to-go map and the Reeds-Shepp term, both in JAX."""
from __future__ import annotations

import functools
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from nhastar_jax import geometry, reeds_shepp, runtime, schema

_NEIGHBOURS = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]


@struct.dataclass
class HoloMap:
    """Coarse 2-D cost-to-go [m] of the rear-axle point, +inf where unreachable."""
    cost: jax.Array          # (h, w) float32
    origin_xy: jax.Array     # (2,)
    cell_m: float = struct.field(pytree_node=False)


def blocked_cells(coarse_distance_m: np.ndarray, cell_m: float, clearance_m: float) -> np.ndarray:
    """Cells where no point can hold the rear axle (clearance < `clearance_m` everywhere in them).

    `coarse_distance_m` is the exact obstacle distance at the cell centres; a point of the cell
    is at most cell_m/sqrt(2) away from the centre, so this never blocks a reachable cell.
    """
    return np.asarray(coarse_distance_m) + cell_m / math.sqrt(2.0) < clearance_m


@jax.jit
def _relax(blocked: jax.Array, goal_rc: jax.Array, cell_m: jax.Array) -> jax.Array:
    h, w = blocked.shape
    big = jnp.float32(jnp.inf)
    init = jnp.full((h, w), big).at[goal_rc[0], goal_rc[1]].set(0.0)
    init = jnp.where(blocked, big, init)

    def body(state):
        cost, _, it = state
        pad = jnp.pad(cost, 1, constant_values=big)
        best = cost
        for dr, dc in _NEIGHBOURS:
            step = cell_m * (math.sqrt(2.0) if dr and dc else 1.0)
            best = jnp.minimum(best, pad[1 + dr:1 + dr + h, 1 + dc:1 + dc + w] + step)
        best = jnp.where(blocked, big, best)
        return best, jnp.any(best < cost), it + 1

    cost, _, _ = jax.lax.while_loop(lambda s: s[1] & (s[2] < h * w), body,
                                    (init, jnp.array(True), jnp.array(0)))
    return cost


def holonomic_map(blocked: np.ndarray | jax.Array, origin_xy, cell_m: float, goal_xy) -> HoloMap:
    """8-connected shortest-path cost from the goal over free coarse cells (jitted relaxation).

    Args:
      blocked: (h, w) bool from `blocked_cells`.
      origin_xy: (2,) lower-left corner of the coarse grid [m].
      cell_m: coarse cell size [m].
      goal_xy: (2,) goal rear-axle position [m].
    """
    row, col, _ = geometry.pixel_index(np.asarray(goal_xy, np.float64)[:2], np.asarray(origin_xy, np.float64),
                                       cell_m, np.shape(blocked))
    row, col = int(row), int(col)
    blocked = np.array(blocked, dtype=bool)            # host arrays in, one transfer each
    blocked[row, col] = False
    cost = _relax(blocked, np.array([row, col], np.int32), np.float32(cell_m))
    return HoloMap(cost=cost, origin_xy=runtime.device_f32(*map(float, np.asarray(origin_xy)[:2])),
                   cell_m=float(cell_m))


#: An 8-connected grid path is at most this factor longer than the straight line it follows
#: (worst at 22.5 deg: sqrt(4 - 2 sqrt 2) = 1.0824); dividing by it keeps the term a lower bound.
OCTILE_FACTOR = math.sqrt(4.0 - 2.0 * math.sqrt(2.0))


def holonomic_lookup(hmap: HoloMap, xy: jax.Array) -> jax.Array:
    """(..., 2) -> (...) cost-to-go lower bound [m], +inf off the map.

    The grid value is divided by OCTILE_FACTOR (the octile metric's worst excess over the
    Euclidean one) and one cell diagonal is subtracted (the query and the goal lie anywhere in
    their cells), so in free space the term never exceeds the straight-line distance to the
    goal (tested), and around obstacles it is the grid's shortest path under the same bound.
    """
    row, col, inside = geometry.pixel_index(xy, hmap.origin_xy, hmap.cell_m, hmap.cost.shape, jnp)
    v = hmap.cost[row, col]
    return jnp.where(inside, jnp.maximum(v / OCTILE_FACTOR - hmap.cell_m * math.sqrt(2.0), 0.0), jnp.inf)


@struct.dataclass
class RSTable:
    """Reeds-Shepp lengths (unit turning radius) on a grid over x, y in [0, extent], phi in [-pi, pi).

    Only one quadrant is stored: reflection (x, -y, -phi) and time-flip (-x, y, -phi) map
    every query onto it.
    """
    length: jax.Array        # (n, n, n_yaw) float32
    res: float = struct.field(pytree_node=False)
    extent: float = struct.field(pytree_node=False)


@functools.lru_cache(maxsize=4)
def _rs_table_np(extent: float, res: float, n_yaw: int) -> np.ndarray:
    """The table, cached on disk (it takes seconds to compute).

    The cache file is named by a hash of the code that computes it (this module and
    `reeds_shepp.py`) and of the arguments, so a change to either never reuses a stale table.
    """
    cache_dir = os.environ.get("NHASTAR_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "nhastar_jax"))
    code = schema.file_digest(__file__, reeds_shepp.__file__)
    path = os.path.join(cache_dir, f"rs_table_{code}_{extent:g}_{res:g}_{n_yaw}.npy")
    try:
        table = np.load(path)
        if table.shape == (int(round(extent / res)) + 1,) * 2 + (n_yaw,):
            return table
    except (OSError, ValueError):
        pass
    table = _compute_rs_table(extent, res, n_yaw)
    try:
        os.makedirs(cache_dir, exist_ok=True)
        tmp = f"{path}.{os.getpid()}.tmp.npy"
        np.save(tmp, table)
        os.replace(tmp, path)
    except OSError:
        pass     # a read-only home only costs the recomputation next time
    return table


def _compute_rs_table(extent: float, res: float, n_yaw: int) -> np.ndarray:
    n = int(round(extent / res)) + 1
    x = np.arange(n) * res
    phi = -np.pi + np.arange(n_yaw) * (2 * np.pi / n_yaw)
    xx, yy, pp = np.meshgrid(x, x, phi, indexing="ij")
    with np.errstate(invalid="ignore", divide="ignore"):
        valid, seg = reeds_shepp.candidates(xx, yy, pp)
    total = np.where(valid, np.abs(seg).sum(-1), np.inf).min(-1)
    return total.astype(np.float32)


def make_rs_table(extent: float = 8.0, res: float = 0.1, n_yaw: int = 72) -> RSTable:
    """Tabulate Reeds-Shepp lengths once (about a second); cached per resolution."""
    return RSTable(length=jnp.asarray(_rs_table_np(extent, res, n_yaw)), res=res, extent=extent)


def rs_lookup(table: RSTable, poses: jax.Array, goal: jax.Array, turn_radius_m: float) -> jax.Array:
    """(..., 3) poses -> (...) Reeds-Shepp length to `goal` [m], trilinear in the table.

    Beyond the table's extent the Euclidean distance (a lower bound) is used. Interpolation
    makes the term approximately, not strictly, admissible (error well below a cell).
    """
    x, y, phi = reeds_shepp.relative(poses, goal, jnp)
    x, y = x / turn_radius_m, y / turn_radius_m
    phi = jnp.mod(phi + jnp.pi, 2 * jnp.pi) - jnp.pi
    phi = phi * jnp.sign(x + 1e-12) * jnp.sign(y + 1e-12)
    ax, ay = jnp.abs(x), jnp.abs(y)
    n, _, n_yaw = table.length.shape
    fx = jnp.clip(ax / table.res, 0, n - 1.001)
    fy = jnp.clip(ay / table.res, 0, n - 1.001)
    fp = (phi + jnp.pi) / (2 * jnp.pi / n_yaw)
    ix, iy, ip = jnp.floor(fx), jnp.floor(fy), jnp.floor(fp)
    tx, ty, tp = fx - ix, fy - iy, fp - ip
    ix, iy = ix.astype(jnp.int32), iy.astype(jnp.int32)
    ip0 = jnp.mod(ip.astype(jnp.int32), n_yaw)
    ip1 = jnp.mod(ip0 + 1, n_yaw)
    t = table.length
    v = 0.0
    for dx, wx in ((0, 1 - tx), (1, tx)):
        for dy, wy in ((0, 1 - ty), (1, ty)):
            for p_idx, wp in ((ip0, 1 - tp), (ip1, tp)):
                v = v + wx * wy * wp * t[ix + dx, iy + dy, p_idx]
    inside = (ax <= table.extent) & (ay <= table.extent)
    return jnp.where(inside, v, jnp.hypot(x, y)) * turn_radius_m
