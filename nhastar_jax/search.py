"""Hybrid A* (the paper's Algorithm 1) with a heapq open list and Algorithm 2's pruning hook.

The Python loop owns all mutable state. Each popped node costs one jitted call, `step`, that
expands every action, looks up both heuristics for all successors, computes their closed-list
cells and (when guided) the pruning mask; its inputs and outputs are NamedTuples, packed into
one array each way only at the jit boundary (one transfer instead of seven). A node whose
analytic shot is due gets it in the same call.
"""
from __future__ import annotations

import dataclasses
import functools
import heapq
import itertools
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nhastar_jax import analytic, escape, exact, heuristics, shortcut
from nhastar_jax.config import PlannerConfig, SearchConfig
from nhastar_jax.guidance import (Guidance, keep_best, map_low, map_ready, map_values, prune_low, ready_map,
                                  threshold_for)
from nhastar_jax.motion import (
    Costs,
    Grid,
    Primitives,
    expand_subposes,
    segment_cost,
)
from nhastar_jax.problem import (
    CellLayout,
    PlanningError,
    Problem,
    prepare,
    validate_query,
)
from nhastar_jax.runtime import device_f32

__all__ = ["PlannerConfig", "SearchConfig", "PlanningError", "Problem", "prepare", "plan",
           "PlanResult", "NodeInput", "Expansion", "StepConsts", "make_step"]


@dataclasses.dataclass
class PlanResult:
    """What a plan returns; `path` rows are x [m], y [m], heading [rad], direction (+1/-1)."""
    success: bool
    reason: str
    path: np.ndarray
    path_length_m: float
    gear_switches: int
    cost: float
    expanded_nodes: int
    open_list_nodes: int
    analytic_attempts: int
    time_s: float
    heuristic_time_s: float
    search_time_s: float
    inference_time_s: float | None
    pruned_successors: int = 0
    # seconds the search waited for an overlapped inference's map (at its first expansion)
    inference_wait_s: float = 0.0
    # expansions made before an overlapped map was ready (guidance.wait_for_map False)
    unpruned_before_map: int = 0
    fallback: bool = False
    # expansions of the escape from a boxed-in start or goal (escape.py), included in expanded_nodes
    escape_expansions: int = 0
    # seconds inside the jitted step and analytic-shot calls (dispatch and transfer included),
    # part of search_time_s: the rest of it is the Python loop around them. A shot that rides
    # in its node's step call (one node per call, the default) counts that call as shot time.
    step_time_s: float = 0.0
    shot_time_s: float = 0.0
    expanded_xy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    # the shortcut pass (SearchConfig.shortcut_m): its seconds (part of time_s), and the
    # search's own path and cost before it (None without the pass)
    shortcut_time_s: float = 0.0
    search_path: np.ndarray | None = None
    search_cost: float | None = None


# ----------------------------------------------------------------------------- the jitted step

class NodeInput(NamedTuple):
    """The popped node, as the step needs it."""
    pose: jax.Array        # (3,) x [m], y [m], heading [rad]
    prev_dir: jax.Array    # () +1 / -1 of the action that reached it, 0 at the start
    prev_steer: jax.Array  # () its steering angle [rad]
    uniform: jax.Array     # (A,) U(0, 1) draws of Algorithm 2 (unused when unguided)


class Expansion(NamedTuple):
    """Every successor of one node (A actions), fixed shapes."""
    pose: jax.Array        # (A, 3)
    cost: jax.Array        # (A,) step cost
    f_h: jax.Array         # (A,) weighted heuristic w * h
    h_rs: jax.Array        # (A,) Reeds-Shepp length to the goal [m] (the shot schedule uses it)
    cell: jax.Array        # (A,) closed-list cell id
    keep: jax.Array        # (A,) collision-free, finite heuristic and not pruned
    pruned: jax.Array      # (A,) removed by Algorithm 2
    length: jax.Array      # (A,) arc length of the action [m]: step_m, or shorter near obstacles


class StepConsts(NamedTuple):
    """Inputs fixed for one query. The per-query scalars travel as one vector (each leaf of
    a jitted call's arguments costs ~0.3 us of dispatch: 13 leaves instead of 21) and are read
    by name through the properties below."""
    prims: Primitives
    grid: Grid
    hmap: heuristics.HoloMap
    rs_table: heuristics.RSTable
    dmap: jax.Array        # (H, W) distribution map (ones when unguided)
    scalars: jax.Array     # (13,) float32, `_SCALARS`' layout
    footprint: exact.Footprint | None   # the exact test of tight mode (None otherwise)

    @property
    def goal(self) -> jax.Array:       # (3,)
        return self.scalars[_AT["goal_x"]:_AT["goal_theta"] + 1]

    @property
    def costs(self) -> Costs:
        return Costs(*(self.scalars[_AT[f.name]] for f in dataclasses.fields(Costs)))

    @property
    def weight(self) -> jax.Array:     # () heuristic weight
        return self.scalars[_AT["weight"]]

    @property
    def tau(self) -> jax.Array:        # () Algorithm 2's threshold on the map
        return self.scalars[_AT["tau"]]

    @property
    def prob(self) -> jax.Array:       # () Algorithm 2's pruning probability
        return self.scalars[_AT["prob"]]

    @property
    def boost(self) -> jax.Array:      # () GuidanceConfig.heuristic_boost (0: Algorithm 2 as written)
        return self.scalars[_AT["boost"]]

    @property
    def ridge(self) -> jax.Array:      # () GuidanceConfig.ridge_boost (0: Algorithm 2 as written)
        return self.scalars[_AT["ridge"]]

    @property
    def keep_best(self) -> jax.Array:  # () 1: GuidanceConfig.keep_best, 2: keep_all (0: as written)
        return self.scalars[_AT["keep_best"]]

    def with_tau(self, tau: float) -> "StepConsts":
        """The same constants at another threshold (host side: one small transfer); at 0
        (unguided) the ridge boost goes too, so an unguided stage ignores the map."""
        v = np.asarray(self.scalars).copy()
        v[_AT["tau"]] = tau
        if tau <= 0:
            v[_AT["ridge"]] = 0.0
        return self._replace(scalars=device_f32(*map(float, v)))


#: StepConsts.scalars: goal (3), the four Costs weights (their field order), heuristic weight,
#: tau, prob, boost, keep_best, ridge; `_AT` gives each one's index
_SCALARS = ("goal_x", "goal_y", "goal_theta", *(f.name for f in dataclasses.fields(Costs)),
            "weight", "tau", "prob", "boost", "keep_best", "ridge")
_AT = {name: i for i, name in enumerate(_SCALARS)}


_WIDTHS = {"pose": 3, "cost": 1, "f_h": 1, "h_rs": 1, "cell": 1, "keep": 1, "pruned": 1, "length": 1}
#: each field's first column in a packed expansion row (the search loop reads rows by these)
_COL = {k: sum(list(_WIDTHS.values())[:i]) for i, k in enumerate(_WIDTHS)}
_COST, _FH, _HRS, _CELL, _KEEP, _PRUNED, _LEN = (_COL[k] for k in ("cost", "f_h", "h_rs", "cell", "keep", "pruned", "length"))


def _pack_node(node: NodeInput) -> np.ndarray:
    """The step's input row: pose (3), prev_dir, prev_steer, the A uniform draws."""
    return _fill_node(np.empty(5 + len(node.uniform), np.float32), *node)


def _fill_node(out: np.ndarray, pose, prev_dir, prev_steer, uniform) -> np.ndarray:
    """`_pack_node`'s layout written into a float32 row `out` (the search loop fills its batch
    this way, without a NodeInput per node)."""
    out[:3] = pose
    out[3], out[4] = prev_dir, prev_steer
    out[5:] = uniform
    return out


def _unpack_node(v: jax.Array) -> NodeInput:
    return NodeInput(v[:3], v[3], v[4], v[5:])


def _pack_expansion(e: Expansion) -> jax.Array:
    return jnp.concatenate([jnp.asarray(getattr(e, k), jnp.float32).reshape(e.cost.shape[0], w)
                            for k, w in _WIDTHS.items()], axis=-1)


def _unpack_expansion(a: np.ndarray) -> Expansion:
    """(A, sum of _WIDTHS) packed array -> Expansion of NumPy views (cells as ints, flags as bools)."""
    cols = {k: a[:, _COL[k]] if w == 1 else a[:, _COL[k]:_COL[k] + w] for k, w in _WIDTHS.items()}
    return Expansion(cols["pose"], cols["cost"], cols["f_h"], cols["h_rs"],
                     cols["cell"].astype(np.int64), cols["keep"] > 0.5, cols["pruned"] > 0.5, cols["length"])


class ShotSpec(NamedTuple):
    """The static settings of the analytic shot a one-node step may carry (`make_step`)."""
    max_steer_rad: float
    substep_m: float
    n_words: int
    max_length_m: float


#: rows of a fused step's output that carry the shot's packed verdict (`analytic.pack_shot`)
_SHOT_ROWS = -(-analytic.PACKED_SHOT // sum(_WIDTHS.values()))


@functools.lru_cache(maxsize=64)
def make_step(turn_radius_m: float, cells: CellLayout, use_rs: bool, use_holo: bool, guided: bool,
              batch: int = 1, tight: bool = False, short_substeps: int = 0,
              short_any: bool = False, shot: ShotSpec | None = None):
    """The per-expansion jitted function `(StepConsts, packed NodeInput) -> packed Expansion`.

    With `shot` (one node per call only) the step also tries the node's analytic shot
    (`analytic.shot_body`, with the step's goal, costs and collision model), and its output has
    `_SHOT_ROWS` more rows holding the shot's packed verdict. The search calls it for a node
    whose shot is due, and the plain step otherwise: one call instead of two, with the same
    results (a shot behind a `lax.cond` in every call cost ~30 us even when not taken).

    With `batch` > 1 it expands that many nodes at once (packed inputs (batch, 5 + A), outputs
    (batch, A, sum of _WIDTHS)): the step vmapped over nodes, as `motion.expand_batch` is. With `tight`, an
    action the disc cover rejects is kept when the exact footprint test clears all its
    sub-poses (`exact.poses_clear`). With `short_substeps` = m > 0, a node none of whose
    full-length actions is free gets, for each action, its longest free prefix of a multiple of
    m sub-poses instead (shorter arcs where the full ones all collide); with `short_any`, every
    action whose full arc collides gets its free prefix, at every node. Static values are
    closed over here, so the step compiles once per configuration and map shape; cost weights,
    goal and maps are traced.
    """
    def step(k: StepConsts, node: NodeInput) -> Expansion:
        # sub_free: (A, K) verdict of every sub-pose, by the cover
        succ, sub_free = expand_subposes(k.prims, k.grid, node.pose, node.prev_dir, node.prev_steer, k.costs)
        if tight:
            # The exact test, computed once for the full arcs and their prefixes, and only at
            # nodes where the cover rejects some sub-pose. A full arc passes when one test
            # clears all its sub-poses; a prefix takes each sub-pose by either (README: the gap).
            reach = exact.reach_m(k.footprint, float(k.prims.step_m))
            ex = jax.lax.cond(jnp.all(sub_free), lambda: sub_free,
                              lambda: exact.poses_clear_near(k.footprint, succ.path, node.pose[:2], reach))
            succ = succ._replace(valid=succ.valid | ex.all(-1))
            sub_free = sub_free | ex
        length = jnp.full(succ.cost.shape, k.prims.step_m, jnp.float32)
        if short_substeps:
            done = jnp.all(succ.valid) if short_any else jnp.any(succ.valid)
            succ, length = jax.lax.cond(done, lambda: (succ, length),
                                        lambda: _prefixes(k, node, succ, sub_free, short_substeps))
        p = succ.pose
        h_rs = heuristics.rs_lookup(k.rs_table, p, k.goal, turn_radius_m)
        h = jnp.zeros(p.shape[0], jnp.float32)
        if use_rs:
            h = jnp.maximum(h, h_rs)
        if use_holo:
            h = jnp.maximum(h, heuristics.holonomic_lookup(k.hmap, p[:, :2]))
        keep = succ.valid & jnp.isfinite(h)
        pruned = jnp.zeros_like(keep)
        f_h = k.weight * h
        if guided:
            # Algorithm 2, lines 15-17 (`guidance.prune_mask`), on one lookup of the map
            values = map_values(k.dmap, k.grid.origin_xy, k.grid.resolution_m, p[:, :2])
            low = values < k.tau
            pruned = keep & prune_low(low, k.prob, node.uniform)
            keep, pruned = keep_best(keep & ~pruned, pruned, values, k.keep_best > 0.5, k.keep_best > 1.5)
            # the low successors pruning kept are searched later
            # (and with ridge_boost, the kept high ones off the map's ridge a little later)
            f_h = f_h * jnp.where(low, 1.0 + k.boost, 1.0 + k.ridge * (1.0 - values))
        cell = cells.cell_of(p, k.grid.origin_xy, jnp, k.prims.direction)
        return Expansion(p, succ.cost, f_h, h_rs, cell, keep, pruned, length)

    def one(k: StepConsts, packed: jax.Array) -> jax.Array:
        return _pack_expansion(step(k, _unpack_node(packed)))

    def hybrid_astar_step(k: StepConsts, packed: jax.Array) -> jax.Array:
        return one(k, packed) if batch == 1 else jax.vmap(one, in_axes=(None, 0))(k, packed)

    if shot is None:
        return jax.jit(hybrid_astar_step)
    if batch != 1:
        raise ValueError("make_step: a shot is carried by one-node steps only (batch 1)")
    shoot = analytic.shot_body(turn_radius_m, *shot, tight)
    width = sum(_WIDTHS.values())

    def hybrid_astar_step_and_shot(k: StepConsts, packed: jax.Array) -> jax.Array:
        out = one(k, packed)
        sk = analytic.ShotConsts(k.prims, k.grid, k.goal, k.costs, k.footprint)
        verdict = shoot(sk, packed[:3], packed[3], packed[4])
        verdict = jnp.pad(verdict, (0, _SHOT_ROWS * width - analytic.PACKED_SHOT)).reshape(_SHOT_ROWS, width)
        return jnp.concatenate([out, verdict], axis=0)

    return jax.jit(hybrid_astar_step_and_shot)


def _prefixes(k: StepConsts, node: NodeInput, succ, free, m: int):
    """Each action's longest free prefix of a multiple of `m` sub-poses, as a successor
    (`free` (A, K): the sub-poses the step's tests cleared)."""
    n_free = jnp.sum(jnp.cumprod(free, axis=1), axis=1)                  # free sub-poses from the start
    n_use = (n_free // m) * m                                            # (A,) multiple of m
    n_sub = succ.path.shape[1]
    pose = jnp.take_along_axis(succ.path, jnp.clip(n_use - 1, 0, n_sub - 1)[:, None, None], axis=1)[:, 0]
    length = n_use * (k.prims.step_m / n_sub)
    cost = segment_cost(k.costs, length, k.prims.direction, k.prims.steer, node.prev_dir, node.prev_steer,
                        k.prims.max_steer_rad)
    ok = (n_use >= m) & jnp.all(jnp.isfinite(node.pose))
    return succ._replace(pose=pose, cost=cost, valid=ok), length.astype(jnp.float32)


def _device_costs(costs):
    return jax.tree_util.tree_map(lambda v: device_f32(float(v)), costs)


def _consts(problem: Problem, config: PlannerConfig, hmap, guidance: Guidance | None,
            tight: bool = False) -> StepConsts:
    sc = problem.scenario
    if guidance is not None:
        dmap = jnp.asarray(guidance.dmap, jnp.float32)
        tau = threshold_for(guidance.dmap, guidance.threshold, guidance.area)
        prob, boost, ridge = guidance.prob, guidance.heuristic_boost, guidance.ridge_boost
        best = 2.0 if guidance.keep_all else 1.0 if guidance.keep_best else 0.0
    else:
        dmap = _no_map()
        tau = prob = boost = best = ridge = 0.0
    values = {**dict(zip(("goal_x", "goal_y", "goal_theta"), sc.goal)),
              **{f.name: getattr(config.costs, f.name) for f in dataclasses.fields(Costs)},
              "weight": config.search.heuristic_weight, "tau": tau, "prob": prob, "boost": boost,
              "keep_best": best, "ridge": ridge}
    scalars = device_f32(*(float(values[name]) for name in _SCALARS))
    return StepConsts(problem.prims, problem.grid, hmap, rs_table(), dmap, scalars,
                      problem.footprint if tight else None)    # its shapes vary by map: only when used


@functools.lru_cache(maxsize=1)
def _no_map() -> jax.Array:
    return jnp.ones((1, 1), jnp.float32)


@functools.lru_cache(maxsize=4)
def _ones_map(shape_hw) -> jax.Array:
    """A map that keeps every successor (made once per shape: ~40 us a transfer; from a host
    array, since `jnp.ones` compiles two small programs the first time, ~40 ms)."""
    return jnp.asarray(np.ones(tuple(shape_hw), np.float32))


def _step_for(problem: Problem, config: PlannerConfig, guided: bool, tight: bool = False,
              fused: bool = False):
    """The search's step; `fused` (one node per call only): the step that also carries the
    node's analytic shot (`make_step`'s `shot`)."""
    s = config.search
    m = config.motion
    spec = _shot_spec(problem, config) if fused and s.pop_batch == 1 else None
    return make_step(problem.vehicle.min_turn_radius_m, problem.cells, s.use_rs, s.use_holonomic, guided,
                     s.pop_batch, tight, m.short_substeps, m.short_when == "any_blocked", spec)


def _shot_spec(problem: Problem, config: PlannerConfig) -> ShotSpec:
    s = config.search
    return ShotSpec(float(problem.vehicle.max_steer_rad), float(config.motion.substep_m), int(s.analytic_paths),
                    float(s.analytic_max_m))


@functools.lru_cache(maxsize=1)
def rs_table() -> heuristics.RSTable:
    """The shared Reeds-Shepp table (unit radius, so one serves every vehicle)."""
    return heuristics.make_rs_table()


def holonomic_map(problem: Problem, config: PlannerConfig) -> heuristics.HoloMap:
    sc = problem.scenario
    return heuristics.holonomic_map(problem.holo_blocked, sc.origin, config.search.holo_cell_m, sc.goal[:2])


def _shot_for(problem: Problem, config: PlannerConfig, tight: bool = False):
    v = problem.vehicle
    fn = analytic.make_shot(v.min_turn_radius_m, *_shot_spec(problem, config), tight)
    consts = analytic.ShotConsts(problem.prims, problem.grid, device_f32(*map(float, problem.scenario.goal)),
                                 _device_costs(config.costs), problem.footprint if tight else None)
    return lambda pose, prev_dir, prev_steer: analytic.shot_jax(
        fn, consts, v.min_turn_radius_m, config.motion.substep_m, pose, prev_dir, prev_steer)


def warmup(problem: Problem, config: PlannerConfig, guidance: Guidance | None, tight: bool = False) -> None:
    """Compile every jitted function the search will call for this problem, before the clock."""
    key = (guidance is not None, config.search, config.motion, problem.cells, tight)   # frozen: hashable
    if key in problem.warmed:
        return
    hmap = holonomic_map(problem, config)
    step = _step_for(problem, config, guidance is not None, tight)
    n_act = int(problem.prims.steer.shape[0])
    node = _pack_node(NodeInput(problem.scenario.start, 0.0, 0.0, np.zeros(n_act, np.float32)))
    batch = config.search.pop_batch
    consts = _consts(problem, config, hmap, guidance, tight)
    np.asarray(step(consts, node if batch == 1 else np.tile(node, (batch, 1))))
    if guidance is not None:
        _ones_map(problem.scenario.shape_hw)     # the map an overlapped query's first shot uses
    if batch == 1:      # (its shots ride in the step with the shot: the search calls no other)
        np.asarray(_step_for(problem, config, guidance is not None, tight, fused=True)(consts, node))
    else:
        _shot_for(problem, config, tight)(problem.scenario.start, 0.0, 0.0)
    if config.search.shortcut_m > 0:
        shortcut.warmup(problem, config)
    problem.warmed.add(key)


def prewarm(problem: Problem, config: PlannerConfig, guided: bool) -> None:
    """`warmup` for the query `plan` will see (a guided one with any map of the scenario's
    shape): call it before starting a clock that covers the inference."""
    g = None
    if guided:
        g = Guidance(dmap=np.ones(problem.scenario.shape_hw, np.float32))
    first = _first_problem(problem, config)
    warmup(first, config, g, first is not problem or not validate_query(problem))
    boxed_ends(problem, config)                   # compiles the escape when an end is boxed in
    if config.escape.enabled and config.escape.after_exhausted:
        escape.warmup(problem, config.escape)     # an exhausted search may escape


def boxed_ends(problem: Problem, config: PlannerConfig) -> tuple[bool, bool]:
    """Whether the start and the goal are boxed in (`escape.boxed`; False, False with the
    escape off). Like `validate_query`'s verdict it is kept on the problem and made before any
    clock, with the escape's step compiled when one is needed."""
    if not config.escape.enabled:
        return False, False
    key = ("boxed", config.escape)
    if key not in problem.checked:
        sc = problem.scenario
        ends = (escape.boxed(problem, sc.start), escape.boxed(problem, sc.goal))
        if any(ends):
            escape.warmup(problem, config.escape)
        problem.checked[key] = ends
    return problem.checked[key]


# ----------------------------------------------------------------------------- the search

def plan(problem: Problem, config: PlannerConfig = PlannerConfig(),
         guidance: Guidance | None = None, seed: int = 0, fallback: bool = True,
         action_order: np.ndarray | None = None) -> PlanResult:
    """Plan from the scenario's start to its goal.

    With `guidance`, successors are pruned as in Algorithm 2 (seeded by `seed`); if that search
    fails and `fallback` is set, the unguided search runs with what is left of the budget
    (expansions and time), and both attempts are reported together. Compilation is done before
    the clock starts. `action_order` (a permutation of the action indices) sets the order
    successors are offered to the open list, which decides ties: the paper's way of
    diversifying expert paths.

    A start or goal that no primitive leaves (boxed in: a slot barely longer than the car) is
    left first by `escape.escape`, and the plan joins that manoeuvre (driven backwards in time
    for the goal) to a search between the poses with room (`config.escape`).

    With `config.search.shortcut_m` set, a found path is then shortcut (`shortcut.apply`,
    its time counted in the plan's).

    Raises:
      PlanningError: start or goal off the map, non-finite or in collision.
    """
    result = _plan(problem, config, guidance, seed, fallback, action_order)
    if config.search.shortcut_m > 0 and result.success:
        result = shortcut.apply(problem, config, result, config.search.shortcut_m)
    return result


def _plan(problem: Problem, config: PlannerConfig, guidance: Guidance | None, seed: int, fallback: bool,
          action_order: np.ndarray | None) -> PlanResult:
    """`plan` without the shortcut pass."""
    tight = not validate_query(problem)       # start or goal only clear by the exact test
    if any(boxed_ends(problem, config)):
        return _plan_escaping(problem, config, guidance, seed, fallback, action_order)
    n_act = int(problem.prims.steer.shape[0])
    order = None if action_order is None else np.asarray(action_order, dtype=np.int64)
    if order is not None and sorted(order.tolist()) != list(range(n_act)):
        raise ValueError(f"action_order must be a permutation of 0..{n_act - 1}")
    s = config.search
    # SearchConfig.start_refined: the first search is already the refined one (and uses the
    # exact test); `problem` stays the one the escapes start from
    first = _first_problem(problem, config)
    fine_first = first is not problem
    tight = tight or fine_first
    warmup(first, config, guidance, tight)
    # GuidanceConfig.refine_guided: an exhausted guided search refines its cells before it
    # falls back (guided coarse -> guided fine -> unguided fine)
    refine_first = guidance is not None and guidance.refine_guided and s.refine_cells and not fine_first
    # with the refined cells first, an exhausted guided search escapes (escape_first) before
    # the unguided search, as the refined guided stage does below
    hold = refine_first or (fine_first and guidance is not None and guidance.escape_first)
    # GuidanceConfig.resume_fallback: where it would fall back on an exhausted open list, the
    # guided search goes on unguided in its own tree instead
    resume = guidance is not None and guidance.resume_fallback and fallback
    result = _search(first, config, guidance, seed, order, s.max_expansions, s.time_limit_s, tight,
                     resume and not hold)
    if fine_first:
        result.reason = (("guided " if guidance is not None else "") + f"with {first.cells.xy_cell_m:g} m "
                         f"cells and the exact footprint test: {result.reason}")
    exhausted = _exhausted
    # A resumed search keeps the cells its guided part closed, so it can exhaust where a fresh
    # unguided search would not: then that runs too, with what is left of the budget.
    restart = lambda r: not r.fallback or exhausted(r)                                 # noqa: E731
    # a search none of whose expansions was guided (all within unguided_expansions) was the
    # unguided search already: no fallback repeats it
    guided_some = lambda r: r.unpruned_before_map < r.expanded_nodes                   # noqa: E731
    if guidance is not None and not result.success and fallback and restart(result) \
            and guided_some(result) and not (hold and exhausted(result)):
        result = _then(result, first, config, None, seed, order, "guided search failed", "unguided", tight)
        result.fallback = True
    escaped = False                  # GuidanceConfig.escape_first: the escape was tried already
    if fine_first and hold and exhausted(result) and fallback:
        result, escaped = _escape_then_unguided(result, problem, first, config, guidance, seed, fallback,
                                                action_order, order)
        if result.success and escaped:
            return result
    elif exhausted(result) and s.refine_cells and not fine_first:
        fine = refined(problem, config)
        guided = guidance is not None and not result.fallback
        result = _then(result, fine, config, guidance if guided else None, seed, order,
                       f"no path with {s.xy_cell_m:g} m cells" + (" and the exact test" if tight else ""),
                       ("guided " if guided and refine_first else "")
                       + f"with {fine.cells.xy_cell_m:g} m cells and the exact footprint test", True,
                       resume and guided)
        if guided and refine_first and not result.success and fallback and restart(result):
            result, escaped = _escape_then_unguided(result, problem, fine, config, guidance, seed, fallback,
                                                    action_order, order)
            if result.success and escaped:
                return result
    ends = _escape_ends(problem, config) if exhausted(result) and not escaped else None
    if ends is not None:
        # the in-slot manoeuvre the cells could not express: leave the end(s) without room
        # first (escape.py), then plan between poses with room in what is left of the budget
        result = _plan_escaping(problem, config, guidance, seed, fallback, action_order, ends, result)
    return result


def _first_problem(problem: Problem, config: PlannerConfig) -> Problem:
    """The problem a plan's first search runs on: `problem` itself, or with
    SearchConfig.start_refined (and refine_cells) its refined cells (searched with the exact test)."""
    s = config.search
    return refined(problem, config) if s.start_refined and s.refine_cells else problem


def _exhausted(r: PlanResult) -> bool:
    """Whether a search failed by running out of open nodes (not of budget)."""
    return not r.success and r.reason.endswith("open list exhausted")


def _escape_then_unguided(result: PlanResult, problem: Problem, fine: Problem, config: PlannerConfig,
                          guidance: Guidance, seed: int, fallback: bool, action_order, order
                          ) -> tuple[PlanResult, bool]:
    """After the last guided stage (in the refined cells `fine`) failed: with
    GuidanceConfig.escape_first and an end without room, the escape and the guided plan between
    the poses with room (from `problem`, the unrefined one); where that fails or does not apply,
    the unguided search in `fine`. Returns the result and whether the escape was tried (a
    successful escape's result is the plan)."""
    ends = _escape_ends(problem, config) if guidance.escape_first and _exhausted(result) else None
    if ends is not None:
        result = _plan_escaping(problem, config, guidance, seed, fallback, action_order, ends, result)
        if result.success:
            return result, True
    result = _then(result, fine, config, None, seed, order, "guided search failed", "unguided", True)
    result.fallback = True
    return result, ends is not None


def _escape_ends(problem: Problem, config: PlannerConfig) -> tuple[bool, bool] | None:
    """Which ends (start, goal) an exhausted search leaves first (`escape.after_exhausted`):
    those without room, or None where no escape applies (off, none without room, or a start
    the holonomic map does not reach from the goal)."""
    if not (config.escape.enabled and config.escape.after_exhausted and _holonomically_connected(problem, config)):
        return None
    ends = tuple(not escape.has_room(problem, p) for p in (problem.scenario.start, problem.scenario.goal))
    return ends if any(ends) else None


def _holonomically_connected(problem: Problem, config: PlannerConfig) -> bool:
    """Whether the holonomic cost map from the goal is finite at the start. Where it is not
    (a goal walled in, a start in another region), no escape can help: the search ran dry for
    want of a way, not of a manoeuvre."""
    hmap = holonomic_map(problem, config)
    start = jnp.asarray(np.asarray(problem.scenario.start[:2], np.float32))[None]
    return bool(np.isfinite(np.asarray(heuristics.holonomic_lookup(hmap, start))[0]))


def _plan_escaping(problem: Problem, config: PlannerConfig, guidance: Guidance | None, seed: int,
                   fallback: bool, action_order, ends: tuple[bool, bool] | None = None,
                   first: PlanResult | None = None) -> PlanResult:
    """`plan` through escapes (escape.py): leave the start and/or goal (`ends`, default the
    boxed-in ones), plan between the poses with room, join the pieces. With `first` (a search
    that exhausted its open list), in what is left of its budget, reported together with it."""
    sc, s = problem.scenario, config.search
    start_esc, goal_esc = ends if ends is not None else boxed_ends(problem, config)
    escape.warmup(problem, config.escape)
    t0 = time.perf_counter()
    if first is not None:
        # the first search's clock (inference included) is where this budget started
        origin, pending = t0 - first.time_s, False
        guidance = _settled(guidance, first)
    else:
        # an overlapped inference's clock started at the query; the budget counts from there
        pending = guidance is not None and guidance.t_query is not None
        origin = guidance.t_query if pending else t0
    deadline = origin + s.time_limit_s
    found, spent = {}, 0
    what = "boxed in (no primitive leaves it)" if first is None else "without room after the search exhausted"
    for end, pose, todo in (("start", sc.start, start_esc), ("goal", sc.goal, goal_esc)):
        if not todo:
            continue
        esc, why, n = escape.escape(problem, config.escape, pose, deadline)
        spent += n
        if esc is None:
            fail = PlanResult(success=False, reason=f"the {end} is {what} and escaping it failed: {why}",
                              path=np.zeros((0, 4)), path_length_m=0.0, gear_switches=0, cost=math.inf,
                              expanded_nodes=spent, open_list_nodes=0, analytic_attempts=0,
                              time_s=time.perf_counter() - (origin if first is None else t0),
                              heuristic_time_s=0.0,
                              search_time_s=time.perf_counter() - t0, inference_time_s=None,
                              escape_expansions=spent)
            return _joined(first, fail)
        found[end] = esc
    t_escape = time.perf_counter() - t0
    inner_sc = dataclasses.replace(sc, start=tuple(found["start"].poses[-1]) if start_esc else sc.start,
                                   goal=tuple(found["goal"].poses[-1]) if goal_esc else sc.goal)
    inner = dataclasses.replace(problem, scenario=inner_sc, warmed=set(), checked={})
    # the search between the poses with room gets what is left of the budget (an overlapped
    # inference's search subtracts the time since the query itself)
    left = s.time_limit_s if pending else max(1e-3, deadline - time.perf_counter())
    budget = s.max_expansions - (first.expanded_nodes if first is not None else 0)
    inner_cfg = dataclasses.replace(config, search=dataclasses.replace(s, time_limit_s=left,
                                                                       max_expansions=max(1, budget)),
                                    escape=dataclasses.replace(config.escape, enabled=False))
    r = _plan(inner, inner_cfg, guidance, seed, fallback, action_order)
    notes = [f"{end} {'boxed in' if first is None else 'without room'}: left by {len(e.length)} moves "
             f"({e.expansions} escape expansions)" for end, e in found.items()]
    r.reason = f"{r.reason}; " + "; ".join(notes)
    r.expanded_nodes += spent
    r.open_list_nodes += sum(e.open_list_nodes for e in found.values())
    r.escape_expansions = spent
    r.search_time_s += t_escape
    if not pending:
        r.time_s += t_escape
    if r.success:                    # joining the pieces is part of the plan's time
        t_join = time.perf_counter()
        _join_pieces(r, problem, config, found)
        t_join = time.perf_counter() - t_join
        r.search_time_s += t_join
        r.time_s += t_join
    return _joined(first, r)


def _joined(first: PlanResult | None, second: PlanResult) -> PlanResult:
    """`second` reported together with the exhausted search before it (if any)."""
    if first is None:
        return second
    second.reason = f"{first.reason}; escaping: {second.reason}"
    return _after(first, second)


def _join_pieces(r: PlanResult, problem: Problem, config: PlannerConfig, found: dict) -> None:
    """Replace r's path (between the poses with room) by the whole one, escapes included."""
    sc, v = problem.scenario, problem.vehicle
    spacing = config.motion.substep_m
    pieces, cost, length = [], r.cost, r.path_length_m
    if "start" in found:
        e = found["start"]
        pieces.append(escape.move_rows(e.poses, e.direction, e.steer, e.length, spacing, v.wheelbase_m))
        cost += escape.cost_of(e, config.costs, v.max_steer_rad, reverse=False)
        length += float(np.sum(e.length))
    pieces.append(r.path if not pieces else r.path[1:])
    if "goal" in found:
        e = found["goal"]
        back = escape.reverse_rows(escape.move_rows(e.poses, e.direction, e.steer, e.length, spacing,
                                                    v.wheelbase_m))
        pieces.append(back[1:])
        cost += escape.cost_of(e, config.costs, v.max_steer_rad, reverse=True)
        length += float(np.sum(e.length))
    path = np.concatenate(pieces)
    # a gear change where the pieces join costs what the search charges for one
    joins = np.cumsum([len(p) for p in pieces])[:-1] - 1
    cost += config.costs.switch_m * sum(1 for j in joins if path[j, 3] != path[j + 1, 3])
    path[0, :3], path[-1, :3] = sc.start, sc.goal
    r.path, r.cost, r.path_length_m = path, cost, length
    r.gear_switches = gear_switches(path)


def gear_switches(path: np.ndarray) -> int:
    """Direction changes along an (N, 4) path (x, y, heading, direction)."""
    return int(np.count_nonzero(np.diff(path[:, 3]) != 0))


def refined(problem: Problem, config: PlannerConfig) -> Problem:
    """The problem with closed-list cells of half the size in x and y, split by gear with
    `search.refine_gears` (compiled before use)."""
    return dataclasses.replace(problem, cells=problem.cells.refined(config.search.refine_gears))


def _then(first: PlanResult, problem: Problem, config: PlannerConfig, guidance, seed, order,
          why: str, label: str, tight: bool, resume: bool = False) -> PlanResult:
    """A second search with what is left of the budget, reported together with the first."""
    s = config.search
    spent = first.time_s             # inference included: a fallback gets no extra budget
    guidance = _settled(guidance, first)
    if guidance is not None:         # the query's first search made the unguided expansions
        guidance = dataclasses.replace(guidance, unguided_expansions=0)
    warmup(problem, config, guidance, tight)
    second = _search(problem, config, guidance, seed, order, max(0, s.max_expansions - first.expanded_nodes),
                     max(0.0, s.time_limit_s - spent), tight, resume)
    second.reason = f"{why} ({first.reason}); {label}: {second.reason}"
    return _after(first, second)


def _settled(guidance: Guidance | None, first: PlanResult) -> Guidance | None:
    """The guidance of a search that follows `first`: an overlapped inference's map is there
    now, and its time is `first`'s, counted once."""
    if guidance is None or guidance.t_query is None:
        return guidance
    return dataclasses.replace(guidance, dmap=np.asarray(ready_map(guidance.dmap)), t_query=None,
                               inference_time_s=first.inference_time_s)


def _after(first: PlanResult, second: PlanResult) -> PlanResult:
    """`second`'s counters and times with `first`'s (the search it followed) added; an
    inference both report is counted once."""
    for f in ("expanded_nodes", "open_list_nodes", "analytic_attempts", "time_s",
              "heuristic_time_s", "search_time_s", "pruned_successors", "inference_wait_s",
              "unpruned_before_map", "step_time_s", "shot_time_s", "escape_expansions"):
        setattr(second, f, getattr(second, f) + getattr(first, f))
    if first.inference_time_s is not None:
        second.time_s -= second.inference_time_s or 0.0
        second.inference_time_s = first.inference_time_s
    second.fallback = first.fallback or second.fallback
    second.expanded_xy = np.concatenate([first.expanded_xy, second.expanded_xy])
    return second


class _Draws:
    """Algorithm 2's U(0, 1) draws, one row of `n` per expanded node, drawn in blocks (64 rows,
    doubling up to 4,096): the same values in the same order as one `rng.random(n)` per node
    (NumPy's generators fill a block as consecutive calls would), without a generator call per
    node (in a plan those cost ~3 % of the time of a paper or `complex` lot's guided plan, measured)."""

    def __init__(self, rng: np.random.Generator, n: int):
        self.rng, self.n, self.rows, self.i, self.size = rng, n, None, 0, 64

    def __call__(self) -> np.ndarray:
        if self.rows is None or self.i == len(self.rows):
            self.rows, self.i = self.rng.random((self.size, self.n), dtype=np.float32), 0
            self.size = min(2 * self.size, 4096)
        self.i += 1
        return self.rows[self.i - 1]


class _Nodes:
    """Search tree, one entry per node id: Python lists (the fastest per-item store in CPython)."""

    def __init__(self):
        self.pose, self.g, self.parent, self.dir, self.steer, self.cell, self.h_rs, self.length = \
            ([] for _ in range(8))

    def add(self, pose, g, parent, direction, steer, cell, h_rs, length=0.0) -> int:
        self.length.append(length)
        self.pose.append(pose)
        self.g.append(g)
        self.parent.append(parent)
        self.dir.append(direction)
        self.steer.append(steer)
        self.cell.append(cell)
        self.h_rs.append(h_rs)
        return len(self.g) - 1

    def chain(self, nid: int) -> list[int]:
        """Node ids from the start to `nid`."""
        out = []
        while nid >= 0:
            out.append(nid)
            nid = self.parent[nid]
        return out[::-1]


def _shot_of(rows: list, pose, n_act: int, problem: Problem, config: PlannerConfig) -> analytic.Shot | None:
    """The shot in a step-with-shot's output rows (`make_step`'s `shot`; the lists of floats
    the loop read), sampled again from `pose` in float64 (None if no word was free)."""
    verdict = analytic.unpack_shot(list(itertools.chain(*rows[n_act:]))[:analytic.PACKED_SHOT])
    return analytic.found_shot(verdict, pose, problem.vehicle.min_turn_radius_m, config.motion.substep_m)


def _resume_stages(guidance: Guidance, tau: float) -> list[float]:
    """The tau of each resumed stage after the guided search at `tau` ran dry: the configured
    resume threshold if it lies strictly between 0 and `tau`, then 0 (unguided)."""
    t = guidance.resume_threshold
    return ([t] if 0.0 < t < tau else []) + [0.0]


def _pruned_entries(deferred, dir_tab, steer_tab, unboost: float):
    """The successors pruning removed, in the order they were pruned, as the tuples a resumed
    search pushes: (f without the boost, pose, g, parent, direction, steer, cell, h_rs, length).
    `deferred` holds (node, its g, its expansion's packed rows as the loop read them: lists of
    floats, `_COL`). Below tau every one of them was boosted, so its f is unboosted."""
    for nid, g, rows in deferred:
        for a, r in enumerate(rows):
            if r[_PRUNED] > 0.5:
                g2 = g + r[_COST]
                yield (g2 + r[_FH] / unboost, (r[0], r[1], r[2]), g2, nid, dir_tab[a], steer_tab[a],
                       int(r[_CELL]), r[_HRS], r[_LEN])


def _search(problem: Problem, config: PlannerConfig, guidance: Guidance | None, seed: int,
            order: np.ndarray | None, max_expansions: int, time_limit_s: float,
            tight: bool = False, resume: bool = False) -> PlanResult:
    """One run of Algorithm 1 (with Algorithm 2's pruning when `guidance` is given); `tight`
    adds the exact footprint test where the disc cover rejects a motion. With `resume` (and
    guidance), an exhausted open list is refilled with the successors pruning removed, and the
    search goes on from there unguided (reported as a fallback)."""
    sc, s = problem.scenario, config.search
    t0 = time.perf_counter()
    # An overlapped inference (guidance.t_query set) was started with the query: its time so
    # far counts in the budget and the result, and the map is awaited only when the first
    # expansion needs it to prune (after the heuristic map and the start's analytic shot,
    # which the inference overlaps; a query the start's shot solves never waits for it).
    pending = guidance is not None and guidance.t_query is not None
    before = t0 - guidance.t_query if pending else 0.0
    time_limit_s -= before
    hmap = holonomic_map(problem, config)
    hmap.cost.block_until_ready()
    t_heur = time.perf_counter() - t0
    wait = 0.0
    step = _step_for(problem, config, guidance is not None, tight)
    # one node per call: a node whose shot is due gets it in its step's call (`make_step`'s `shot`)
    fused = _step_for(problem, config, guidance is not None, tight, fused=True) if s.pop_batch == 1 else None
    consts = None if pending else _consts(problem, config, hmap, guidance, tight)
    # with guidance.wait_for_map False, expansions before the map is ready go unpruned
    early = pending and not guidance.wait_for_map
    unguided_early = 0
    # GuidanceConfig.unguided_expansions: the first `gate` expansions prune nothing (and, with
    # the inference inline, ask for no map); `ones_consts()` is the step's input for them
    gate = guidance.unguided_expansions if guidance is not None else 0
    open_consts = []

    def ones_consts() -> StepConsts:
        """The guided step's input with a map that keeps every successor, unboosted (made once)."""
        if not open_consts:
            open_consts.append(_consts(problem, config, hmap, dataclasses.replace(
                guidance, dmap=_ones_map(sc.shape_hw), area=0.0), tight))
        return open_consts[0]

    shoot = _shot_for(problem, config, tight) if fused is None else None
    n_act = int(problem.prims.steer.shape[0])
    actions = list(range(n_act)) if order is None else order.tolist()     # the order successors are pushed in
    draws = _Draws(np.random.default_rng(seed), n_act)
    dir_tab = np.asarray(problem.prims.direction, np.float64).tolist()
    steer_tab = np.asarray(problem.prims.steer, np.float64).tolist()
    no_draws = np.zeros(n_act, np.float32)

    nodes = _Nodes()
    start = tuple(float(v) for v in sc.start)
    start_cell = int(problem.cells.cell_of(np.asarray(start), sc.origin))
    # The start's heuristic decides nothing: it is the only node in the open list, and its shot
    # is always tried (since_shot starts high). So it is not computed (the exact Reeds-Shepp
    # length in NumPy took ~0.7 ms of a paper-lot plan).
    h0 = 0.0
    nodes.add(start, 0.0, -1, 0.0, 0.0, start_cell, h0)
    best_g = [math.inf] * problem.cells.n_cells
    best_g[start_cell] = 0.0
    closed = bytearray(problem.cells.n_cells)
    open_list = [(s.heuristic_weight * h0, 0)]
    expanded = attempts = pruned = 0
    t_steps = t_shots = 0.0
    since_shot = 10 ** 9
    expanded_xy = []
    reason, found = "open list exhausted", None
    k_pop = s.pop_batch
    keep_pruned = resume and guidance is not None
    # with resume: (node, its g, its expansion) of every node pruning removed successors of, made
    # into open-list entries only if the guided search runs dry (`_pruned_entries`; most never do)
    deferred = []
    unboost = 1.0 + (guidance.heuristic_boost if guidance is not None else 0.0)
    restored = -1
    # the resumed stages' tau: GuidanceConfig.resume_threshold first (if below the query's tau),
    # then 0 (unguided); `held` keeps the pruned entries still below the current stage's tau
    stages, held, stage_log = None, [], []
    while True:
        # (a loop: a stage that restores nothing is followed by the next at once)
        while not open_list and keep_pruned and (deferred or held) and found is None \
                and reason == "open list exhausted":
            if stages is None:
                stages = _resume_stages(guidance, float(consts.tau))
            # go on at the next stage's tau (0: prune nothing; same shapes, no recompile) and
            # push what pruning removed above it, where it is still the cheapest way into its cell
            tau_next = stages.pop(0)
            consts = consts.with_tau(tau_next)
            early, restored = False, max(restored, 0)
            entries = list(itertools.chain(held, _pruned_entries(deferred, dir_tab, steer_tab, unboost)))
            # below the stage's tau on the map the step prunes with (the step's own map_low)
            below = (np.asarray(map_low(consts.dmap, consts.grid.origin_xy, consts.grid.resolution_m,
                                        jnp.asarray([e[1][:2] for e in entries], jnp.float32), consts.tau))
                     if tau_next > 0 and entries else np.zeros(len(entries), bool))
            held, deferred, n_stage = [], [], 0
            for entry, is_low in zip(entries, below.tolist()):
                f, pose, g2, parent, d, st, c, hr, ln = entry
                if is_low:
                    held.append(entry)
                    continue
                if closed[c] or g2 >= best_g[c]:
                    continue
                best_g[c] = g2
                heapq.heappush(open_list, (f, nodes.add(pose, g2, parent, d, st, c, hr, ln)))
                n_stage += 1
            restored += n_stage
            stage_log.append((tau_next, n_stage))
            keep_pruned = bool(stages)         # the last stage prunes nothing: nothing to keep
        if not open_list:
            break
        if expanded >= max_expansions:
            reason = f"expansion budget reached ({s.max_expansions})"
            break
        if time.perf_counter() - t0 > time_limit_s:
            reason = f"time limit reached ({s.time_limit_s:g} s)"
            break
        batch = []                                     # up to k_pop live nodes, best first
        while open_list and len(batch) < min(k_pop, max_expansions - expanded):
            _, nid = heapq.heappop(open_list)
            cell = nodes.cell[nid]
            if closed[cell] or nodes.g[nid] > best_g[cell]:
                continue                               # superseded by a cheaper duplicate
            closed[cell] = 1
            batch.append(nid)
        shot_due = False                               # the shot is tried in the step's call
        for nid in batch:                              # in f order: the first shot found wins
            expanded += 1
            expanded_xy.append(nodes.pose[nid][:2])
            since_shot += 1
            if since_shot >= max(1, int(nodes.h_rs[nid] / s.analytic_every_m)):
                since_shot = 0
                attempts += 1
                if fused is not None and consts is not None:
                    shot_due = True                    # tried in the node's step call below
                    break                              # (the batch's only node)
                t_call = time.perf_counter()
                if fused is None:                      # batched pops: the shot alone
                    shot = shoot(nodes.pose[nid], nodes.dir[nid], nodes.steer[nid])
                else:
                    # An overlapped map not awaited yet: the shot runs first, so that a query it
                    # solves never waits for the map. Its call's expansion (with a map that
                    # prunes nothing) is dropped; the node is expanded with the map below.
                    row = _fill_node(np.empty(5 + n_act, np.float32), nodes.pose[nid], nodes.dir[nid],
                                     nodes.steer[nid], no_draws)
                    shot = _shot_of(np.asarray(fused(ones_consts(), row)).tolist(), nodes.pose[nid], n_act,
                                    problem, config)
                t_shots += time.perf_counter() - t_call
                if shot is not None:
                    found = (nid, shot)
                    break
        if found is not None:
            reason = "reached goal"
            break
        if not batch:
            continue
        use = consts
        if expanded - len(batch) < gate or (early and not map_ready(guidance.dmap)):
            # within the unguided expansions, or not waiting for the network: prune nothing
            # (a map of ones keeps every successor, unboosted) until the map is there
            use = ones_consts()
            unguided_early += len(batch)
        elif consts is None or early:                  # the map is needed (or here) now
            t_wait = time.perf_counter()
            guidance = dataclasses.replace(guidance, dmap=ready_map(guidance.dmap))
            wait = time.perf_counter() - t_wait
            if open_consts and guidance.area <= 0:
                # the map of ones' constants with the map: at a fixed tau their scalars are
                # the same (the ones map only keeps everything), so only the map changes
                # (~0.13 ms of a paper-lot plan, on caches the network has just used)
                use = consts = open_consts[0]._replace(dmap=jnp.asarray(guidance.dmap, jnp.float32))
            else:
                use = consts = _consts(problem, config, hmap, guidance, tight)
            early = False
        # the step's input, each row filled in place by `_fill_node` (a fresh array per call);
        # a batch is padded to its fixed size with copies of its first node (ignored)
        packed = np.empty((k_pop, 5 + n_act), np.float32)
        for i, nid in enumerate(batch):
            _fill_node(packed[i], nodes.pose[nid], nodes.dir[nid], nodes.steer[nid],
                       draws() if guidance is not None else no_draws)
        packed[len(batch):] = packed[0]
        t_call = time.perf_counter()
        if shot_due:
            outs = [np.asarray(fused(use, packed[0]))]
        elif k_pop == 1:
            outs = [np.asarray(step(use, packed[0]))]
        else:
            outs = np.asarray(step(use, packed))[:len(batch)]
        if shot_due:            # the call's time: the shot's and the node's expansion
            t_shots += time.perf_counter() - t_call
        else:
            t_steps += time.perf_counter() - t_call
        for nid, out in zip(batch, outs):
            # the packed rows as Python floats, read by column (_COL): one conversion per node
            rows = out.tolist()
            if shot_due:
                shot = _shot_of(rows, nodes.pose[nid], n_act, problem, config)
                if shot is not None:
                    found = (nid, shot)
                    break
                del rows[n_act:]
            g = nodes.g[nid]
            for a in actions:
                r = rows[a]
                if r[_KEEP] < 0.5:
                    continue
                c = int(r[_CELL])
                g2 = g + r[_COST]
                if closed[c] or g2 >= best_g[c]:
                    continue
                best_g[c] = g2
                cid = nodes.add((r[0], r[1], r[2]), g2, nid, dir_tab[a], steer_tab[a], c, r[_HRS], r[_LEN])
                heapq.heappush(open_list, (g2 + r[_FH], cid))
            if guidance is not None:
                n_pruned = sum(r[_PRUNED] > 0.5 for r in rows)
                pruned += n_pruned
                if keep_pruned and n_pruned:
                    deferred.append((nid, g, rows))     # made into entries only on a fallback
        if found is not None:
            reason = "reached goal"
            break

    if found is not None:            # the dense path is part of the plan, and of its time
        nid, shot = found
        chain = nodes.chain(nid)
        path = analytic.reconstruct(problem, np.asarray([nodes.pose[i] for i in chain]),
                                    np.asarray([nodes.dir[i] for i in chain[1:]]),
                                    np.asarray([nodes.steer[i] for i in chain[1:]]), shot,
                                    np.asarray([nodes.length[i] for i in chain[1:]]), config.motion.substep_m)
        if len(path) < 2:                              # start == goal: a trivial, valid path
            path = np.concatenate([path, path])
    t_total = time.perf_counter() - t0
    if restored >= 0:
        steps = "; ".join(f"unguided from its tree ({n} pruned successors restored)" if t == 0 else
                          f"at tau {t:g} from its tree ({n} pruned successors restored)" for t, n in stage_log)
        reason = f"guided search failed (open list exhausted); {steps}: {reason}"
    if pending:     # the wall time from the query; inference = what the search did not hide
        inf_t = before + wait
        t_all, t_search = before + t_total, t_total - t_heur - wait
    else:
        inf_t = guidance.inference_time_s if guidance is not None else None
        t_all, t_search = t_total + (inf_t or 0.0), t_total - t_heur
    common = dict(expanded_nodes=expanded, open_list_nodes=len(nodes.g), analytic_attempts=attempts,
                  time_s=t_all, heuristic_time_s=t_heur, inference_wait_s=wait,
                  unpruned_before_map=unguided_early,
                  search_time_s=t_search, inference_time_s=inf_t, pruned_successors=pruned,
                  expanded_xy=np.asarray(expanded_xy).reshape(-1, 2), fallback=restored >= 0,
                  step_time_s=t_steps, shot_time_s=t_shots)
    if found is None:
        return PlanResult(success=False, reason=reason, path=np.zeros((0, 4)), path_length_m=0.0,
                          gear_switches=0, cost=math.inf, **common)
    return PlanResult(success=True, reason=reason, path=path,
                      path_length_m=sum(nodes.length[i] for i in chain[1:]) + shot.length_m,
                      gear_switches=gear_switches(path), cost=nodes.g[nid] + shot.cost, **common)
