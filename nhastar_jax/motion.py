"""Vehicle, transition model of eq. (1), disc-cover collision check and the jitted batched expand.

This is the reusable core: `make_primitives` tabulates the paper's 18 motion primitives once,
`make_grid` turns an obstacle distance field into the collision grid, and `expand` /
`expand_batch` evaluate every action of one node (or of many nodes) in one jitted call.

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

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from nhastar_jax import geometry, runtime
from nhastar_jax.schema import ConfigError


@dataclasses.dataclass(frozen=True)
class Vehicle:
    """Vehicle body and steering limit; the reference point is the rear-axle centre."""
    wheelbase_m: float = 2.7
    length_m: float = 4.6
    width_m: float = 1.9
    rear_overhang_m: float = 0.9
    max_steer_rad: float = math.radians(40.0)

    @property
    def min_turn_radius_m(self) -> float:
        return self.wheelbase_m / math.tan(self.max_steer_rad)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def problems(self) -> list[tuple[str, str]]:
        """(field, message) for every dimension the vehicle model cannot represent."""
        out = [(k, "must be positive") for k in ("wheelbase_m", "length_m", "width_m", "max_steer_rad")
               if not getattr(self, k) > 0]
        if not 0 <= self.rear_overhang_m < self.length_m:
            out.append(("rear_overhang_m", "must lie in [0, length_m)"))
        if not self.max_steer_rad < math.radians(80):
            out.append(("max_steer_rad", f"must be below 80 deg (1.396 rad), got {self.max_steer_rad:g}: "
                                         "the bicycle model of eq. (1) needs a finite turning radius"))
        if not self.wheelbase_m < self.length_m - self.rear_overhang_m:
            out.append(("wheelbase_m", "must be less than length_m - rear_overhang_m (the front axle "
                                       "lies inside the body)"))
        return out


#: Upper bound on the disc cover's size (rows x cols): beyond it a single expansion costs more
#: than an exact footprint test and memory grows with no gain in accuracy.
MAX_DISCS = 256


@dataclasses.dataclass(frozen=True)
class MotionConfig:
    """Action set and collision model.

    Attributes:
      step_m: arc length of one primitive (the paper's d).
      substep_m: upper bound on the spacing of collision-checked poses along a primitive.
      n_steer: steering angles, evenly spaced over [-max, max] (9 gives -40..40 deg by 10).
      disc_rows, disc_cols: lattice of covering discs across and along the body. 1 x 4 is
        fast; tight cases (TPCAP) want a finer cover such as 4 x 12 on a 0.05 m grid.
      margin_m: guaranteed clearance of every checked sub-pose; in between, the clearance is
        a few millimetres less (`substep_clearance_m`, never negative: checked on use).
      short_step_m: near obstacles each action is cut to its longest free prefix of a
        multiple of this length; 0 turns it off.
      short_when: "all_blocked" cuts only at a node none of whose full arcs is free (a dead
        end); "any_blocked" cuts every action whose full arc collides, at every node, which
        tight lots need (manoeuvres of less than a full arc between obstacles).
    """
    step_m: float = 2.5
    substep_m: float = 0.1
    n_steer: int = 9
    disc_rows: int = 1
    disc_cols: int = 4
    margin_m: float = 0.02
    short_step_m: float = 0.5
    short_when: str = "all_blocked"

    def problems(self) -> list[tuple[str, str]]:
        out = []
        if not self.step_m > 0:
            out.append(("step_m", "must be positive"))
        if not 0 < self.substep_m <= self.step_m:
            out.append(("substep_m", "must lie in (0, step_m]"))
        elif self.step_m / self.substep_m > 1000:
            out.append(("substep_m", "gives more than 1000 checked poses per primitive"))
        if self.n_steer < 1:
            out.append(("n_steer", "must be at least 1"))
        if self.disc_rows < 1 or self.disc_cols < 1 or self.disc_rows * self.disc_cols > MAX_DISCS:
            out.append(("disc_rows", f"disc_rows and disc_cols must be >= 1 with at most {MAX_DISCS} discs"))
        if not self.margin_m >= 0:
            out.append(("margin_m", "must be >= 0"))
        if self.short_when not in ("all_blocked", "any_blocked"):
            out.append(("short_when", "must be 'all_blocked' or 'any_blocked'"))
        if not 0 <= self.short_step_m < self.step_m:
            out.append(("short_step_m", "must lie in [0, step_m)"))
        elif self.short_step_m > 0 and abs(self._short_ratio - round(self._short_ratio)) > 1e-6:
            out.append(("short_step_m", "must be a whole number of substeps (step_m / n_substeps)"))
        return out

    @property
    def _short_ratio(self) -> float:
        return self.short_step_m / (self.step_m / self.n_substeps)

    @property
    def short_substeps(self) -> int:
        """Sub-poses in a short arc (`short_step_m`); 0 when short arcs are off."""
        return int(round(self._short_ratio)) if self.short_step_m > 0 else 0

    @property
    def n_discs(self) -> int:
        return self.disc_rows * self.disc_cols

    @property
    def n_substeps(self) -> int:
        return max(1, math.ceil(self.step_m / self.substep_m - 1e-9))


@struct.dataclass
class Costs:
    """Step-cost weights (traced, so changing them does not recompile).

    cost = length * (1 + reverse_factor * [reverse]) + steer_w * |delta| / max * length
           + steer_change_w * |delta - delta_prev| / max + switch_m * [direction change]
    """
    reverse_factor: float = 0.5
    switch_m: float = 3.0
    steer_w: float = 0.1
    steer_change_w: float = 0.5

    def problems(self) -> list[tuple[str, str]]:
        # Negative weights would make some moves cheaper than their length: paths with
        # needless switches, and a heuristic that is no longer a lower bound.
        return [(f.name, "must be >= 0") for f in dataclasses.fields(self) if not getattr(self, f.name) >= 0]


def segment_cost(costs: Costs, length_m, direction, steer, prev_dir, prev_steer, max_steer_rad,
                 xp=jnp):
    """The step-cost formula (the one place it is written), for NumPy, JAX or floats.

    prev_dir = 0 marks the start node (no switch or steering-change cost). Broadcasts.
    """
    base = length_m * (1.0 + costs.reverse_factor * (direction < 0))
    steering = costs.steer_w * xp.abs(steer) / max_steer_rad * length_m
    started = prev_dir != 0
    change = costs.steer_change_w * xp.abs(steer - prev_steer) / max_steer_rad * started
    switch = costs.switch_m * (started & (direction != prev_dir))
    return base + steering + change + switch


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


@struct.dataclass
class Primitives:
    """Tabulated motion primitives, all relative to a node at the origin with heading 0.

    A = 2 * n_steer actions (forward first, then reverse), K substeps, D discs.
    """
    local_poses: jax.Array   # (A, K, 3) sub-poses; [:, -1] is the successor
    local_discs: jax.Array   # (A, K, D, 2) disc centres at each sub-pose
    steer: jax.Array         # (A,) steering angle [rad]
    direction: jax.Array     # (A,) +1 forward, -1 reverse
    body_discs: jax.Array    # (D, 2) disc centres at the node itself
    step_m: float = struct.field(pytree_node=False)
    max_steer_rad: float = struct.field(pytree_node=False)
    disc_radius_m: float = struct.field(pytree_node=False)
    # The body's guaranteed clearance between checked sub-poses [m] (`substep_clearance_m`).
    between_clearance_m: float = struct.field(pytree_node=False, default=0.0)


def arc_poses(steer: np.ndarray, direction: np.ndarray, s: np.ndarray,
              wheelbase_m: float) -> np.ndarray:
    """Exact solution of eq. (1) for constant steering: poses after arc length s.

    Eq. (1) is the forward-Euler step of the bicycle model; for constant steering its
    limit is the circular arc computed here in closed form.

    Args:
      steer, direction: (...,) steering [rad] and +-1; broadcast against s.
      s: (...,) travelled arc length [m], >= 0.

    Returns:
      (..., 3) local x, y, heading.
    """
    steer, direction, s = np.broadcast_arrays(np.asarray(steer, np.float64),
                                              np.asarray(direction, np.float64),
                                              np.asarray(s, np.float64))
    kappa = np.tan(steer) / wheelbase_m
    ds = direction * s
    th = ds * kappa
    small = np.abs(kappa) < 1e-9
    safe = np.where(small, 1.0, kappa)
    x = np.where(small, ds, np.sin(th) / safe)
    y = np.where(small, 0.0, (1.0 - np.cos(th)) / safe)
    return np.stack([x, y, th], axis=-1)


def arc_rows(poses: np.ndarray, direction, steer, length, spacing_m: float, wheelbase_m: float) -> np.ndarray:
    """Rows (N, 4) of x, y, heading (unwrapped), direction along the arcs that leave poses[i]
    with direction[i], steer[i] for length[i] [m], at most `spacing_m` apart; poses[0] itself
    is not a row."""
    length = np.asarray(length, np.float64).reshape(-1)
    if len(length) == 0:
        return np.zeros((0, 4))
    # one vectorised pass over every arc's samples (a loop per arc cost ~20 us each)
    k = np.maximum(1, np.ceil(length / spacing_m - 1e-9)).astype(np.int64)
    which = np.repeat(np.arange(len(k)), k)
    i = np.arange(1, len(which) + 1) - np.repeat(np.cumsum(k) - k, k)     # 1..k within each arc
    d = np.asarray(direction, np.float64).reshape(-1)[which]
    local = arc_poses(np.asarray(steer, np.float64).reshape(-1)[which], d, length[which] * i / k[which], wheelbase_m)
    p = np.asarray(poses, np.float64)[:-1][which]
    c, sn = np.cos(p[:, 2]), np.sin(p[:, 2])
    return np.stack([p[:, 0] + c * local[:, 0] - sn * local[:, 1], p[:, 1] + sn * local[:, 0] + c * local[:, 1],
                     p[:, 2] + local[:, 2], d], -1)


def steering_angles(vehicle: Vehicle, motion: MotionConfig) -> np.ndarray:
    """(n_steer,) angles evenly spaced over [-max, max]; a single angle is straight ahead."""
    if motion.n_steer == 1:
        return np.zeros(1)
    return np.linspace(-vehicle.max_steer_rad, vehicle.max_steer_rad, motion.n_steer)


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


def make_primitives(vehicle: Vehicle = Vehicle(), motion: MotionConfig = MotionConfig()) -> Primitives:
    """Tabulate the action set: n_steer steering angles x {forward, reverse}.

    Raises:
      ConfigError: checking at sub-poses would not keep the body clear between them
        (`substep_clearance_m` < 0): a smaller `substep_m` or a larger `margin_m` is needed.
    """
    why = substep_problem(vehicle, motion)
    if why:
        raise ConfigError(f"motion: field 'substep_m' {why}")
    between = substep_clearance_m(vehicle, motion)
    steer = steering_angles(vehicle, motion)
    steer = np.concatenate([steer, steer])
    direction = np.concatenate([np.ones(motion.n_steer), -np.ones(motion.n_steer)])
    k = motion.n_substeps
    s = motion.step_m * np.arange(1, k + 1) / k
    poses = arc_poses(steer[:, None], direction[:, None], s[None, :], vehicle.wheelbase_m)
    discs = disc_cover(vehicle, motion)
    cx, cy = discs.centers_m[:, 0], discs.centers_m[:, 1]
    c, sn = np.cos(poses[..., None, 2]), np.sin(poses[..., None, 2])
    dx = poses[..., None, 0] + c * cx - sn * cy
    dy = poses[..., None, 1] + sn * cx + c * cy
    body = discs.centers_m
    # The tabulated primitives obey the travel bound behind `between` (a chord is never
    # longer than its arc; the node itself comes before the first sub-pose).
    centres = np.concatenate([np.broadcast_to(body, (len(steer), 1) + body.shape),
                              np.stack([dx, dy], axis=-1)], axis=1)           # (A, K + 1, D, 2)
    travel = float(np.linalg.norm(np.diff(centres, axis=1), axis=-1).max())
    assert travel <= sweep_bound_m(vehicle, motion, body) + 1e-9, travel
    return Primitives(
        local_poses=jnp.asarray(poses, jnp.float32),
        local_discs=jnp.asarray(np.stack([dx, dy], axis=-1), jnp.float32),
        steer=jnp.asarray(steer, jnp.float32),
        direction=jnp.asarray(direction, jnp.float32),
        body_discs=jnp.asarray(body, jnp.float32),
        step_m=float(motion.step_m),
        max_steer_rad=float(vehicle.max_steer_rad),
        disc_radius_m=float(discs.radius_m),
        between_clearance_m=float(between))


#: Point sets at least this large compute their pixel indices apart from the gather
#: (`points_free_xy`, `runtime.apart`); below it the conditional's own cost (~3 us on the
#: paper car's 1,800 disc centres) outweighs the gain.
SPLIT_INDEX_MIN = 4096


@struct.dataclass
class Grid:
    """Collision grid: True where a disc centre is provably clear (see module docstring).

    Row i covers y in [oy + i*res, oy + (i+1)*res); column j covers x likewise.
    """
    free: jax.Array          # (H, W) bool
    origin_xy: jax.Array     # (2,) float32 [m]
    resolution_m: float = struct.field(pytree_node=False)


def free_mask(distance_m: np.ndarray, resolution_m: float, disc_radius_m: float,
              margin_m: float) -> np.ndarray:
    """Pixels whose centre clearance proves a disc anywhere in the pixel is clear."""
    need = disc_radius_m + resolution_m / math.sqrt(2.0) + margin_m
    return np.asarray(distance_m) >= need


def make_grid(distance_m: np.ndarray, origin_xy, resolution_m: float,
              prims: Primitives, motion: MotionConfig = MotionConfig()) -> Grid:
    """Build the collision grid from an exact distance field (geometry.distance_field)."""
    free = free_mask(distance_m, resolution_m, prims.disc_radius_m, motion.margin_m)
    return Grid(free=jnp.asarray(free), origin_xy=jnp.asarray(origin_xy, jnp.float32),
                resolution_m=float(resolution_m))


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


class Successors(NamedTuple):
    """All successors of one node, fixed shapes (A actions, K substeps)."""
    pose: jax.Array    # (A, 3) end poses, heading wrapped to [-pi, pi)
    path: jax.Array    # (A, K, 3) intermediate poses, last one equal to `pose`
    cost: jax.Array    # (A,) step cost
    valid: jax.Array   # (A,) bool: every sub-pose inside the map and collision-free


def step_costs(prims: Primitives, costs: Costs, prev_dir: jax.Array,
               prev_steer: jax.Array) -> jax.Array:
    """(A,) step costs of every action after an action with (prev_dir, prev_steer).

    prev_dir = 0 marks the start node (no switch or steering-change cost).
    """
    return segment_cost(costs, prims.step_m, prims.direction, prims.steer, prev_dir, prev_steer,
                        prims.max_steer_rad)


def expand(prims: Primitives, grid: Grid, pose: jax.Array, prev_dir: jax.Array,
           prev_steer: jax.Array, costs: Costs = Costs()) -> Successors:
    """Evaluate every action of one node (see `expand_subposes`, which also returns each
    sub-pose's verdict)."""
    return expand_subposes(prims, grid, pose, prev_dir, prev_steer, costs)[0]


def expand_subposes(prims: Primitives, grid: Grid, pose: jax.Array, prev_dir: jax.Array,
                    prev_steer: jax.Array, costs: Costs = Costs()) -> tuple[Successors, jax.Array]:
    """Evaluate every action of one node.

    Args:
      prims: tabulated primitives (`make_primitives`).
      grid: collision grid (`make_grid`).
      pose: (3,) node pose x [m], y [m], heading [rad].
      prev_dir: scalar, direction of the action that reached the node (+1, -1, 0 at start).
      prev_steer: scalar, its steering angle [rad].
      costs: step-cost weights.

    Returns:
      Successors with fixed shapes (NaN/inf poses and poses off the map are invalid), and the
      (A, K) bool verdict of every sub-pose (inside the map and collision-free).
    """
    pose = jnp.asarray(pose, jnp.float32)
    path = poses_to_world(pose, prims.local_poses)
    dx, dy = _to_world(pose, prims.local_discs)                      # (A, K, D) each
    sub = points_free_xy(grid, dx, dy).all(axis=-1) & jnp.all(jnp.isfinite(pose))   # (A, K)
    cost = step_costs(prims, costs, prev_dir, prev_steer)
    return Successors(pose=path[:, -1], path=path, cost=cost, valid=sub.all(axis=-1)), sub


expand_jit = jax.jit(expand)
"""Jitted `expand`; compiles once per (primitive table, grid) shape."""

expand_batch = jax.jit(jax.vmap(expand, in_axes=(None, None, 0, 0, 0, None)))
"""Batched `expand`: poses (B, 3), prev_dir (B,), prev_steer (B,) -> Successors with a leading B."""


class NodeExpander:
    """`expand` (or `expand_batch`) with the primitives, the grid and the cost weights bound:
    for code that expands many nodes on one map, as a search does.

    `expander(pose, prev_dir, prev_steer)` returns the same `Successors` as `expand_jit(prims,
    grid, pose, prev_dir, prev_steer, costs)`, as NumPy arrays (views of one buffer). It goes
    in as one (5,) vector and comes back as one buffer, and the bound tables are not flattened
    again on every call. Each argument and result array of a jitted call costs dispatch time:
    one paper-car node takes ~20 us this way against ~35 us for `expand_jit` (same run,
    `scripts/bench_expand.py`). `expander.batch(poses (B, 3), prev_dir (B,), prev_steer (B,))`
    does the same for B nodes; a batch is bound by its grid lookups, so it gains nothing there.
    Either compiles once per map and per batch size.
    """

    def __init__(self, prims: Primitives, grid: Grid, costs: Costs = Costs()):
        self.prims, self.grid, self.costs = prims, grid, costs
        n_act, n_sub = int(prims.local_poses.shape[0]), int(prims.local_poses.shape[1])
        self._shape = (n_act, n_sub)
        w = jax.tree_util.tree_map(jnp.float32, costs)

        def packed(q):                           # q (5,): x, y, heading, prev_dir, prev_steer
            s = expand(prims, grid, q[:3], q[3], q[4], w)
            return jnp.concatenate([s.pose.ravel(), s.path.ravel(), s.cost, s.valid.astype(jnp.float32)])
        self._fn = jax.jit(packed)
        # a batch is bound by its grid lookups, not by dispatch: its fields come back apart
        # (one buffer would cost a copy of every path: 6.4 against 5.7 us per node at 256)
        self._batch = jax.jit(jax.vmap(lambda q: expand(prims, grid, q[:3], q[3], q[4], w)))

    def _unpack(self, flat: np.ndarray) -> Successors:
        a, k = self._shape
        i = [0, 3 * a, 3 * a + 3 * a * k, 3 * a + 3 * a * k + a]
        return Successors(pose=flat[:i[1]].reshape(a, 3), path=flat[i[1]:i[2]].reshape(a, k, 3),
                          cost=flat[i[2]:i[3]], valid=flat[i[3]:] > 0.5)

    def __call__(self, pose, prev_dir, prev_steer) -> Successors:
        q = np.empty(5, np.float32)
        q[:3] = pose
        q[3], q[4] = prev_dir, prev_steer
        return self._unpack(np.asarray(self._fn(q)))

    def batch(self, poses, prev_dir, prev_steer) -> Successors:
        poses = np.asarray(poses, np.float32)
        q = np.empty((poses.shape[0], 5), np.float32)
        q[:, :3], q[:, 3], q[:, 4] = poses, prev_dir, prev_steer
        return Successors(*(np.asarray(v) for v in self._batch(q)))
