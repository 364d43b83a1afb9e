"""Shortcuts: a pass after the search that replaces stretches of a found path by cheaper
collision-free Reeds-Shepp words.

Hybrid A* returns a path of its closed cells' representatives, not the cheapest path through
them: weighted, on a lattice of fixed arcs, it keeps detours (a gear switch more than needed, an
arc too many). The pass tries Reeds-Shepp words between poses of the path itself, all pairs in
batched jitted calls (`analytic.shot_body` over target poses: the planner's disc cover and
costs), then walks the path from its start and splices in, from each pose, the
farthest word that lowers the whole path's cost. Every splice is priced again with the search's
step-cost formula over the new path, so the pass never makes a path dearer, and it keeps the
path's start and goal. It is the same for every planner: a caller that compares planners
shortcuts all of them, and counts its time.
"""
from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from nhastar_jax import analytic, geometry
from nhastar_jax.motion import segment_cost

#: pairs per jitted call: the smallest of these that holds them, else chunks of the largest
#: (padded: one compile per size and map shape)
BATCHES = (16, 64)

#: longest word tried [m]: a shot's cost grows with the samples of its longest word
REACH_M = 8.0


def path_steering(path: np.ndarray, wheelbase_m: float, steers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per step of a sampled path (N, 4): its length [m] and its steering angle [rad], read from
    the heading change and snapped to the nearest of `steers` (the planner's arcs and the
    Reeds-Shepp words' 0 and full lock). (N - 1,) each."""
    d = np.diff(path[:, :2], axis=0)
    ds = np.hypot(d[:, 0], d[:, 1])
    dth = np.mod(np.diff(path[:, 2]) + np.pi, 2.0 * np.pi) - np.pi
    kappa = np.where(ds > 1e-9, dth / np.maximum(ds, 1e-9), 0.0) * path[1:, 3]
    raw = np.arctan(wheelbase_m * kappa)
    snap = steers[np.argmin(np.abs(raw[:, None] - steers[None, :]), axis=1)]
    return ds, snap


def _step_costs(path, costs, max_steer_rad, ds, st) -> np.ndarray:
    """Each step's cost of a sampled path, from `path_steering`'s lengths and angles."""
    dirs = path[1:, 3]
    pd, ps = np.r_[0.0, dirs[:-1]], np.r_[0.0, st[:-1]]
    return segment_cost(costs, ds, dirs, st, pd, ps, max_steer_rad, xp=np)


def path_cost(path: np.ndarray, costs, wheelbase_m: float, max_steer_rad: float, steers: np.ndarray) -> float:
    """The search's cost of a sampled path (N, 4: x, y, heading, direction), step by step."""
    return float(np.sum(_step_costs(path, costs, max_steer_rad, *path_steering(path, wheelbase_m, steers))))


@functools.lru_cache(maxsize=16)
def _pair_shots(turn_radius_m: float, max_steer_rad: float, substep_m: float, n_words: int,
                max_length_m: float, tight: bool = False):
    """Jitted: (ShotConsts with goals (B, 3), poses (B, 3), prev_dir (B,), prev_steer (B,)) ->
    (B, PACKED_SHOT): the analytic shot of each pose to its own goal, checked with the disc
    cover alone (batched, the tight shot's exact test would run for every word: `lax.cond`
    under `vmap` takes both branches)."""
    body = analytic.shot_body(turn_radius_m, max_steer_rad, substep_m, n_words, max_length_m, tight)
    axes = analytic.ShotConsts(None, None, 0, None, None)
    return jax.jit(jax.vmap(body, in_axes=(axes, 0, 0, 0)))


def _steer_set(problem) -> np.ndarray:
    m = float(problem.vehicle.max_steer_rad)
    return np.unique(np.r_[np.asarray(problem.prims.steer, np.float64), 0.0, m, -m])


def _shots_for(problem, config, tight: bool = False):
    """The jitted pair shots and their constants for this map (kept on the problem)."""
    key = ("shortcut", config.costs, config.motion, config.search.analytic_paths, tight)
    if key not in problem.checked:
        veh = problem.vehicle
        fn = _pair_shots(float(veh.min_turn_radius_m), float(veh.max_steer_rad),
                         float(config.motion.substep_m), int(config.search.analytic_paths), REACH_M, tight)
        consts = analytic.ShotConsts(problem.prims, problem.grid, None,
                                     jax.tree_util.tree_map(jnp.float32, config.costs),
                                     problem.footprint if tight else None)
        problem.checked[key] = fn, consts
    return problem.checked[key]


def warmup(problem, config, exact: bool = False) -> None:
    """Compile the pass's jitted calls for this map (as the search compiles before its clock)."""
    for tight in (False, True) if exact else (False,):
        fn, consts = _shots_for(problem, config, tight)
        for b in BATCHES:
            z = np.zeros((b, 3), np.float32)
            jax.block_until_ready(fn(consts._replace(goal=z), z, z[:, 0], z[:, 0]))


def shorten(problem, config, path: np.ndarray, spacing_m: float = 2.0,
            exact: bool = False) -> tuple[np.ndarray, dict]:
    """Shortcut a found path (N, 4) of `problem`, planned with `config`.

    Poses every `spacing_m` of path length (and the goal) are the splice points. Returns the
    new path (never dearer than `path`; `path` itself when nothing helps) and a dict of what
    the pass did: cost before and after, splices, pairs tried, seconds.
    """
    t0 = time.perf_counter()
    veh, sub = problem.vehicle, float(config.motion.substep_m)
    rho, max_steer = float(veh.min_turn_radius_m), float(veh.max_steer_rad)
    steers = _steer_set(problem)
    path = np.asarray(path, np.float64)

    def price(p):
        return path_cost(p, config.costs, float(veh.wheelbase_m), max_steer, steers)

    ds, st = path_steering(path, float(veh.wheelbase_m), steers)
    step_cost = _step_costs(path, config.costs, max_steer, ds, st)
    before = float(np.sum(step_cost))
    # splice points: every spacing_m of arc length, and the goal
    arc = np.r_[0.0, np.cumsum(ds)]
    marks = np.unique(np.r_[np.searchsorted(arc, np.arange(0.0, arc[-1], spacing_m)), len(path) - 1])
    pose = path[marks, :3]
    ii, jj = np.triu_indices(len(marks), k=2)
    # A word costs at least its length, and is at least as long as the straight line: only a
    # pair that far apart by less than the cost of the stretch it would replace can help, and
    # none farther apart than REACH_M (the longest word tried; the shot drops longer ones).
    # (The Reeds-Shepp length itself, in NumPy, cost more than the pairs it ruled out.)
    acc = np.r_[0.0, np.cumsum(step_cost)][marks]
    gap = np.hypot(pose[jj, 0] - pose[ii, 0], pose[jj, 1] - pose[ii, 1])
    keep = (gap < acc[jj] - acc[ii] - 1e-6) & (gap <= REACH_M)
    ii, jj = ii[keep], jj[keep]
    info = {"cost_before": before, "pairs": int(len(ii)), "splices": 0}
    if len(ii) == 0:
        info.update(cost_after=before, seconds=time.perf_counter() - t0)
        return path, info
    # what arrives at each splice point (for the word's switch and steering-change costs)
    arr_dir = np.r_[0.0, path[1:, 3]][marks]
    arr_steer = np.r_[0.0, st][marks]
    t_shots = time.perf_counter()
    found = np.zeros((len(marks), len(marks)), bool)
    words = {}

    def shoot(ii, jj, tight):
        fn, consts = _shots_for(problem, config, tight)
        step = next((b for b in BATCHES if b >= len(ii)), BATCHES[-1])
        for lo in range(0, len(ii), step):
            a, b = ii[lo:lo + step], jj[lo:lo + step]
            n = len(a)
            # padded with the last pair, cast in NumPy (a float64 -> float32 cast by jnp.asarray
            # compiles a conversion per shape, ~60 ms at a size's first call)
            pad = lambda v: np.concatenate([v, np.repeat(v[-1:], step - n, 0)]).astype(np.float32)  # noqa: E731
            out = np.asarray(fn(consts._replace(goal=pad(pose[b])), pad(pose[a]), pad(arr_dir[a]),
                                pad(arr_steer[a])))[:n]
            for k in np.flatnonzero(out[:, 0] > 0.5):
                found[a[k], b[k]] = True
                words[(int(a[k]), int(b[k]))] = analytic.unpack_shot(out[k])

    shoot(ii, jj, False)
    if exact:
        # the pairs the disc cover refused, again with the exact footprint test behind it
        # (every one of them runs it, so batching them wastes nothing on lax.cond's both sides)
        miss = ~found[ii, jj]
        info["exact_pairs"] = int(miss.sum())
        if miss.any():
            shoot(ii[miss], jj[miss], True)
    info["shots_s"] = time.perf_counter() - t_shots
    # walk from the start: from each splice point, the farthest word that lowers the cost
    # (first a word dearer than the stretch it replaces is passed over; then the whole new
    # path is priced exactly)
    best, cur = before, path
    offset = 0                      # index shift of the marks after earlier splices
    i = 0
    while i < len(marks) - 1:
        taken = False
        for j in np.flatnonzero(found[i])[::-1]:
            w = words[(i, int(j))]
            if w.cost >= acc[j] - acc[i] - 1e-6:
                continue
            shot = analytic.found_shot(w, cur[marks[i] + offset, :3], rho, sub)
            piece = np.c_[shot.poses, shot.directions]
            tail = path[marks[j]:].copy()
            tail[0] = piece[-1]
            cand = np.concatenate([cur[:marks[i] + offset + 1], piece[:-1], tail])
            c = price(cand)
            if c < best - 1e-6:
                offset = (marks[i] + offset + 1 + len(piece) - 1) - marks[j]
                best, cur, i, taken = c, cand, int(j), True
                info["splices"] += 1
                break
        if not taken:
            i += 1
    info.update(cost_after=best, seconds=time.perf_counter() - t0)
    return cur, info


def apply(problem, config, result, spacing_m: float | None = None):
    """`result` (a `search.PlanResult`) with its path shortcut (`shorten`): its path, cost,
    length and gear switches those of the new path, the pass's seconds added to its time and
    kept in `shortcut_time_s`, and the path and cost before the pass in `search_path` and
    `search_cost`. The new cost is the search's reported cost less what the pass saved (the
    same figure wherever the pass prices the input as the search does, which the tests check).
    `spacing_m` defaults to `config.search.shortcut_m` (or 2 m when that is off)."""
    if not result.success:
        return result
    if spacing_m is None:
        spacing_m = config.search.shortcut_m or 2.0
    path, info = shorten(problem, config, result.path, spacing_m)
    if info["splices"] == 0:
        return dataclasses.replace(result, time_s=result.time_s + info["seconds"],
                                   shortcut_time_s=info["seconds"], search_path=result.path,
                                   search_cost=result.cost)
    length = float(np.sum(np.hypot(*np.diff(path[:, :2], axis=0).T)))
    cost = result.cost - (info["cost_before"] - info["cost_after"])
    return dataclasses.replace(result, path=path, cost=float(cost), path_length_m=length,
                               gear_switches=geometry.gear_switches(path),
                               time_s=result.time_s + info["seconds"], shortcut_time_s=info["seconds"],
                               search_path=result.path, search_cost=result.cost)


__all__ = ["apply", "path_cost", "path_steering", "shorten", "warmup"]
