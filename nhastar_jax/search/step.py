"""The jitted step: every successor of a node (or of k nodes) in one call.

`make_step` builds `(StepConsts, packed nodes) -> packed expansions`: the bicycle model's A
actions from each node (`motion.expand_subposes`), the collision check of every sub-pose, the
heuristics, the closed-list cells and (when guided) Algorithm 2's rule (`pruning.apply`). Its
inputs and outputs are NamedTuples, packed into one float32 array each way only at the jit
boundary (one transfer instead of eight). The output has one row per action and one column
per Expansion field (`FIELDS`); the host reads it transposed (`columns`), as named columns of
Python floats. (Stacking the fields column-major inside the step made XLA:CPU's call ~20 us
slower on a `complex` node, measured 2026-12-22: 102 against 80 us.)
A node whose analytic shot is due gets it in the same call (`shot`).

This is the part other planners reuse: `make_step`, `consts` and `pack_nodes` need only a
`problem.Problem` and a `PlannerConfig`.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nhastar_jax import analytic, exact, heuristics
from nhastar_jax.config import PlannerConfig
from nhastar_jax.motion import Costs, Grid, Primitives, expand_subposes, segment_cost
from nhastar_jax.problem import CellLayout, Problem
from nhastar_jax.runtime import device_f32
from nhastar_jax.search import pruning


class NodeInput(NamedTuple):
    """A node to expand, as the step needs it."""
    pose: jax.Array        # (3,) x [m], y [m], heading [rad]
    prev_dir: jax.Array    # () +1 / -1 of the action that reached it, 0 at the start
    prev_steer: jax.Array  # () its steering angle [rad]
    uniform: jax.Array     # (A,) U(0, 1) draws of Algorithm 2 (unused when unguided)


class Expansion(NamedTuple):
    """Every successor of one node (A actions), fixed shapes."""
    x: jax.Array           # (A,) [m]
    y: jax.Array           # (A,) [m]
    theta: jax.Array       # (A,) [rad]
    cost: jax.Array        # (A,) step cost
    f_h: jax.Array         # (A,) weighted heuristic w * h (times the rule's scale when guided)
    h_rs: jax.Array        # (A,) Reeds-Shepp length to the goal [m] (the shot schedule uses it)
    cell: jax.Array        # (A,) closed-list cell id
    keep: jax.Array        # (A,) collision-free, finite heuristic and not pruned
    pruned: jax.Array      # (A,) removed by Algorithm 2
    length: jax.Array      # (A,) arc length of the action [m]: step_m, or shorter near obstacles

    @property
    def pose(self) -> np.ndarray:
        """(A, 3) the successors' poses (host side)."""
        return np.stack([np.asarray(self.x), np.asarray(self.y), np.asarray(self.theta)], -1)


FIELDS = Expansion._fields


class StepConsts(NamedTuple):
    """Inputs fixed for one query (the rule and the map change once, when the map is made)."""
    prims: Primitives
    grid: Grid
    hmap: heuristics.HoloMap
    rs_table: heuristics.RSTable
    dmap: jax.Array        # (H, W) distribution map ((1, 1) ones when unguided)
    scalars: jax.Array     # (8,) float32: goal x, y, theta, the four Costs weights, heuristic weight
    rule: pruning.Rule
    footprint: exact.Footprint | None   # the exact test of tight mode (None otherwise)

    @property
    def goal(self) -> jax.Array:
        return self.scalars[:3]

    @property
    def costs(self) -> Costs:
        return Costs(*(self.scalars[3 + i] for i in range(len(dataclasses.fields(Costs)))))

    @property
    def weight(self) -> jax.Array:
        return self.scalars[7]


class ShotSpec(NamedTuple):
    """The static settings of the analytic shot a one-node step may carry (`make_step`)."""
    max_steer_rad: float
    substep_m: float
    n_words: int
    max_length_m: float


def pack_nodes(out: np.ndarray, pose, prev_dir, prev_steer, uniform) -> np.ndarray:
    """One node's input row written into a float32 row `out` of length 5 + A: pose (3),
    prev_dir, prev_steer, the A draws."""
    out[:3] = pose
    out[3], out[4] = prev_dir, prev_steer
    out[5:] = uniform
    return out


def _unpack_node(v: jax.Array) -> NodeInput:
    return NodeInput(v[:3], v[3], v[4], v[5:])


def _pack(e: Expansion) -> jax.Array:
    return jnp.concatenate([jnp.asarray(c, jnp.float32)[:, None] for c in e], axis=1)   # (A, len(FIELDS))


def columns(a: np.ndarray, n_act: int) -> list:
    """A step's output on the host -> its expansion as `len(FIELDS)` lists of A Python floats
    (the rows past the A actions, a step-with-shot's verdict, left out)."""
    return a[:n_act].T.tolist()


def unpack(a: np.ndarray) -> Expansion:
    """A packed (A, len(FIELDS)) expansion -> Expansion of NumPy columns (cells as ints, flags
    as bools)."""
    e = Expansion(*np.asarray(a).T[:len(FIELDS)])
    return e._replace(cell=e.cell.astype(np.int64), keep=e.keep > 0.5, pruned=e.pruned > 0.5)


def shot_rows() -> int:
    """Rows of a step-with-shot's output past the A actions' that carry the shot's verdict."""
    return -(-analytic.PACKED_SHOT // len(FIELDS))


@functools.lru_cache(maxsize=64)
def make_step(turn_radius_m: float, cells: CellLayout, use_holo: bool, guided: bool, batch: int = 1,
              tight: bool = False, short_substeps: int = 0, short_any: bool = False,
              shot: ShotSpec | None = None):
    """The per-expansion jitted function `(StepConsts, packed NodeInput) -> packed Expansion`.

    With `batch` > 1 it expands that many nodes at once (inputs (batch, 5 + A), outputs
    (batch, A, len(FIELDS))). With `tight`, an action the disc cover rejects is kept when the
    exact footprint test clears all its sub-poses (`exact.poses_clear_near`). With
    `short_substeps` = m > 0, a node none of whose full-length actions is free gets, for each
    action, its longest free prefix of a multiple of m sub-poses instead; with `short_any`,
    every action whose full arc collides gets its free prefix, at every node. With `shot` (one
    node per call only) the step also tries the node's analytic shot (`analytic.shot_body`) and
    its output has `shot_rows()` more rows holding the shot's packed verdict: one call instead
    of two (a shot behind a `lax.cond` in every call cost ~30 us even when not taken). Static
    values are closed over, so the step compiles once per configuration and map shape.
    """
    def step(k: StepConsts, node: NodeInput) -> Expansion:
        # Algorithm 1, line 10: the successors, and (A, K) the verdict of every sub-pose
        succ, sub_free = expand_subposes(k.prims, k.grid, node.pose, node.prev_dir, node.prev_steer, k.costs)
        if tight:
            # The exact test, once for the full arcs and their prefixes, only at nodes where the
            # cover rejects some sub-pose: an arc (or a prefix) passes when one of the two tests
            # clears all its sub-poses. Each test's argument for the motion between two checked
            # sub-poses needs both of them passed by that test (collision.py, exact.py): with one
            # sub-pose passed by the cover alone and the next by the exact test alone, a body
            # point between them is only shown to keep margin - L / 4 (L its travel per
            # substep; -2.5 cm on `extreme`'s car), so the verdicts are not mixed.
            reach = exact.reach_m(k.footprint, float(k.prims.step_m))
            ex = jax.lax.cond(jnp.all(sub_free), lambda: sub_free,
                              lambda: exact.poses_clear_near(k.footprint, succ.path, node.pose[:2], reach))
            succ = succ._replace(valid=succ.valid | ex.all(-1))
            tests = (sub_free, ex)
        else:
            tests = (sub_free,)
        length = jnp.full(succ.cost.shape, k.prims.step_m, jnp.float32)
        if short_substeps:
            done = jnp.all(succ.valid) if short_any else jnp.any(succ.valid)
            succ, length = jax.lax.cond(done, lambda: (succ, length),
                                        lambda: _prefixes(k, node, succ, tests, short_substeps))
        p = succ.pose
        h_rs = heuristics.rs_lookup(k.rs_table, p, k.goal, turn_radius_m)
        h = jnp.maximum(jnp.zeros_like(h_rs), h_rs)
        if use_holo:
            h = jnp.maximum(h, heuristics.holonomic_lookup(k.hmap, p[:, :2]))
        keep = succ.valid & jnp.isfinite(h)
        pruned = jnp.zeros_like(keep)
        f_h = k.weight * h
        if guided:      # Algorithm 2, lines 15-17, on one lookup of the map
            values = pruning.map_values(k.dmap, k.grid.origin_xy, k.grid.resolution_m, p[:, :2])
            keep, pruned, scale = pruning.apply(k.rule, values, keep, node.uniform)
            f_h = f_h * scale
        cell = cells.cell_of(p, k.grid.origin_xy, jnp, k.prims.direction)
        return Expansion(p[:, 0], p[:, 1], p[:, 2], succ.cost, f_h, h_rs, cell, keep, pruned, length)

    def one(k: StepConsts, packed: jax.Array) -> jax.Array:
        return _pack(step(k, _unpack_node(packed)))

    def hybrid_astar_step(k: StepConsts, packed: jax.Array) -> jax.Array:
        return one(k, packed) if batch == 1 else jax.vmap(one, in_axes=(None, 0))(k, packed)

    if shot is None:
        return jax.jit(hybrid_astar_step)
    if batch != 1:
        raise ValueError("make_step: a shot is carried by one-node steps only (batch 1)")
    shoot = analytic.shot_body(turn_radius_m, *shot, tight)

    def hybrid_astar_step_and_shot(k: StepConsts, packed: jax.Array) -> jax.Array:
        out = one(k, packed)
        sk = analytic.ShotConsts(k.prims, k.grid, k.goal, k.costs, k.footprint)
        verdict = shoot(sk, packed[:3], packed[3], packed[4])
        rows, width = shot_rows(), len(FIELDS)
        verdict = jnp.pad(verdict, (0, rows * width - analytic.PACKED_SHOT)).reshape(rows, width)
        return jnp.concatenate([out, verdict], axis=0)

    return jax.jit(hybrid_astar_step_and_shot)


def _prefixes(k: StepConsts, node: NodeInput, succ, tests, m: int):
    """Each action's longest free prefix of a multiple of `m` sub-poses, as a successor
    (`tests`: the (A, K) verdicts of each of the step's tests; a prefix is free when one test
    clears all of it)."""
    n_free = functools.reduce(jnp.maximum, [jnp.sum(jnp.cumprod(t, axis=1), axis=1) for t in tests])
    n_use = (n_free // m) * m                                            # (A,) multiple of m
    n_sub = succ.path.shape[1]
    pose = jnp.take_along_axis(succ.path, jnp.clip(n_use - 1, 0, n_sub - 1)[:, None, None], axis=1)[:, 0]
    length = n_use * (k.prims.step_m / n_sub)
    cost = segment_cost(k.costs, length, k.prims.direction, k.prims.steer, node.prev_dir, node.prev_steer,
                        k.prims.max_steer_rad)
    ok = (n_use >= m) & jnp.all(jnp.isfinite(node.pose))
    return succ._replace(pose=pose, cost=cost, valid=ok), length.astype(jnp.float32)


@functools.lru_cache(maxsize=1)
def rs_table() -> heuristics.RSTable:
    """The shared Reeds-Shepp table (unit radius, so one serves every vehicle)."""
    return heuristics.make_rs_table()


@functools.lru_cache(maxsize=1)
def _no_map() -> jax.Array:
    return jnp.ones((1, 1), jnp.float32)


@functools.lru_cache(maxsize=4)
def ones_map(shape_hw) -> jax.Array:
    """A map that keeps every successor (made once per shape, from a host array: `jnp.ones`
    compiles two small programs the first time, ~40 ms)."""
    return jnp.asarray(np.ones(tuple(shape_hw), np.float32))


def holonomic_map(problem: Problem, config: PlannerConfig) -> heuristics.HoloMap:
    sc = problem.scenario
    return heuristics.holonomic_map(problem.holo_blocked, sc.origin, config.search.holo_cell_m, sc.goal[:2])


def consts(problem: Problem, config: PlannerConfig, hmap, rule: pruning.Rule | None = None, dmap=None,
           tight: bool = False) -> StepConsts:
    """The step's inputs for one query: unguided without `rule`, else with it and the map."""
    c = config.costs
    scalars = device_f32(*map(float, problem.scenario.goal), *(float(getattr(c, f.name)) for f in dataclasses.fields(Costs)),
                         float(config.search.heuristic_weight))
    return StepConsts(problem.prims, problem.grid, hmap, rs_table(),
                      _no_map() if dmap is None else jnp.asarray(dmap, jnp.float32), scalars,
                      rule if rule is not None else pruning.rule(**pruning.NONE),
                      problem.footprint if tight else None)    # its shapes vary by map: only when used


def step_for(problem: Problem, config: PlannerConfig, guided: bool, tight: bool = False, fused: bool = False,
             batch: int | None = None):
    """The search's step (`batch` nodes a call, default `search.pop_batch`); `fused` (one node per
    call only): the step that also carries the node's analytic shot."""
    s, m = config.search, config.motion
    batch = s.pop_batch if batch is None else batch
    spec = shot_spec(problem, config) if fused and batch == 1 else None
    return make_step(problem.vehicle.min_turn_radius_m, problem.cells, s.use_holonomic, guided,
                     batch, tight, m.short_substeps, m.short_when == "any_blocked", spec)


def shot_spec(problem: Problem, config: PlannerConfig) -> ShotSpec:
    s = config.search
    return ShotSpec(float(problem.vehicle.max_steer_rad), float(config.motion.substep_m), int(s.analytic_paths),
                    float(s.analytic_max_m))


def shot_for(problem: Problem, config: PlannerConfig, tight: bool = False):
    """The analytic shot alone: `(pose, prev_dir, prev_steer) -> analytic.Shot | None`."""
    v = problem.vehicle
    fn = analytic.make_shot(v.min_turn_radius_m, *shot_spec(problem, config), tight)
    costs = jax.tree_util.tree_map(lambda x: device_f32(float(x)), config.costs)
    sk = analytic.ShotConsts(problem.prims, problem.grid, device_f32(*map(float, problem.scenario.goal)),
                             costs, problem.footprint if tight else None)
    return lambda pose, prev_dir, prev_steer: analytic.shot_jax(
        fn, sk, v.min_turn_radius_m, config.motion.substep_m, pose, prev_dir, prev_steer)


def shot_in(a: np.ndarray, pose, n_act: int, problem: Problem, config: PlannerConfig) -> analytic.Shot | None:
    """The shot in a step-with-shot's output (on the host), sampled again from `pose` in float64
    (None if no word was free)."""
    flat = a[n_act:].ravel()[:analytic.PACKED_SHOT]
    return analytic.found_shot(analytic.unpack_shot(flat), pose, problem.vehicle.min_turn_radius_m,
                               config.motion.substep_m)


def expand(problem: Problem, config: PlannerConfig, node: NodeInput, guidance: pruning.Guidance | None = None,
           tight: bool = False, rule: pruning.Rule | None = None) -> Expansion:
    """Every successor of one node, as NumPy columns: the step as another planner would call it
    (compiled once per configuration and map shape). With `guidance` (a ready map) the rule is
    applied (`rule` overrides the one the guidance gives)."""
    hmap = holonomic_map(problem, config)
    if guidance is not None:
        rule = rule if rule is not None else pruning.rule_for(guidance, guidance.dmap)
        k = consts(problem, config, hmap, rule, guidance.dmap, tight)
    else:
        k = consts(problem, config, hmap, tight=tight)
    n_act = int(problem.prims.steer.shape[0])
    row = pack_nodes(np.empty(5 + n_act, np.float32), node.pose, node.prev_dir, node.prev_steer, node.uniform)
    fn = step_for(problem, config, guidance is not None, tight, batch=1)
    return unpack(np.asarray(fn(k, row)))
