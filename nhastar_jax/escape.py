"""Boxed-in starts and goals: a tiny slot is parked as the reverse of leaving it.

A pose is *boxed in* when none of the search's primitives leaves it collision-free, neither a
full arc nor a short one, by the disc cover or the exact footprint test. TPCAP Case 7's goal
is one: a parallel slot 0.5 m longer than the car with the kerb 0.17 m from its side, where the
goal can move only -0.05 ... +0.15 m along its axis by the search's exact test. Hybrid A* cannot
end at such a goal (its last motion would be shorter than any primitive) nor start from such a
start. Parking systems plan tiny slots as the exit manoeuvre driven backwards (Vorobieva et al.,
"Automatic parallel parking in tiny spots", IEEE T-ITS 2015); `escape` does that by search:

* moves are arcs of 2 x `n_steer` steering angles, each tried at its longest collision-free
  length up to `arc_m` ("drive until blocked") and at every multiple of `step_m` below that;
* they are sampled every `substep_m` (0.01 m), so the exact test's allowance for the body's
  sweep between samples is 0.02 m (TPCAP car) instead of 0.09 m at the search's 0.1 m
  sub-poses: that allowance, not the margin, is what boxed the goal in;
* uniform-cost search on length + `switch_m` per gear change over cells of `xy_cell_m` x
  `yaw_cell_deg` (a dict: only visited cells are stored), then, while that leaves no way out,
  over cells of half the size (`refinements`); no heuristic, since where the way out is
  depends on the slot;
* it stops at the cheapest pose with room: clear by the search's own test (the cover, or the
  exact test at its clearance) with a full-length primitive free.

`plan` (search.py) escapes first from whichever end is boxed in, plans between the poses with
room, and joins the pieces (a goal's escape reversed in time: order and gears flipped). With
`after_exhausted` it does the same for an end without room once the search, refinement
included, has exhausted its open list: the tight parallel slots whose in-slot manoeuvre the
closed cells cannot express. A query the search solves, or whose ends have room, plans exactly
as before.
"""
from __future__ import annotations

import dataclasses
import functools
import heapq
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nhastar_jax import exact, geometry
from nhastar_jax.motion import (
    Costs,
    MotionConfig,
    Vehicle,
    arc_poses,
    arc_rows,
    expand_subposes,
    poses_to_world,
    segment_cost,
    steering_angles,
    sweep_bound_m,
)

__all__ = ["EscapeConfig", "Escape", "boxed", "has_room", "escape", "move_rows", "reverse_rows", "cost_of"]


@dataclasses.dataclass(frozen=True)
class EscapeConfig:
    """How a start or goal without room is left (module docstring).

    Attributes:
      enabled: escape boxed-in ends before searching (off: no escape at all).
      after_exhausted: also escape an end without room (no full-length primitive free) when
        the search, refinement included, exhausted its open list: the in-slot manoeuvres of
        tight parallel slots that the closed cells cannot express.
      substep_m: sample spacing of the moves [m]; the exact test grows the body by the
        margin plus half the longest path a body corner travels between two samples.
      arc_m: longest move [m].
      step_m: moves are also tried at every multiple of this below their free length [m].
      n_steer: steering angles per gear, evenly spaced over [-max, max] (odd: 0 included).
      xy_cell_m, yaw_cell_deg: the escape's closed-list cells; when they leave no way out,
        it searches again with cells halved, `refinements` times (coarse cells find roomy
        exits fast, fine ones the tiny-slot shuffles).
      switch_m: cost of a gear change, in metres of travel.
      max_expansions: the escape's own budget over all its cell sizes (the plan's time limit
        applies as well).
    """
    enabled: bool = True
    after_exhausted: bool = True
    substep_m: float = 0.01
    arc_m: float = 0.5
    step_m: float = 0.1
    n_steer: int = 5
    xy_cell_m: float = 0.12
    yaw_cell_deg: float = 2.0
    refinements: int = 2
    switch_m: float = 0.2
    max_expansions: int = 20000

    def problems(self):
        out = [(k, "must be positive") for k in ("substep_m", "arc_m", "step_m", "xy_cell_m",
                                                 "yaw_cell_deg") if not getattr(self, k) > 0]
        if not self.switch_m >= 0:
            out.append(("switch_m", "must be >= 0"))
        if self.n_steer < 1:
            out.append(("n_steer", "must be at least 1"))
        if not 0 <= self.refinements <= 6:
            out.append(("refinements", "must lie in 0..6"))
        if self.max_expansions < 1:
            out.append(("max_expansions", "must be at least 1"))
        if self.substep_m > 0 and self.arc_m / self.substep_m > 1000:
            out.append(("substep_m", "gives more than 1000 samples per move (arc_m / substep_m)"))
        if self.substep_m > 0 and self.step_m < self.substep_m:
            out.append(("step_m", "must be at least substep_m"))
        return out


class Escape(NamedTuple):
    """A way out of a boxed-in pose, in the order it is driven away from that pose."""
    poses: np.ndarray       # (M + 1, 3) the boxed pose, then the end of each move
    direction: np.ndarray   # (M,) +1 / -1
    steer: np.ndarray       # (M,) steering angle [rad]
    length: np.ndarray      # (M,) arc length [m]
    expansions: int
    open_list_nodes: int


class _Moves(NamedTuple):
    local: np.ndarray       # (A, S, 3) sub-poses of every move in the vehicle frame
    direction: np.ndarray   # (A,)
    steer: np.ndarray       # (A,)


@functools.lru_cache(maxsize=8)
def _moves(vehicle: Vehicle, cfg: EscapeConfig) -> _Moves:
    steer = steering_angles(vehicle, MotionConfig(n_steer=cfg.n_steer))
    steer = np.concatenate([steer, steer])
    direction = np.repeat([1.0, -1.0], cfg.n_steer)
    n_sub = int(round(cfg.arc_m / cfg.substep_m))
    s = cfg.arc_m * np.arange(1, n_sub + 1) / n_sub
    local = arc_poses(steer[:, None], direction[:, None], s[None, :], vehicle.wheelbase_m)
    return _Moves(local.astype(np.float32), direction, steer)


def clearance_m(problem, cfg: EscapeConfig) -> float:
    """The exact test's clearance for moves sampled every `cfg.substep_m`: the margin plus
    half the longest path a body corner travels between two samples."""
    v, m = problem.vehicle, problem.motion
    corners = geometry.footprint_corners(np.zeros(3), v.length_m, v.width_m, v.rear_overhang_m)[0]
    travel = sweep_bound_m(v, dataclasses.replace(m, substep_m=cfg.substep_m), corners)
    return m.margin_m + 0.5 * travel


def _search_free(problem, pose):
    """(A, K) sub-poses of the search's primitives from `pose` that each of its tests clears
    (the cover, the exact test at the search's clearance), and whether `pose` itself is clear."""
    succ, sub = expand_subposes(problem.prims, problem.grid, pose, 0.0, 0.0, Costs())
    fp = problem.footprint
    reach = exact.reach_m(fp, float(problem.prims.step_m))
    ex = exact.poses_clear_near(fp, succ.path, pose[:2], reach)
    here = exact.poses_clear(fp, pose[None])[0]
    return (sub, ex), here


def _any_clear(tests, n: int):
    """Some primitive whose first `n` sub-poses one of the tests clears (as the search
    decides: search/step.py)."""
    return jnp.any(functools.reduce(jnp.logical_or, [jnp.all(t[:, :n], axis=-1) for t in tests]))


def _room(problem_arrays, pose):
    """`pose` is clear by the search's tests and so is a full-length primitive from it."""
    tests, here = _search_free(problem_arrays, pose)
    return here & _any_clear(tests, tests[0].shape[1])


@functools.lru_cache(maxsize=16)
def _boxed_fn(short: int):
    def boxed_fn(problem_arrays, pose):
        tests, _ = _search_free(problem_arrays, pose)
        return ~_any_clear(tests, short)
    return jax.jit(boxed_fn)


class _Arrays(NamedTuple):
    """The parts of a Problem the jitted functions read (a pytree)."""
    prims: object
    grid: object
    footprint: object


def _arrays(problem) -> _Arrays:
    return _Arrays(problem.prims, problem.grid, problem.footprint)


_room_jit = jax.jit(_room)


def has_room(problem, pose) -> bool:
    """True when the search's tests clear `pose` and a full-length primitive from it (the
    escape's goal)."""
    return bool(_room_jit(_arrays(problem), jnp.asarray(np.asarray(pose, np.float32))))


def boxed(problem, pose) -> bool:
    """True when no primitive of the search (full, or short when configured) leaves `pose`
    collision-free by the search's tests."""
    fn = _boxed_fn(problem.motion.short_substeps or problem.motion.n_substeps)
    return bool(fn(_arrays(problem), jnp.asarray(np.asarray(pose, np.float32))))


@functools.lru_cache(maxsize=16)
def _step_fn(cfg: EscapeConfig, vehicle: Vehicle, clear_m: float):
    mv = _moves(vehicle, cfg)
    local = jnp.asarray(mv.local)

    def escape_step(arrays: _Arrays, pose):
        """Every move from `pose`, sampled (A, S, 3), its samples' verdict (A, S) by the
        exact test at `clear_m`, and whether `pose` has room (module docstring)."""
        fp = arrays.footprint
        sub = poses_to_world(pose, local)
        reach = cfg.arc_m + math.hypot(max(fp.front_m, fp.rear_m) + clear_m, fp.half_width_m + clear_m)
        near = exact.poses_clear_near(fp.replace(clearance_m=clear_m), sub, pose[:2], reach)
        return sub, near, _room(arrays, pose)
    return jax.jit(escape_step)


def _step_for(problem, cfg: EscapeConfig):
    return _step_fn(cfg, problem.vehicle, float(clearance_m(problem, cfg)))


def warmup(problem, cfg: EscapeConfig) -> None:
    """Compile the escape's jitted step for this map (before any clock; once per problem)."""
    key = ("escape", cfg)
    if key in problem.warmed:
        return
    step = _step_for(problem, cfg)
    jax.block_until_ready(step(_arrays(problem), jnp.asarray(np.asarray(problem.scenario.start, np.float32))))
    problem.warmed.add(key)


def escape(problem, cfg: EscapeConfig, pose, deadline_s: float) -> tuple[Escape | None, str, int]:
    """Search from `pose` for the cheapest pose with room (module docstring), with the
    configured cells and then, while there is no way out, cells of half the size.

    Returns:
      (the escape, "", expansions) or (None, why it failed, expansions): no way out, its
      expansion budget, or `deadline_s` (a `time.perf_counter()` value) passed.
    """
    spent = opened = 0
    for level in range(cfg.refinements + 1):
        size = 0.5 ** level
        esc, why, n, n_open = _escape(problem, cfg, pose, deadline_s, cfg.xy_cell_m * size,
                                      math.radians(cfg.yaw_cell_deg) * size, cfg.max_expansions - spent)
        spent, opened = spent + n, opened + n_open
        if esc is not None:        # counts over every cell size tried
            return esc._replace(expansions=spent, open_list_nodes=opened), "", spent
        if not why.startswith("no way out"):
            break
    cells = f"{cfg.xy_cell_m * size:g} m x {cfg.yaw_cell_deg * size:g} deg cells"
    return None, (f"no way out with {cells} (escape exhausted)" if why.startswith("no way out") else why), spent


def _escape(problem, cfg: EscapeConfig, pose, deadline_s: float, xy_cell: float, yaw_cell: float,
            budget: int) -> tuple[Escape | None, str, int, int]:
    """One uniform-cost search out of `pose` over cells of xy_cell [m] x yaw_cell [rad]:
    (escape or None, why not, expansions, nodes opened)."""
    step = _step_for(problem, cfg)
    arrays = _arrays(problem)
    mv = _moves(problem.vehicle, cfg)
    n_sub = mv.local.shape[1]
    per_step = max(1, int(round(cfg.step_m / cfg.substep_m)))
    dirs, steers = mv.direction.tolist(), mv.steer.tolist()

    def cell(p):
        return (math.floor(p[0] / xy_cell), math.floor(p[1] / xy_cell),
                math.floor((p[2] % (2 * math.pi)) / yaw_cell))

    root = tuple(float(v) for v in pose)
    poses, g, parent, move = [root], [0.0], [-1], [None]      # move: (direction, steer, length)
    best = {cell(root): 0.0}
    heap = [(0.0, 0)]
    expanded = 0
    while heap:
        if expanded >= budget:
            return None, f"escape budget reached ({cfg.max_expansions} expansions)", expanded, len(poses)
        if time.perf_counter() > deadline_s:
            return None, "time limit reached while escaping", expanded, len(poses)
        cost, nid = heapq.heappop(heap)
        if cost > best.get(cell(poses[nid]), math.inf):
            continue
        expanded += 1
        sub, free, room = step(arrays, jnp.asarray(np.asarray(poses[nid], np.float32)))
        if bool(room) and nid > 0:
            chain = []
            while nid >= 0:
                chain.append(nid)
                nid = parent[nid]
            chain = chain[::-1]
            ms = [move[i] for i in chain[1:]]
            return Escape(np.asarray([poses[i] for i in chain], np.float64),
                          np.asarray([m[0] for m in ms]), np.asarray([m[1] for m in ms]),
                          np.asarray([m[2] for m in ms]), expanded, len(poses)), "", expanded, len(poses)
        sub, free = np.asarray(sub), np.asarray(free)
        n_free = np.cumprod(free, axis=1).sum(axis=1).tolist()
        last_dir = move[nid][0] if move[nid] is not None else 0.0
        for a, nf in enumerate(n_free):
            if nf < 1:
                continue
            switch = cfg.switch_m if last_dir not in (0.0, dirs[a]) else 0.0
            for k in sorted({nf, *range(per_step, nf, per_step)}):
                q = tuple(float(v) for v in sub[a, k - 1])
                c = cell(q)
                length = k * cfg.arc_m / n_sub
                g2 = g[nid] + length + switch
                if g2 < best.get(c, math.inf):
                    best[c] = g2
                    poses.append(q)
                    g.append(g2)
                    parent.append(nid)
                    move.append((dirs[a], steers[a], length))
                    heapq.heappush(heap, (g2, len(poses) - 1))
    return None, "no way out (escape exhausted)", expanded, len(poses)


def move_rows(poses: np.ndarray, direction, steer, length, spacing_m: float, wheelbase_m: float) -> np.ndarray:
    """Dense rows (N, 4) of x, y, heading, direction along moves from poses[:-1] (the first
    row, poses[0], takes the first move's direction); rows at most `spacing_m` apart."""
    first = np.array([[*poses[0], direction[0] if len(direction) else 1.0]])
    out = np.concatenate([first, arc_rows(poses, direction, steer, length, spacing_m, wheelbase_m)])
    out[:, 2] = geometry.wrap_angle(out[:, 2])
    return out


def reverse_rows(rows: np.ndarray) -> np.ndarray:
    """The same motion driven the other way in time: rows reversed, each step's gear flipped
    (row i's direction is that of the step into row i)."""
    out = rows[::-1].copy()
    out[1:, 3] = -rows[::-1][:-1, 3]
    out[0, 3] = out[1, 3] if len(out) > 1 else out[0, 3]
    return out


def cost_of(esc: Escape, costs: Costs, max_steer_rad: float, reverse: bool) -> float:
    """The planner's step cost of an escape's moves, driven away from the boxed pose or
    (`reverse`) towards it; the first move pays no switch or steering change (it joins the
    rest of the plan, whose own cost covers its end)."""
    d, st, ln = esc.direction, esc.steer, esc.length
    if reverse:
        d, st, ln = -d[::-1], st[::-1], ln[::-1]
    prev_d = np.concatenate([[0.0], d[:-1]])
    prev_s = np.concatenate([[0.0], st[:-1]])
    return float(np.sum(segment_cost(costs, ln, d, st, prev_d, prev_s, max_steer_rad, xp=np)))

