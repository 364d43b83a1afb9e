"""Vehicle, transition model of eq. (1), disc-cover collision check and the jitted batched expand.

This is the reusable core: `make_primitives` tabulates the paper's 18 motion primitives once,
`make_grid` turns an obstacle distance field into the collision grid, and `expand` /
`expand_batch` evaluate every action of one node (or of many nodes) in one jitted call.

The disc cover, the collision grid and the bound between checked sub-poses are `collision`'s
(re-exported here).
"""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from nhastar_jax.collision import (Discs, Grid, disc_cover, free_mask, make_grid, many_poses_free, poses_free,  # noqa: F401
                                   points_free, points_free_xy, pose_free, poses_to_world, substep_clearance_m,
                                   substep_problem, sweep_bound_m)
from nhastar_jax.collision import SPLIT_INDEX_MIN, _cos_sin, _to_world  # noqa: F401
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
        # a car's size, not a ship's or a toy's (the cover and the grids are built for one)
        for k, lo, hi in (("wheelbase_m", 0.3, 20.0), ("length_m", 0.5, 30.0), ("width_m", 0.3, 10.0)):
            if getattr(self, k) > 0 and not lo <= getattr(self, k) <= hi:
                out.append((k, f"must lie in [{lo:g}, {hi:g}] m for a road vehicle, got {getattr(self, k):g}"))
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
#: Upper bound on the steering angles per gear (each node's step evaluates 2 x this many arcs).
MAX_STEER_ANGLES = 64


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
        if not 1 <= self.n_steer <= MAX_STEER_ANGLES:
            out.append(("n_steer", f"must lie in 1..{MAX_STEER_ANGLES} (2 x n_steer actions per node)"))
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
