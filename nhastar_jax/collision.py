"""The collision model: a disc cover of the body on a distance grid, conservative by
construction, and the bound that keeps it safe between checked sub-poses.

Collision model (conservative by construction). The body rectangle is split into a lattice
of `disc_rows` x `disc_cols` equal cells, each covered by the disc through its corners. A pixel of `Grid.free` is True only when the exact
distance from its centre to every obstacle (and to the map boundary) is at least
`r + res/sqrt(2) + margin`; since the distance function is 1-Lipschitz, any disc centre that
falls in a free pixel has true clearance >= `r + margin`, so its disc, and with all discs the
whole rectangle, misses every obstacle by at least `margin`. Conversely any pose whose
rectangle touches an obstacle has a disc centre within `r` of it and is always rejected.
What the cover costs is conservatism: a pose is rejected when an obstacle comes closer than
the disc overhang (`lateral_overhang_m` sideways, `end_overhang_m` at the bumpers) plus
`res*sqrt(2) + margin`.

Between checked sub-poses (`substep_clearance_m`). Sub-poses, of a primitive or of an analytic
shot, are at most `substep_m` apart in rear-axle arc length, and the path between two of them is
one arc (a shot's segment ends, its cusps among them, are checked sub-poses too), so a disc
centre travels at most L = `sweep_bound_m` between two of them, bulging at most
sag <= L * dtheta / 8 off their chord (dtheta the heading change over one substep).
The discs of radius r + margin at the two checked centres contain every disc of radius
sqrt((r + margin)^2 - (L/2)^2) - sag about a point of that path, so the body keeps clearance
`margin - (r + margin - sqrt((r + margin)^2 - (L/2)^2) + sag)` in between: a few millimetres
less than `margin`, because the discs are wide. `make_primitives` refuses a vehicle and motion
config for which that clearance would be negative (the body could touch between sub-poses).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from nhastar_jax import geometry, runtime

if TYPE_CHECKING:
    from nhastar_jax.motion import MotionConfig, Primitives, Vehicle

#: Point sets at least this large compute their pixel indices apart from the gather
#: (`points_free_xy`, `runtime.apart`); below it the conditional's own cost (~3 us on the
#: paper car's 1,800 disc centres) outweighs the gain.
SPLIT_INDEX_MIN = 4096


class Discs(NamedTuple):
    """Disc cover of the body in the vehicle frame."""
    centers_m: np.ndarray    # (D, 2) x forward from the rear axle, y to the left
    radius_m: float
    lateral_overhang_m: float
    end_overhang_m: float


def disc_cover(vehicle: Vehicle, motion: "MotionConfig") -> Discs:
    """Cover the body rectangle with a rows x cols lattice of equal discs."""
    rows, cols = motion.disc_rows, motion.disc_cols
    seg_l, seg_w = vehicle.length_m / cols, vehicle.width_m / rows
    r = math.hypot(0.5 * seg_l, 0.5 * seg_w)
    xs = -vehicle.rear_overhang_m + seg_l * (np.arange(cols) + 0.5)
    ys = -0.5 * vehicle.width_m + seg_w * (np.arange(rows) + 0.5)
    centers = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    return Discs(centers, r, r - 0.5 * seg_w, r - 0.5 * seg_l)


def sweep_bound_m(vehicle: Vehicle, motion: MotionConfig, points_m: np.ndarray) -> float:
    """Longest path any of `points_m` (P, 2; vehicle frame) travels between checked sub-poses.

    Sub-poses are at most `substep_m` apart in rear-axle arc length (primitives and analytic
    shots alike). At curvature k the body turns about (0, 1/k), so a point p moves
    |(k p_x, k p_y - 1)| times as far as the rear axle; that norm is convex in k, so over
    |k| <= k_max its maximum sits at full lock to one side or the other (1 when straight).
    """
    p = np.asarray(points_m, np.float64).reshape(-1, 2)
    k = math.tan(vehicle.max_steer_rad) / vehicle.wheelbase_m
    ratio = max(1.0, float(np.max(np.hypot(k * p[:, 0], np.abs(k * p[:, 1]) + 1.0))))
    return motion.substep_m * ratio


def substep_clearance_m(vehicle: Vehicle, motion: MotionConfig) -> float:
    """Clearance of the body between two checked sub-poses that the disc cover passed [m].

    See the module docstring: with L the disc centres' longest path between sub-poses and the
    path's sag off its chord at most L * dtheta / 8 (an arc turning by dtheta), the two checked
    discs of radius r + margin cover a disc of radius sqrt((r + margin)^2 - (L/2)^2) - sag about
    every point in between. Negative means the body could touch an obstacle in between.
    """
    discs = disc_cover(vehicle, motion)
    length = sweep_bound_m(vehicle, motion, discs.centers_m)
    dtheta = motion.substep_m * math.tan(vehicle.max_steer_rad) / vehicle.wheelbase_m
    outer = discs.radius_m + motion.margin_m
    if length / 2 >= outer:
        return -math.inf
    return math.sqrt(outer ** 2 - (length / 2) ** 2) - length * dtheta / 8 - discs.radius_m


def substep_problem(vehicle: Vehicle, motion: MotionConfig) -> str | None:
    """Why checking at sub-poses would not keep the body clear between them (the message of
    field `substep_m`), or None when `substep_clearance_m` is >= 0."""
    between = substep_clearance_m(vehicle, motion)
    if between >= 0:
        return None
    gap = (f"clearance {between:.3f} m" if math.isfinite(between) else
           "the discs of two checked poses do not even meet half-way")
    return (f"{motion.substep_m:g} m is too coarse for margin_m {motion.margin_m:g} m and the "
            f"{motion.disc_rows} x {motion.disc_cols} disc cover: the body could touch an obstacle "
            f"between checked poses ({gap}); lower substep_m or raise margin_m")


@struct.dataclass
class Grid:
    """Collision grid: True where a disc centre is provably clear (see module docstring).

    Row i covers y in [oy + i*res, oy + (i+1)*res); column j covers x likewise.
    """
    free: jax.Array          # (H, W) bool
    origin_xy: jax.Array     # (2,) float32 [m]
    resolution_m: float = struct.field(pytree_node=False)


def free_need(resolution_m: float, disc_radius_m: float, margin_m: float) -> float:
    """The clearance [m] a pixel centre needs for every disc centred in its pixel to be clear."""
    return disc_radius_m + resolution_m / math.sqrt(2.0) + margin_m


def free_mask(distance_m: np.ndarray, resolution_m: float, disc_radius_m: float,
              margin_m: float) -> np.ndarray:
    """Pixels whose centre clearance proves a disc anywhere in the pixel is clear."""
    return np.asarray(distance_m) >= free_need(resolution_m, disc_radius_m, margin_m)


def grid_of(free: np.ndarray, origin_xy, resolution_m: float) -> Grid:
    """The collision grid of a free mask (`free_mask`, or `problem`'s by row intervals)."""
    return Grid(free=jnp.asarray(free), origin_xy=jnp.asarray(origin_xy, jnp.float32),
                resolution_m=float(resolution_m))


def make_grid(distance_m: np.ndarray, origin_xy, resolution_m: float,
              prims: Primitives, motion: MotionConfig) -> Grid:
    """Build the collision grid from an exact distance field (geometry.distance_field)."""
    return grid_of(free_mask(distance_m, resolution_m, prims.disc_radius_m, motion.margin_m),
                   origin_xy, resolution_m)


def points_free(grid: Grid, xy: jax.Array) -> jax.Array:
    """(..., 2) disc centres -> (...,) bool: inside the map, finite and clear."""
    return points_free_xy(grid, xy[..., 0], xy[..., 1])


def points_free_xy(grid: Grid, x: jax.Array, y: jax.Array) -> jax.Array:
    """`points_free` of disc centres given as separate x and y arrays (the same verdicts;
    XLA:CPU vectorises it, see `geometry.pixel_index_xy`)."""
    h, w = grid.free.shape
    shape = jnp.broadcast_shapes(jnp.shape(x), jnp.shape(y))

    def index():
        row, col, inside = geometry.pixel_index_xy(x, y, grid.origin_xy, grid.resolution_m, (h, w), jnp)
        return jnp.broadcast_to(row * w + col, shape), jnp.broadcast_to(inside, shape)

    def off_map():      # a non-finite origin puts every point off the map, as `index` would
        return jnp.zeros(shape, jnp.int32), jnp.zeros(shape, bool)

    if math.prod(shape) < SPLIT_INDEX_MIN:
        idx, inside = index()
    else:
        # not fused into the gather's loop (runtime.apart); the predicate is the grid's only
        idx, inside = runtime.apart(jnp.all(jnp.isfinite(grid.origin_xy)), index, off_map)
    return inside & grid.free.reshape(-1)[idx]


def _cos_sin(theta: jax.Array):
    # The barrier keeps XLA from fusing the scalar cos/sin into every element of the
    # broadcasts below, which would evaluate them thousands of times per node.
    return jax.lax.optimization_barrier((jnp.cos(theta), jnp.sin(theta)))


def _to_world(pose: jax.Array, local_xy: jax.Array):
    """Local points (..., 2) of a pose's frame -> world x, y (...) as two arrays."""
    c, s = _cos_sin(pose[2])
    x = pose[0] + c * local_xy[..., 0] - s * local_xy[..., 1]
    y = pose[1] + s * local_xy[..., 0] + c * local_xy[..., 1]
    return x, y


def poses_to_world(pose: jax.Array, local: jax.Array) -> jax.Array:
    """Local poses (..., 3) of a pose's frame -> world poses (..., 3), headings in [-pi, pi)."""
    x, y = _to_world(pose, local[..., :2])
    th = jnp.mod(pose[2] + local[..., 2] + jnp.pi, 2.0 * jnp.pi) - jnp.pi
    return jnp.stack([x, y, th], axis=-1)


def pose_free(prims: Primitives, grid: Grid, pose: jax.Array) -> jax.Array:
    """Single pose (3,) -> scalar bool, True when the whole body is provably clear."""
    return jnp.all(points_free_xy(grid, *_to_world(pose, prims.body_discs)))


def many_poses_free(prims: Primitives, grid: Grid, poses: jax.Array) -> jax.Array:
    """(..., 3) poses -> (...) bool: `pose_free` for many poses at once, written with
    broadcasting (no per-pose barrier: here every cos/sin is needed once anyway)."""
    c, s = jnp.cos(poses[..., 2])[..., None], jnp.sin(poses[..., 2])[..., None]
    bx, by = prims.body_discs[:, 0], prims.body_discs[:, 1]
    return jnp.all(points_free_xy(grid, poses[..., 0, None] + c * bx - s * by,
                                  poses[..., 1, None] + s * bx + c * by), axis=-1)


poses_free = jax.jit(many_poses_free)
"""(N, 3) poses -> (N,) bool; jitted `many_poses_free` (same result as `pose_free` per pose)."""
