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

from nhastar_jax import geometry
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


def corner_travel_m(vehicle: Vehicle, motion: MotionConfig) -> float:
    """Longest path a body corner travels between two consecutive checked sub-poses [m]."""
    corners = geometry.footprint_corners(np.zeros(3), vehicle.length_m, vehicle.width_m,
                                         vehicle.rear_overhang_m)[0]              # vehicle frame
    return sweep_bound_m(vehicle, motion, corners)


def make_footprint(obstacles, polylines, inside: np.ndarray, origin_xy, size_xy, resolution_m: float,
                   vehicle: Vehicle, motion: MotionConfig) -> Footprint:
    """The exact model of a map: its obstacle edges, polygon interiors and bounds."""
    edges = []
    for poly in obstacles:
        poly = np.asarray(poly, np.float64)
        edges += list(zip(poly, np.roll(poly, -1, axis=0)))
    for line in polylines:
        line = np.asarray(line, np.float64)
        edges += list(zip(line[:-1], line[1:]))
    n = max(16, 16 * math.ceil(len(edges) / 16))
    a = np.full((n, 2), _FAR)
    b = np.full((n, 2), _FAR)
    if edges:
        a[:len(edges)] = [e[0] for e in edges]
        b[:len(edges)] = [e[1] for e in edges]
    origin = np.asarray(origin_xy, np.float64)
    return Footprint(a=jnp.asarray(a, jnp.float32), b=jnp.asarray(b, jnp.float32),
                     inside=jnp.asarray(inside, bool), origin_xy=jnp.asarray(origin, jnp.float32),
                     upper_xy=jnp.asarray(origin + np.asarray(size_xy, np.float64), jnp.float32),
                     resolution_m=float(resolution_m), rear_m=float(vehicle.rear_overhang_m),
                     front_m=float(vehicle.length_m - vehicle.rear_overhang_m),
                     half_width_m=0.5 * float(vehicle.width_m),
                     clearance_m=float(motion.margin_m + 0.5 * corner_travel_m(vehicle, motion)))


def poses_clear(fp: Footprint, poses: jax.Array, clearance_m: float | None = None) -> jax.Array:
    """(..., 3) rear-axle poses -> (...) bool: the rectangle grown by the clearance is clear."""
    d = fp.clearance_m if clearance_m is None else clearance_m
    lo_u, hi_u, lo_v, hi_v = -fp.rear_m - d, fp.front_m + d, -fp.half_width_m - d, fp.half_width_m + d
    x, y, th = poses[..., 0, None], poses[..., 1, None], poses[..., 2, None]
    c, s = jnp.cos(th), jnp.sin(th)

    def local(p):                                                       # (E, 2) -> (..., E)
        dx, dy = p[:, 0] - x, p[:, 1] - y
        return c * dx + s * dy, -s * dx + c * dy
    ua, va = local(fp.a)
    ub, vb = local(fp.b)
    sep_u = (jnp.maximum(ua, ub) < lo_u) | (jnp.minimum(ua, ub) > hi_u)
    sep_v = (jnp.maximum(va, vb) < lo_v) | (jnp.minimum(va, vb) > hi_v)
    nu, nv = va - vb, ub - ua                                           # the edge's normal
    edge_p = nu * ua + nv * va
    cp = jnp.stack([nu * cu + nv * cv for cu in (lo_u, hi_u) for cv in (lo_v, hi_v)], axis=-1)
    sep_n = (cp.max(-1) < edge_p) | (cp.min(-1) > edge_p)
    no_edge = jnp.all(sep_u | sep_v | sep_n, axis=-1)
    # corners inside the map
    cu = jnp.array([lo_u, hi_u, hi_u, lo_u])
    cv = jnp.array([lo_v, lo_v, hi_v, hi_v])
    px, py = x + c * cu - s * cv, y + s * cu + c * cv                   # (..., 4)
    in_map = jnp.all((px >= fp.origin_xy[0]) & (px <= fp.upper_xy[0]) &
                     (py >= fp.origin_xy[1]) & (py <= fp.upper_xy[1]), axis=-1)
    # centre not inside a polygon
    centre_u = 0.5 * (fp.front_m - fp.rear_m)                           # the centre is on the axis
    cx, cy = poses[..., 0] + c[..., 0] * centre_u, poses[..., 1] + s[..., 0] * centre_u
    row, col, _ = geometry.pixel_index(jnp.stack([cx, cy], -1), fp.origin_xy, fp.resolution_m,
                                       fp.inside.shape, jnp)
    outside_obstacles = ~fp.inside[row, col]
    finite = jnp.all(jnp.isfinite(poses), axis=-1)
    return no_edge & in_map & outside_obstacles & finite


#: Edges the local exact test keeps (the nearest ones to a node); a multiple of 16.
LOCAL_EDGES = 32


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
    ab = fp.b - fp.a
    t = jnp.clip(jnp.sum((centre_xy - fp.a) * ab, -1) / jnp.maximum(jnp.sum(ab * ab, -1), 1e-12), 0.0, 1.0)
    dist = jnp.hypot(*(fp.a + t[:, None] * ab - centre_xy).T)                # (E,) point-segment distance
    neg, idx = jax.lax.top_k(-dist, n_edges + 1)
    near = fp.replace(a=fp.a[idx[:n_edges]], b=fp.b[idx[:n_edges]])
    # the (n + 1)-th nearest edge is out of reach: the n nearest hold every edge in reach
    return jax.lax.cond(-neg[n_edges] > radius_m, lambda: poses_clear(near, poses),
                        lambda: poses_clear(fp, poses))
