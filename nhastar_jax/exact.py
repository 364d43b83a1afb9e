"""Exact footprint test in JAX: the body rectangle against every obstacle edge (separating axes).

The disc cover (`motion`) is fast and conservative; this test is exact up to a stated
clearance and is what the search falls back to in tight places, so that no solution is lost to
the cover's conservatism. A pose is clear when its rectangle, grown by `clearance_m`, lies
inside the map, crosses no obstacle edge (polygon edges and sensor polylines; a separating-axis
test per edge on the rectangle's two axes and the edge's normal) and is not inside a polygon (its
centre pixel; with no edge crossed, the rectangle is wholly inside or wholly outside each polygon,
and a centre pixel that straddled an edge would put that edge within the rectangle).

`clearance_m` = the motion config's margin plus half the longest path a body corner travels
between two checked sub-poses (`motion.sweep_bound_m`), so a path whose sub-poses pass is clear
in between as well.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from nhastar_jax import geometry, raster, runtime
from nhastar_jax.motion import MotionConfig, Vehicle, sweep_bound_m

#: Padding edges sit here (far outside any map): they never touch a rectangle.
_FAR = 1.0e7


@struct.dataclass
class Footprint:
    """Exact model of one map for one vehicle."""
    a: jax.Array              # (E, 2) edge start points [m], padded to a multiple of 16
    b: jax.Array              # (E, 2) edge end points [m]
    inside: jax.Array         # (H, W) bool: pixel centre inside an obstacle polygon
    origin_xy: jax.Array      # (2,) map lower-left corner [m]
    upper_xy: jax.Array       # (2,) map upper-right corner [m]
    resolution_m: float = struct.field(pytree_node=False)
    rear_m: float = struct.field(pytree_node=False)
    front_m: float = struct.field(pytree_node=False)
    half_width_m: float = struct.field(pytree_node=False)
    clearance_m: float = struct.field(pytree_node=False)
    # `poses_clear_near`'s edges per table cell, made once per map (`edge_table`) when it has
    # more than LOCAL_EDGES edges: whether at most LOCAL_EDGES edges lie within `table_radius_m`
    # of any point of the cell, and where so, those (indices into a / b, padded with one of
    # them). None: `poses_clear_near` selects them per call.
    near_idx: jax.Array | None = None         # (Hc, Wc, LOCAL_EDGES) int32
    near_ok: jax.Array | None = None          # (Hc, Wc) bool
    table_cell_m: float = struct.field(pytree_node=False, default=0.0)
    table_radius_m: float = struct.field(pytree_node=False, default=0.0)


def corner_travel_m(vehicle: Vehicle, motion: MotionConfig) -> float:
    """Longest path a body corner travels between two consecutive checked sub-poses [m]."""
    corners = geometry.footprint_corners(np.zeros(3), vehicle.length_m, vehicle.width_m,
                                         vehicle.rear_overhang_m)[0]              # vehicle frame
    return sweep_bound_m(vehicle, motion, corners)


def make_footprint(edges: raster.Edges, inside: np.ndarray, origin_xy, size_xy, resolution_m: float,
                   vehicle: Vehicle, motion: MotionConfig) -> Footprint:
    """The exact model of a map: its obstacle edges (`raster.segments`), polygon interiors and
    bounds."""
    edges_a, edges_b = edges.a, edges.b
    n = max(16, 16 * math.ceil(len(edges_a) / 16))
    a = np.full((n, 2), _FAR)
    b = np.full((n, 2), _FAR)
    a[:len(edges_a)], b[:len(edges_b)] = edges_a, edges_b
    origin = np.asarray(origin_xy, np.float64)
    fp = _footprint(a, b, inside, origin, size_xy, resolution_m, vehicle, motion)
    if len(edges_a) > LOCAL_EDGES:
        radius = reach_m(fp, motion.step_m)
        idx, ok = edge_table(edges_a, edges_b, origin, size_xy, TABLE_CELL_M, radius)
        fp = fp.replace(near_idx=jnp.asarray(idx), near_ok=jnp.asarray(ok), table_cell_m=TABLE_CELL_M,
                        table_radius_m=radius)
    return fp


def _footprint(a, b, inside, origin, size_xy, resolution_m, vehicle, motion) -> Footprint:
    return Footprint(a=jnp.asarray(a, jnp.float32), b=jnp.asarray(b, jnp.float32),
                     inside=jnp.asarray(inside, bool), origin_xy=jnp.asarray(origin, jnp.float32),
                     upper_xy=jnp.asarray(origin + np.asarray(size_xy, np.float64), jnp.float32),
                     resolution_m=float(resolution_m), rear_m=float(vehicle.rear_overhang_m),
                     front_m=float(vehicle.length_m - vehicle.rear_overhang_m),
                     half_width_m=0.5 * float(vehicle.width_m),
                     clearance_m=float(motion.margin_m + 0.5 * corner_travel_m(vehicle, motion)))


def poses_clear(fp: Footprint, poses: jax.Array, clearance_m: float | None = None) -> jax.Array:
    """(..., 3) rear-axle poses -> (...) bool: the rectangle grown by the clearance is clear.

    Separating axes in the body frame, about the rectangle's centre (half-sizes hu, hv): an
    edge with midpoint m and vector e misses the rectangle iff |m_u| > hu + |e_u| / 2, or
    |m_v| > hv + |e_v| / 2, or, on the edge's normal, |e_v m_u - e_u m_v| > hu |e_v| + hv |e_u|.
    Written this way (no corner projections) the (poses x edges) work is one loop.
    """
    hu, hv, cx, cy, c, s = _grown_rectangle(fp, poses, clearance_m)

    def separated():                                                    # (..., E) bool
        mid, e = 0.5 * (fp.a + fp.b), fp.b - fp.a                       # (E, 2)
        c_, s_ = c[..., None], s[..., None]
        dx, dy = mid[:, 0] - cx[..., None], mid[:, 1] - cy[..., None]   # (..., E)
        mu, mv = c_ * dx + s_ * dy, c_ * dy - s_ * dx                   # midpoint, body frame
        eu, ev = c_ * e[:, 0] + s_ * e[:, 1], c_ * e[:, 1] - s_ * e[:, 0]   # edge vector, body frame
        aeu, aev = jnp.abs(eu), jnp.abs(ev)
        return ((jnp.abs(mu) > hu + 0.5 * aeu) | (jnp.abs(mv) > hv + 0.5 * aev)
                | (jnp.abs(ev * mu - eu * mv) > hu * aev + hv * aeu))

    def unknown_map():     # a non-finite origin fails _inside_map_and_free_centre anyway
        return jnp.zeros(cx.shape + fp.a.shape[:1], bool)

    # the (poses x edges) work as a vectorised loop, not inside the reduction (runtime.apart:
    # 2x faster on a node's 450 sub-poses x 32 edges)
    no_edge = jnp.all(runtime.apart(jnp.all(jnp.isfinite(fp.origin_xy)), separated, unknown_map), axis=-1)
    return no_edge & _inside_map_and_free_centre(fp, cx, cy, c, s, hu, hv, poses)


def _grown_rectangle(fp: Footprint, poses, clearance_m: float | None):
    """Half-sizes (hu, hv) of the body rectangle grown by the clearance, and per pose its centre
    (cx, cy) and heading's cos, sin."""
    d = fp.clearance_m if clearance_m is None else clearance_m
    hu, hv = 0.5 * (fp.front_m + fp.rear_m) + d, fp.half_width_m + d
    centre_u = 0.5 * (fp.front_m - fp.rear_m)                           # the centre is on the axis
    c, s = jnp.cos(poses[..., 2]), jnp.sin(poses[..., 2])
    return hu, hv, poses[..., 0] + c * centre_u, poses[..., 1] + s * centre_u, c, s


def _inside_map_and_free_centre(fp: Footprint, cx, cy, c, s, hu, hv, poses):
    """The grown rectangle (centre cx, cy; half-sizes hu, hv) lies in the map, its centre pixel
    is not inside a polygon, and the pose is finite."""
    c_, s_ = c[..., None], s[..., None]
    cu = jnp.array([-hu, hu, hu, -hu])
    cv = jnp.array([-hv, -hv, hv, hv])
    px, py = cx[..., None] + c_ * cu - s_ * cv, cy[..., None] + s_ * cu + c_ * cv   # (..., 4)
    in_map = jnp.all((px >= fp.origin_xy[0]) & (px <= fp.upper_xy[0]) &
                     (py >= fp.origin_xy[1]) & (py <= fp.upper_xy[1]), axis=-1)
    row, col, _ = geometry.pixel_index_xy(cx, cy, fp.origin_xy, fp.resolution_m, fp.inside.shape, jnp)
    finite = jnp.all(jnp.isfinite(poses), axis=-1)
    return in_map & ~fp.inside[row, col] & finite


def surely_blocked(fp: Footprint, poses: jax.Array, clearance_m: float | None = None) -> jax.Array:
    """(..., 3) -> (...) bool: poses `poses_clear` certainly refuses, by its cheap parts alone
    (a grown corner off the map, the centre inside a polygon, not finite): no edge is tested."""
    hu, hv, cx, cy, c, s = _grown_rectangle(fp, poses, clearance_m)
    return ~_inside_map_and_free_centre(fp, cx, cy, c, s, hu, hv, poses)


#: Edges the local exact test keeps (the nearest ones to a node); a multiple of 16.
LOCAL_EDGES = 32

#: Cell size [m] of the table of nearest edges (`edge_table`).
TABLE_CELL_M = 1.0

#: Slack [m] against float32 rounding where the table decides which edges need testing.
TABLE_EPS_M = 0.01


def edge_table(a: np.ndarray, b: np.ndarray, origin, size_xy, cell_m: float, radius_m: float,
               n_edges: int = LOCAL_EDGES):
    """For every `cell_m` cell of the map, whether at most `n_edges` edges lie within `radius_m`
    of any point of it (those lie within radius_m + the cell's half diagonal of its centre), and
    where so, those edges (padded with one of them: any real edge keeps the test exact):
    ((Hc, Wc, n_edges) int32 indices, (Hc, Wc) bool). NumPy, once per map, by row intervals
    (`raster.near_lists`: a sensor map's 25,000 edges cost what a few hundred did)."""
    wc, hc = (int(math.ceil(float(v) / cell_m)) for v in size_xy)
    return raster.near_lists((hc, wc), origin, cell_m, np.asarray(a, np.float64), np.asarray(b, np.float64),
                             radius_m + cell_m / math.sqrt(2.0) + TABLE_EPS_M, n_edges)


def reach_m(fp: Footprint, arc_m: float) -> float:
    """How far from a node's rear axle [m] the grown rectangle of any pose within `arc_m` of
    arc length can reach: edges farther away cannot touch it."""
    d = fp.clearance_m
    return arc_m + math.hypot(max(fp.front_m, fp.rear_m) + d, fp.half_width_m + d)


def poses_clear_near(fp: Footprint, poses: jax.Array, centre_xy: jax.Array, radius_m: float,
                     n_edges: int = LOCAL_EDGES) -> jax.Array:
    """`poses_clear` for poses whose rectangles lie within `radius_m` of `centre_xy`
    (`reach_m`), testing only the `n_edges` edges nearest to it: the same result, since every
    edge that could touch them is among those, or else (more edges that near) all of them are
    tested."""
    if fp.a.shape[0] <= n_edges:
        return poses_clear(fp, poses)
    if fp.near_idx is not None and n_edges == fp.near_idx.shape[-1] and radius_m <= fp.table_radius_m:
        # the map's table (`edge_table`): the cell's edges in reach, where there are few
        hc, wc = fp.near_ok.shape
        cell = jnp.floor((centre_xy - fp.origin_xy) / fp.table_cell_m)
        on = jnp.all(jnp.isfinite(cell)) & (cell[0] >= 0) & (cell[0] < wc) & (cell[1] >= 0) & (cell[1] < hc)
        row = jnp.clip(jnp.where(on, cell[1], 0), 0, hc - 1).astype(jnp.int32)
        col = jnp.clip(jnp.where(on, cell[0], 0), 0, wc - 1).astype(jnp.int32)
        idx = fp.near_idx[row, col]
        near = fp.replace(a=fp.a[idx], b=fp.b[idx])
        return jax.lax.cond(on & fp.near_ok[row, col], lambda: poses_clear(near, poses),
                            lambda: poses_clear(fp, poses))
    ab = fp.b - fp.a
    t = jnp.clip(jnp.sum((centre_xy - fp.a) * ab, -1) / jnp.maximum(jnp.sum(ab * ab, -1), 1e-12), 0.0, 1.0)
    dist = jnp.hypot(*(fp.a + t[:, None] * ab - centre_xy).T)                # (E,) point-segment distance
    neg, idx = jax.lax.top_k(-dist, n_edges + 1)
    near = fp.replace(a=fp.a[idx[:n_edges]], b=fp.b[idx[:n_edges]])
    # the (n + 1)-th nearest edge is out of reach: the n nearest hold every edge in reach
    return jax.lax.cond(-neg[n_edges] > radius_m, lambda: poses_clear(near, poses),
                        lambda: poses_clear(fp, poses))
