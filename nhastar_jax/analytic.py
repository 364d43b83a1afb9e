"""Analytic expansion (Reeds-Shepp shots to the exact goal) and path reconstruction.

A shot takes the shortest Reeds-Shepp words from a node to the goal, prices them with the
search's step costs, samples them at the collision-check spacing and keeps the cheapest one
whose every pose is free. `reconstruct` turns the node chain and the shot into the dense path.
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nhastar_jax import exact, geometry, reeds_shepp, runtime
from nhastar_jax.motion import (
    Costs,
    Grid,
    Primitives,
    arc_rows,
    many_poses_free,
    segment_cost,
)
from nhastar_jax.problem import Problem, check_poses


class Shot(NamedTuple):
    """A collision-free Reeds-Shepp completion from a node to the goal."""
    cost: float              # priced with the search's costs, after the node's action
    poses: np.ndarray        # (N, 3) sampled poses, excluding the node, ending at the goal
    directions: np.ndarray   # (N,) +1 / -1
    length_m: float


#: Segments shorter than this [m] are numerical noise of the word formulas, not manoeuvres: they
#: are neither priced (a 1e-8 m reverse segment would add a whole direction switch) nor sampled.
MIN_SEGMENT_M = 1e-4


def word_cost(costs: Costs, segments_m, kinds, prev_dir: float, prev_steer: float,
              max_steer_rad: float) -> float:
    """Cost of a Reeds-Shepp word after an action (prev_dir, prev_steer), segment by segment."""
    c, pd, ps = 0.0, prev_dir, prev_steer
    for length, kind in zip(segments_m, kinds):
        if abs(length) < MIN_SEGMENT_M:
            continue
        d = 1.0 if length > 0 else -1.0
        steer = float(kind) * max_steer_rad
        c += float(segment_cost(costs, abs(length), d, steer, pd, ps, max_steer_rad, xp=np))
        pd, ps = d, steer
    return c


def shot_np(problem: Problem, costs: Costs, n_words: int, substep_m: float, pose, prev_dir: float,
            prev_steer: float) -> Shot | None:
    """Try the `n_words` shortest words from `pose` to the goal; the cheapest free one wins."""
    veh = problem.vehicle
    rho = veh.min_turn_radius_m
    words = reeds_shepp.shortest_paths(pose, problem.scenario.goal, rho, n_words)
    if not words:
        return None
    priced = [(word_cost(costs, seg, kinds, prev_dir, prev_steer, veh.max_steer_rad), seg, kinds)
              for seg, kinds in words]
    samples = [reeds_shepp.sample_path(pose, seg, kinds, rho, substep_m)[:2] for _, seg, kinds in priced]
    ok = check_poses(problem.prims, problem.grid, np.concatenate([p for p, _ in samples]))
    best, i = None, 0
    for (c, seg, _), (poses, dirs) in zip(priced, samples):
        if ok[i:i + len(poses)].all() and (best is None or c < best.cost):
            best = Shot(c, poses, dirs, float(np.abs(seg).sum()))
        i += len(poses)
    return best


def reconstruct(problem: Problem, chain_poses: np.ndarray, chain_dir: np.ndarray,
                chain_steer: np.ndarray, shot: Shot, chain_length: np.ndarray,
                substep_m: float) -> np.ndarray:
    """Dense path (N, 4) of x, y, heading, direction from the start through the chain and shot.

    Args:
      chain_poses: (M + 1, 3) poses of the start and the M nodes on the way to the shot's node.
      chain_dir, chain_steer, chain_length: (M,) the action that reached each of those M nodes
        and its arc length [m] (sampled at most substep_m apart).
    """
    rows = [arc_rows(chain_poses, chain_dir, chain_steer, chain_length, substep_m, problem.vehicle.wheelbase_m),
            np.concatenate([shot.poses, shot.directions[:, None]], axis=-1)]
    body = np.concatenate(rows)
    first_dir = body[0, 3] if len(body) else 1.0
    path = np.concatenate([np.array([[*problem.scenario.start, first_dir]]), body])
    path[-1, :3] = problem.scenario.goal
    path[:, 2] = geometry.wrap_angle(path[:, 2])
    return path


# ----------------------------------------------------------------------------- jitted shot

class ShotConsts(NamedTuple):
    """Inputs of the jitted shot fixed for one query."""
    prims: Primitives
    grid: Grid
    goal: jax.Array           # (3,)
    costs: Costs
    footprint: exact.Footprint | None     # only in tight mode


class ShotOut(NamedTuple):
    """The jitted shot's verdict; the word is re-sampled in float64 on the host when found.
    It leaves the jitted call packed (`pack_shot`) and is unpacked on the host."""
    found: jax.Array          # () bool
    cost: jax.Array           # () cost of the chosen word (inf if none)
    segments: jax.Array       # (5,) its signed segment lengths [m]
    kinds: jax.Array          # (5,) its segment kinds (+1 left, 0 straight, -1 right)


def _word_poses(start, seg_m, kinds, s, rho):
    """Poses at arc lengths `s` (N,) along one word from `start`, exact arcs (JAX)."""
    kap = kinds.astype(jnp.float32) / rho                            # (5,) signed curvature per unit of s
    x, y, th = start[0], start[1], start[2]
    starts, ends = [], []
    acc = jnp.float32(0.0)
    for i in range(5):
        starts.append((x, y, th, acc, jnp.sin(th), jnp.cos(th)))
        seg = seg_m[i]
        k = kap[i]
        th2 = th + seg * k
        safe = jnp.where(k != 0, k, 1.0)
        x2 = jnp.where(k != 0, x + (jnp.sin(th2) - jnp.sin(th)) / safe, x + seg * jnp.cos(th))
        y2 = jnp.where(k != 0, y - (jnp.cos(th2) - jnp.cos(th)) / safe, y + seg * jnp.sin(th))
        x, y, th = x2, y2, th2
        acc = acc + jnp.abs(seg)
        ends.append(acc)
    bounds = jnp.stack(ends)                                         # (5,) cumulative |length|
    # per segment: start x, y, heading, arc length, sin and cos of the heading, sign, curvature
    table = jnp.stack([jnp.stack([st[j] for st in starts]) for j in range(6)] + [jnp.sign(seg_m), kap])

    def at_samples():                                                # (8, N): each sample's segment
        return table[:, jnp.sum(s[:, None] > bounds[None, :4], axis=-1)]

    def unknown():         # a non-finite start: every pose below is NaN either way
        return jnp.full((8,) + s.shape, jnp.nan, jnp.float32)

    # gathered apart from the trigonometry below, which then vectorises (runtime.apart: the
    # shot's sampling 52 -> 21 us); the predicate is the start's, unbatched over words
    sx, sy, sth, s0, ssin, scos, sign, k = runtime.apart(jnp.all(jnp.isfinite(start)), at_samples, unknown)
    u = (s - s0) * sign                                              # signed arc within segment
    safe = jnp.where(k != 0, k, 1.0)
    ths = sth + u * k
    xs = jnp.where(k != 0, sx + (jnp.sin(ths) - ssin) / safe, sx + u * scos)
    ys = jnp.where(k != 0, sy - (jnp.cos(ths) - scos) / safe, sy + u * ssin)
    return jnp.stack([xs, ys, ths], axis=-1), (x, y, th)


@functools.lru_cache(maxsize=32)
def make_shot(turn_radius_m: float, max_steer_rad: float, substep_m: float, n_words: int,
              max_length_m: float, tight: bool = False):
    """The analytic expansion as one jitted call: `(ShotConsts, pose (3,), prev_dir, prev_steer)
    -> ShotOut` packed in one buffer (`pack_shot`; `unpack_shot` reads it). `shot_body` is
    the same function unjitted, for a caller that fuses it into a jitted call of its own (the
    search's step does)."""
    return jax.jit(shot_body(turn_radius_m, max_steer_rad, substep_m, n_words, max_length_m, tight))


@functools.lru_cache(maxsize=32)
def shot_body(turn_radius_m: float, max_steer_rad: float, substep_m: float, n_words: int,
              max_length_m: float, tight: bool = False):
    """`make_shot`'s function before `jax.jit`: `(ShotConsts, pose, prev_dir, prev_steer) ->
    (PACKED_SHOT,) float32`.

    All 44 Reeds-Shepp words from the pose to the goal are solved at once; the `n_words`
    shortest distinct ones are priced with the search's costs, sampled every `substep_m` along
    their length and at their segment ends (up to `max_length_m`; a longer word is not tried) and collision-checked
    with the planner's model (with `tight`, a sample the disc cover rejects passes if the exact
    footprint test clears it); the cheapest free one is chosen. A word whose float32 end pose
    misses the goal by more than 1 cm / 0.6 deg is refused, never patched. Shapes are fixed, so
    it compiles once per map shape.
    """
    n_samples = max(1, math.ceil(max_length_m / substep_m))
    words = jnp.asarray(reeds_shepp.WORDS)

    def reeds_shepp_shot(k: ShotConsts, pose, prev_dir, prev_steer) -> ShotOut:
        x, y, phi = reeds_shepp.relative(pose, k.goal, jnp)
        valid, seg = reeds_shepp.candidates(x / turn_radius_m, y / turn_radius_m, phi, jnp, eps=1e-4)
        seg = seg * turn_radius_m                                     # (44, 5) [m]
        length = jnp.where(valid, jnp.abs(seg).sum(-1), jnp.inf)
        # the same path found by two formulas counts once (as in reeds_shepp.best_words)
        same = jnp.all(words[:, None] == words[None], -1) & jnp.all(
            jnp.abs(seg[:, None] - seg[None]) < 1e-4, -1)
        earlier = jnp.tril(jnp.ones((44, 44), bool), -1)
        dup = jnp.any(same & earlier & valid[None, :], axis=1)
        length = jnp.where(dup, jnp.inf, length)
        neg, idx = jax.lax.top_k(-length, n_words)                     # shortest first
        seg_k, kinds_k, len_k = seg[idx], words[idx], -neg
        cost = jnp.zeros(n_words)
        pd = jnp.broadcast_to(prev_dir, (n_words,))
        ps = jnp.broadcast_to(prev_steer, (n_words,))
        for i in range(5):
            part = seg_k[:, i]
            used = jnp.abs(part) >= MIN_SEGMENT_M
            d = jnp.where(part > 0, 1.0, -1.0)
            st = kinds_k[:, i].astype(jnp.float32) * max_steer_rad
            c = segment_cost(k.costs, jnp.abs(part), d, st, pd, ps, max_steer_rad)
            cost = cost + jnp.where(used, c, 0.0)
            pd, ps = jnp.where(used, d, pd), jnp.where(used, st, ps)
        s = jnp.minimum(jnp.arange(1, n_samples + 1) * substep_m, len_k[:, None])   # (n, N)
        # The segment ends (cusps among them) are sampled too: the disc cover is safe between
        # two checked samples when the body follows one arc between them
        # (motion.substep_clearance_m), which a cusp between them would break.
        seg_end = jnp.cumsum(jnp.abs(seg_k), axis=-1)                                  # (n, 5)
        s = jnp.concatenate([s, seg_end], axis=-1)                                    # (n, N + 5)
        poses, ends = jax.vmap(_word_poses, in_axes=(None, 0, 0, 0, None))(pose, seg_k, kinds_k, s, turn_radius_m)
        free = many_poses_free(k.prims, k.grid, poses)
        if tight:
            # The exact test's clearance covers any motion of one substep of arc length, cusps
            # included (exact.corner_travel_m), so a segment end also passes when the exact test
            # clears the two uniform samples around it (the node itself counts as clear). It
            # runs only when the cover rejects some sample.
            def with_exact():
                ex = exact.poses_clear(k.footprint, poses[:, :n_samples])               # (n, N)
                ex0 = jnp.concatenate([jnp.ones_like(ex[:, :1]), ex], axis=-1)        # index 0: the node
                lo = jnp.clip(jnp.floor(seg_end / substep_m).astype(jnp.int32), 0, n_samples)
                hi = jnp.clip(lo + 1, 0, n_samples)
                around = jnp.take_along_axis(ex0, lo, -1) & jnp.take_along_axis(ex0, hi, -1)
                # a word passes when one test clears all its samples (not a mix of the two:
                # search/step.py says why)
                return jnp.all(free, -1) | jnp.all(jnp.concatenate([ex, around], axis=-1), -1)
            # Needed only for a word the cover rejects that its cheap part does not already
            # refute (a sample the cover rejects whose centre is in a polygon or whose corner is
            # off the map fails the exact test too): else the verdicts are the same without it.
            dead = jnp.any(~free[:, :n_samples] & exact.surely_blocked(k.footprint, poses[:, :n_samples]), -1)
            needed = jnp.any(~jnp.all(free, -1) & ~dead)
            free = jax.lax.cond(needed, with_exact, lambda: jnp.all(free, -1))
        else:
            free = free.all(-1)
        end_err = jnp.hypot(ends[0] - k.goal[0], ends[1] - k.goal[1])
        end_yaw = jnp.abs(jnp.mod(ends[2] - k.goal[2] + jnp.pi, 2 * jnp.pi) - jnp.pi)
        ok = jnp.isfinite(len_k) & (len_k <= max_length_m) & free & (end_err < 1e-2) & (end_yaw < 1e-2)
        cost = jnp.where(ok, cost, jnp.inf)
        best = jnp.argmin(cost)
        return pack_shot(ShotOut(ok[best], cost[best], seg_k[best], kinds_k[best]))

    return reeds_shepp_shot


#: length of `pack_shot`'s buffer: found, cost, 5 segments, 5 kinds
PACKED_SHOT = 12


def pack_shot(out: ShotOut) -> jax.Array:
    """The shot's verdict as one (12,) float32 buffer: found, cost, 5 segments, 5 kinds. One
    result array is one transfer: four of them, read as `bool(found)`, `float(cost)` and two
    arrays, cost ~40-60 us of dispatch per shot (cProfile of the fixed scenarios)."""
    f32 = jnp.float32
    return jnp.concatenate([out.found.astype(f32)[None], out.cost.astype(f32)[None],
                            out.segments.astype(f32), out.kinds.astype(f32)])


def unpack_shot(a: np.ndarray) -> ShotOut:
    """`pack_shot`'s buffer on the host -> ShotOut of NumPy values (kinds as the words' ints)."""
    a = np.asarray(a)
    return ShotOut(found=bool(a[0] > 0.5), cost=float(a[1]), segments=a[2:7],
                   kinds=a[7:12].astype(reeds_shepp.WORDS.dtype))


def shot_jax(shot_fn, consts: ShotConsts, rho: float, substep_m: float, pose, prev_dir: float,
             prev_steer: float) -> Shot | None:
    """Run the jitted shot; a found word is sampled again in float64 for the returned path."""
    out = unpack_shot(shot_fn(consts, np.asarray(pose, np.float32), np.float32(prev_dir), np.float32(prev_steer)))
    return found_shot(out, pose, rho, substep_m)


def found_shot(out: ShotOut, pose, rho: float, substep_m: float) -> Shot | None:
    """The Shot of an unpacked verdict from `pose` (None if no word was free): the word is
    sampled again in float64 on the host."""
    if not out.found:
        return None
    seg, kinds = np.asarray(out.segments, np.float64), out.kinds
    poses, dirs, _ = reeds_shepp.sample_path(pose, seg, kinds, rho, substep_m)
    return Shot(float(out.cost), poses, dirs, float(np.abs(seg).sum()))
