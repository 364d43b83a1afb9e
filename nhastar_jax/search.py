"""Hybrid A* (the paper's Algorithm 1) with a heapq open list and an optional guidance hook.

The Python loop owns all mutable state; each popped node costs one jitted call that expands
all actions, looks up both heuristics, computes closed-list cells and (when guided) the
pruning mask of Algorithm 2, and returns one packed (A, 7) array.
"""
from __future__ import annotations

import dataclasses
import functools
import heapq
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from nhastar_jax import geometry, heuristics, reeds_shepp
from nhastar_jax.motion import (Costs, Grid, MotionConfig, Primitives, Vehicle, arc_poses,
                                expand, make_grid, make_primitives, poses_free)
from nhastar_jax.world import Scenario


class PlanningError(ValueError):
    """The query cannot be planned as given (start or goal invalid)."""


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """Search parameters. Defaults follow the paper where it gives them (2 m x 2 m x 15 deg).

    Attributes:
      xy_cell_m, yaw_cell_deg: closed-list cell size.
      heuristic_weight: f = g + w * h.
      use_rs, use_holonomic: switch the two heuristic terms (h is their maximum).
      holo_cell_m: cell size of the holonomic cost map.
      analytic_every_m: a Reeds-Shepp shot is tried when at least max(1, floor(h_rs / this))
        expansions have passed since the last one (so every expansion once h_rs < this).
      analytic_paths: how many of the shortest words each shot collision-checks.
      max_expansions, time_limit_s: search budget.
    """
    xy_cell_m: float = 2.0
    yaw_cell_deg: float = 15.0
    heuristic_weight: float = 1.5
    use_rs: bool = True
    use_holonomic: bool = True
    holo_cell_m: float = 0.5
    analytic_every_m: float = 2.0
    analytic_paths: int = 3
    max_expansions: int = 20000
    time_limit_s: float = 20.0


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    motion: MotionConfig = MotionConfig()
    search: SearchConfig = SearchConfig()
    costs: Costs = Costs()


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """A scenario with its derived collision grid and coarse holonomic grid."""
    scenario: Scenario
    vehicle: Vehicle
    prims: Primitives
    grid: Grid
    holo_blocked: np.ndarray
    map_time_s: float


@dataclasses.dataclass(frozen=True)
class Guidance:
    """Algorithm 2's pruning inputs: a distribution map on the scenario grid, tau and p."""
    dmap: np.ndarray          # (H, W) float32 in [0, 1], same grid as the scenario
    threshold: float = 0.5
    prob: float = 0.8
    inference_time_s: float = 0.0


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
    fallback: bool = False
    expanded_xy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))


def prepare(scenario: Scenario, config: PlannerConfig = PlannerConfig()) -> Problem:
    """Derive the grids of a scenario (map building; not part of plan time)."""
    t0 = time.perf_counter()
    vehicle = scenario.vehicle_or_default
    prims = _primitives(vehicle, config.motion)
    polys = list(scenario.obstacles)
    grid = collision_grid(scenario, prims, config.motion)
    cell = config.search.holo_cell_m
    coarse_hw = (math.ceil(scenario.height_m / cell), math.ceil(scenario.width_m / cell))
    cdist = geometry.distance_field(coarse_hw, scenario.origin, cell, polys)
    clearance = min(0.5 * vehicle.width_m, vehicle.rear_overhang_m)
    blocked = heuristics.blocked_cells(cdist, cell, clearance)
    return Problem(scenario, vehicle, prims, grid, blocked, time.perf_counter() - t0)


def collision_grid(scenario: Scenario, prims: Primitives, motion: MotionConfig) -> Grid:
    """The scenario's collision grid, from the exact distance field of its polygons."""
    dist = geometry.distance_field(scenario.shape_hw, scenario.origin, scenario.resolution_m,
                                   list(scenario.obstacles))
    return make_grid(dist, scenario.origin, scenario.resolution_m, prims, motion)


def make_pose_check(config: PlannerConfig = PlannerConfig()):
    """`pose_ok(scenario, pose)` for world.sample_scenario: the planner's own collision model.

    The grid of the last scenario's obstacles is cached, since the sampler asks many times
    about one map.
    """
    cache: dict = {}

    def pose_ok(scenario: Scenario, pose) -> bool:
        key = id(scenario.obstacles)
        if key not in cache:
            cache.clear()
            prims = _primitives(scenario.vehicle_or_default, config.motion)
            cache[key] = (prims, collision_grid(scenario, prims, config.motion), scenario.obstacles)
        prims, grid, _ = cache[key]
        pose = np.asarray(pose, np.float64)
        return bool(np.all(np.isfinite(pose)) and check_poses(prims, grid, pose[None])[0])
    return pose_ok


@functools.lru_cache(maxsize=16)
def _primitives(vehicle: Vehicle, motion: MotionConfig) -> Primitives:
    return make_primitives(vehicle, motion)


@functools.lru_cache(maxsize=1)
def rs_table() -> heuristics.RSTable:
    """The shared Reeds-Shepp table (unit radius, so one serves every vehicle)."""
    return heuristics.make_rs_table()


@functools.lru_cache(maxsize=64)
def _make_step(turn_radius_m: float, xy_cell_m: float, n_yaw: int, nx: int,
               use_rs: bool, use_holo: bool, guided: bool):
    """The per-expansion jitted function; static values are closed over here."""

    def step(prims, grid, hmap, rs_table, goal, costs, weight, dmap, tau, prob, dyn):
        # dyn packs the per-node inputs into one transfer: pose (3), prev_dir, prev_steer,
        # then one U(0, 1) sample per action.
        pose, prev_dir, prev_steer, uniform = dyn[:3], dyn[3], dyn[4], dyn[5:]
        succ = expand(prims, grid, pose, prev_dir, prev_steer, costs)
        p = succ.pose
        h_rs = heuristics.rs_lookup(rs_table, p, goal, turn_radius_m)
        h = jnp.zeros(p.shape[0], jnp.float32)
        if use_rs:
            h = jnp.maximum(h, h_rs)
        if use_holo:
            h = jnp.maximum(h, heuristics.holonomic_lookup(hmap, p[:, :2]))
        ij = jnp.floor((p[:, :2] - grid.origin_xy) / xy_cell_m)
        yaw = jnp.floor(jnp.mod(p[:, 2], 2 * jnp.pi) / (2 * jnp.pi / n_yaw))
        yaw = jnp.clip(yaw, 0, n_yaw - 1)
        key = (ij[:, 1] * nx + ij[:, 0]) * n_yaw + yaw
        keep = succ.valid & jnp.isfinite(h)
        pruned = jnp.zeros_like(keep)
        if guided:
            pruned = prune_mask(dmap, grid.origin_xy, grid.resolution_m, p[:, :2], tau, prob, uniform)
            pruned = pruned & keep
            keep = keep & ~pruned
        flags = keep.astype(jnp.float32) + 2.0 * pruned.astype(jnp.float32)
        return jnp.stack([p[:, 0], p[:, 1], p[:, 2], succ.cost, weight * h, key, flags, h_rs],
                         axis=-1)

    return jax.jit(step)


def prune_mask(dmap: jax.Array, origin_xy: jax.Array, resolution_m: float, xy: jax.Array,
               threshold, prob, uniform: jax.Array) -> jax.Array:
    """Algorithm 2, lines 15-17, for all successors at once.

    Args:
      dmap: (H, W) distribution map; xy: (A, 2) successor positions [m];
      uniform: (A,) samples of U(0, 1).

    Returns:
      (A,) bool, True for successors skipped: map value below `threshold` and uniform < prob.
    """
    h, w = dmap.shape
    ij = jnp.floor((xy - origin_xy) / resolution_m)
    col = jnp.clip(ij[:, 0], 0, w - 1).astype(jnp.int32)
    row = jnp.clip(ij[:, 1], 0, h - 1).astype(jnp.int32)
    return (dmap[row, col] < threshold) & (uniform < prob)


_CHUNK = 512


def check_poses(prims: Primitives, grid: Grid, poses: np.ndarray) -> np.ndarray:
    """(N, 3) poses -> (N,) bool free, through the jitted checker in fixed-size chunks."""
    n = len(poses)
    out = np.empty(n, dtype=bool)
    for i in range(0, n, _CHUNK):
        chunk = np.zeros((_CHUNK, 3), np.float32)
        part = poses[i:i + _CHUNK]
        chunk[:len(part)] = part
        out[i:i + len(part)] = np.asarray(poses_free(prims, grid, chunk))[:len(part)]
    return out


def validate_query(problem: Problem) -> None:
    """Raise PlanningError naming the problem if start or goal is unusable."""
    sc = problem.scenario
    for name, pose in (("start", sc.start), ("goal", sc.goal)):
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise PlanningError(f"{name} pose must be 3 finite numbers, got {pose.tolist()}")
        ox, oy = sc.origin
        if not (ox <= pose[0] <= ox + sc.width_m and oy <= pose[1] <= oy + sc.height_m):
            raise PlanningError(
                f"{name} ({pose[0]:.2f}, {pose[1]:.2f}) is off the map "
                f"[{ox:.2f}, {ox + sc.width_m:.2f}] x [{oy:.2f}, {oy + sc.height_m:.2f}]")
        if not check_poses(problem.prims, problem.grid, pose[None])[0]:
            raise PlanningError(
                f"{name} ({pose[0]:.2f}, {pose[1]:.2f}, {math.degrees(pose[2]):.1f} deg) is in "
                f"collision or closer to an obstacle than the collision model allows")


def _segment_cost(costs: Costs, length: float, direction: float, steer: float, prev_dir: float,
                  prev_steer: float, max_steer: float) -> float:
    c = length * (1.0 + costs.reverse_factor * (direction < 0))
    c += costs.steer_w * abs(steer) / max_steer * length
    if prev_dir != 0:
        c += costs.steer_change_w * abs(steer - prev_steer) / max_steer
        c += costs.switch_m * (direction != prev_dir)
    return c


class _Search:
    """Mutable state of one search (lists indexed by node id)."""

    def __init__(self):
        self.pose: list[tuple] = []
        self.g: list[float] = []
        self.parent: list[int] = []
        self.action: list[int] = []
        self.dir: list[float] = []
        self.steer: list[float] = []
        self.cell: list[int] = []
        self.h_rs: list[float] = []

    def add(self, pose, g, parent, action, direction, steer, cell, h_rs) -> int:
        self.pose.append(pose)
        self.g.append(g)
        self.parent.append(parent)
        self.action.append(action)
        self.dir.append(direction)
        self.steer.append(steer)
        self.cell.append(cell)
        self.h_rs.append(h_rs)
        return len(self.g) - 1


def plan(problem: Problem, config: PlannerConfig = PlannerConfig(),
         guidance: Guidance | None = None, seed: int = 0, fallback: bool = True,
         action_order: np.ndarray | None = None) -> PlanResult:
    """Plan from the scenario's start to its goal.

    With `guidance`, successors are pruned as in Algorithm 2 (seeded by `seed`); if that search
    fails and `fallback` is set, the unguided search runs and both attempts are reported
    together. Compilation is done before the clock starts. `action_order` (a permutation of
    the action indices) sets the order successors are offered to the open list, which decides
    ties: the paper's way of diversifying expert paths.

    Raises:
      PlanningError: start or goal off the map, non-finite or in collision.
    """
    validate_query(problem)
    warmup(problem, config, guided=guidance is not None)
    result = _plan_once(problem, config, guidance, seed, action_order)
    if guidance is not None and not result.success and fallback:
        second = _plan_once(problem, config, None, seed, action_order)
        second.fallback = True
        second.reason = f"guided search failed ({result.reason}); unguided: {second.reason}"
        for f in ("expanded_nodes", "open_list_nodes", "analytic_attempts", "time_s",
                  "heuristic_time_s", "search_time_s", "pruned_successors"):
            setattr(second, f, getattr(second, f) + getattr(result, f))
        second.inference_time_s = result.inference_time_s
        second.expanded_xy = np.concatenate([result.expanded_xy, second.expanded_xy])
        result = second
    return result


_WARM: set = set()


def warmup(problem: Problem, config: PlannerConfig, guided: bool) -> None:
    """Compile every jitted function the search will call for this problem's shapes."""
    sc, s = problem.scenario, config.search
    key = (problem.grid.free.shape, problem.holo_blocked.shape, problem.vehicle, config.motion,
           s.xy_cell_m, s.yaw_cell_deg, s.use_rs, s.use_holonomic, guided)
    if key in _WARM:
        return
    hmap = heuristics.holonomic_map(problem.holo_blocked, sc.origin, s.holo_cell_m, sc.goal[:2])
    step, args = _step_args(problem, config, hmap, guided, None)
    np.asarray(step(*args(np.asarray(sc.start, np.float32), 0.0, 0.0, np.zeros(int(problem.prims.steer.shape[0]), np.float32))))
    check_poses(problem.prims, problem.grid, np.asarray(sc.start)[None])
    _WARM.add(key)


def _step_args(problem: Problem, config: PlannerConfig, hmap, guided: bool,
               guidance: Guidance | None):
    sc, s = problem.scenario, config.search
    n_yaw, nx = _cell_counts(sc, s)
    step = _make_step(problem.vehicle.min_turn_radius_m, s.xy_cell_m, n_yaw, nx,
                      s.use_rs, s.use_holonomic, guided)
    goal = jnp.asarray(sc.goal, jnp.float32)
    if guidance is not None:
        dmap = jnp.asarray(guidance.dmap, jnp.float32)
        tau, prob = jnp.float32(guidance.threshold), jnp.float32(guidance.prob)
    else:
        dmap = jnp.ones(problem.grid.free.shape, jnp.float32)
        tau, prob = jnp.float32(0.0), jnp.float32(0.0)
    weight = jnp.float32(s.heuristic_weight)
    costs = jax.tree_util.tree_map(jnp.float32, config.costs)
    fixed = (problem.prims, problem.grid, hmap, rs_table(), goal, costs, weight, dmap, tau, prob)

    def args(pose, prev_dir, prev_steer, uniform):
        dyn = np.empty(5 + len(uniform), np.float32)
        dyn[:3] = pose
        dyn[3] = prev_dir
        dyn[4] = prev_steer
        dyn[5:] = uniform
        return fixed + (dyn,)
    return step, args


def _cell_counts(sc: Scenario, s: SearchConfig) -> tuple[int, int]:
    """Heading bins and x cells of the closed list (the jitted key and the start's key agree)."""
    return int(round(360.0 / s.yaw_cell_deg)), math.ceil(sc.width_m / s.xy_cell_m) + 1


def _plan_once(problem: Problem, config: PlannerConfig, guidance: Guidance | None,
               seed: int, action_order: np.ndarray | None = None) -> PlanResult:
    sc, s = problem.scenario, config.search
    veh = problem.vehicle
    rho = veh.min_turn_radius_m
    goal = np.asarray(sc.goal, np.float64)
    t0 = time.perf_counter()
    hmap = heuristics.holonomic_map(problem.holo_blocked, sc.origin, s.holo_cell_m, goal[:2])
    hmap.cost.block_until_ready()
    t_heur = time.perf_counter() - t0
    step, args = _step_args(problem, config, hmap, guidance is not None, guidance)
    rng = np.random.default_rng(seed)
    n_act = int(problem.prims.steer.shape[0])
    steer_tab = np.asarray(problem.prims.steer, np.float64)
    dir_tab = np.asarray(problem.prims.direction, np.float64)
    zeros_u = np.zeros(n_act, np.float32)
    order = None if action_order is None else np.asarray(action_order, dtype=np.int64)
    if order is not None and sorted(order.tolist()) != list(range(n_act)):
        raise ValueError(f"action_order must be a permutation of 0..{n_act - 1}")

    st = _Search()
    start = tuple(float(v) for v in sc.start)
    n_yaw, nx = _cell_counts(sc, s)
    ix = math.floor((start[0] - sc.origin[0]) / s.xy_cell_m)
    iy = math.floor((start[1] - sc.origin[1]) / s.xy_cell_m)
    iyaw = min(n_yaw - 1, math.floor((start[2] % (2 * math.pi)) / (2 * math.pi / n_yaw)))
    start_cell = (iy * nx + ix) * n_yaw + iyaw
    h0 = float(reeds_shepp.length_m(np.asarray(start), goal, rho))
    st.add(start, 0.0, -1, -1, 0.0, 0.0, start_cell, h0)
    best: dict[int, float] = {start_cell: 0.0}
    closed: set[int] = set()
    heap = [(s.heuristic_weight * h0, 0, 0)]
    tie = 1
    expanded = 0
    pushed = 1
    attempts = 0
    pruned_total = 0
    since_shot = 10 ** 9
    expanded_xy = []
    reason = "open list exhausted"
    found = None
    while heap:
        if expanded >= s.max_expansions:
            reason = f"expansion budget reached ({s.max_expansions})"
            break
        if time.perf_counter() - t0 > s.time_limit_s:
            reason = f"time limit reached ({s.time_limit_s:g} s)"
            break
        _, _, nid = heapq.heappop(heap)
        cell = st.cell[nid]
        if cell in closed or st.g[nid] > best[cell]:
            continue
        closed.add(cell)
        expanded += 1
        pose = st.pose[nid]
        expanded_xy.append(pose[:2])

        uniform = rng.random(n_act, dtype=np.float32) if guidance is not None else zeros_u
        out = np.asarray(step(*args(np.asarray(pose, np.float32), st.dir[nid], st.steer[nid],
                                    uniform)))
        since_shot += 1
        if since_shot >= max(1, int(st.h_rs[nid] / s.analytic_every_m)):
            since_shot = 0
            attempts += 1
            shot = _analytic(problem, config, pose, st.dir[nid], st.steer[nid])
            if shot is not None:
                found = (nid, shot)
                reason = "reached goal"
                break
        flags = out[:, 6]
        if guidance is not None:
            pruned_total += int(np.count_nonzero(flags >= 2))
        g = st.g[nid]
        kept = np.flatnonzero(flags == 1.0) if order is None else order[flags[order] == 1.0]
        for a in kept:
            row = out[a]
            ckey = int(row[5])
            if ckey in closed:
                continue
            g2 = g + float(row[3])
            if g2 >= best.get(ckey, math.inf):
                continue
            best[ckey] = g2
            cid = st.add((float(row[0]), float(row[1]), float(row[2])), g2, nid, int(a),
                         dir_tab[a], steer_tab[a], ckey, float(row[7]))
            heapq.heappush(heap, (g2 + float(row[4]), tie, cid))
            tie += 1
            pushed += 1

    t_total = time.perf_counter() - t0
    inf_t = guidance.inference_time_s if guidance is not None else None
    common = dict(expanded_nodes=expanded, open_list_nodes=pushed, analytic_attempts=attempts,
                  time_s=t_total + (inf_t or 0.0), heuristic_time_s=t_heur,
                  search_time_s=t_total - t_heur, inference_time_s=inf_t,
                  pruned_successors=pruned_total, expanded_xy=np.asarray(expanded_xy).reshape(-1, 2))
    if found is None:
        return PlanResult(success=False, reason=reason, path=np.zeros((0, 4)), path_length_m=0.0,
                          gear_switches=0, cost=math.inf, **common)
    path, length, cost = _reconstruct(problem, config, st, *found)
    switches = int(np.count_nonzero(np.diff(path[:, 3]) != 0))
    return PlanResult(success=True, reason=reason, path=path, path_length_m=length,
                      gear_switches=switches, cost=cost, **common)


def _analytic(problem: Problem, config: PlannerConfig, pose, prev_dir, prev_steer):
    """Try the shortest Reeds-Shepp words from `pose` to the goal, cheapest first.

    Words are priced with the search's costs, sampled, and collision-checked in one batched
    call; the cheapest free word wins.
    """
    veh, costs = problem.vehicle, config.costs
    rho = veh.min_turn_radius_m
    words = reeds_shepp.shortest_paths(pose, problem.scenario.goal, rho,
                                       config.search.analytic_paths)
    priced = []
    for seg, kinds in words:
        c, pd, ps = 0.0, prev_dir, prev_steer
        for l, k in zip(seg, kinds):
            if abs(l) < 1e-9:
                continue
            d = 1.0 if l > 0 else -1.0
            st = float(k) * veh.max_steer_rad
            c += _segment_cost(costs, abs(l), d, st, pd, ps, veh.max_steer_rad)
            pd, ps = d, st
        priced.append((c, seg, kinds))
    if not priced:
        return None
    samples = [reeds_shepp.sample_path(pose, seg, kinds, rho, config.motion.substep_m)[:2]
               for _, seg, kinds in priced]
    ok = check_poses(problem.prims, problem.grid, np.concatenate([p for p, _ in samples]))
    best, i = None, 0
    for (c, seg, _), (poses, dirs) in zip(priced, samples):
        if ok[i:i + len(poses)].all() and (best is None or c < best[0]):
            best = (c, poses, dirs, float(np.abs(seg).sum()))
        i += len(poses)
    return best


def _reconstruct(problem: Problem, config: PlannerConfig, st: _Search, nid: int, shot):
    """Dense path from the start through the node chain and the analytic shot."""
    veh = problem.vehicle
    chain = []
    while nid > 0:
        chain.append(nid)
        nid = st.parent[nid]
    chain.reverse()
    k = config.motion.n_substeps
    s = config.motion.step_m * np.arange(1, k + 1) / k
    rows = []
    for cid in chain:
        px, py, pth = st.pose[st.parent[cid]]
        d, delta = st.dir[cid], st.steer[cid]
        local = arc_poses(np.full(k, delta), np.full(k, d), s, veh.wheelbase_m)
        c, sn = math.cos(pth), math.sin(pth)
        x = px + c * local[:, 0] - sn * local[:, 1]
        y = py + sn * local[:, 0] + c * local[:, 1]
        rows.append(np.stack([x, y, pth + local[:, 2], np.full(k, d)], -1))
    shot_cost, poses, dirs, shot_len = shot
    rows.append(np.concatenate([poses, dirs[:, None]], axis=-1))
    body = np.concatenate(rows)
    first_dir = body[0, 3] if len(body) else 1.0
    path = np.concatenate([np.array([[*problem.scenario.start, first_dir]]), body])
    path[:, 2] = geometry.wrap_angle(path[:, 2])
    path[-1, :3] = problem.scenario.goal
    path[-1, 2] = geometry.wrap_angle(path[-1, 2])
    length = len(chain) * config.motion.step_m + shot_len
    cost = (st.g[chain[-1]] if chain else 0.0) + shot_cost
    return path, length, cost
