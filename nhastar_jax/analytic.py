"""Analytic expansion (Reeds-Shepp shots to the exact goal) and path reconstruction.

A shot takes the shortest Reeds-Shepp words from a node to the goal, prices them with the
search's step costs, samples them at the collision-check spacing and keeps the cheapest one
whose every pose is free. `reconstruct` turns the node chain and the shot into the dense path.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from nhastar_jax import geometry, reeds_shepp
from nhastar_jax.motion import Costs, arc_poses, segment_cost
from nhastar_jax.problem import Problem, check_poses


class Shot(NamedTuple):
    """A collision-free Reeds-Shepp completion from a node to the goal."""
    cost: float              # priced with the search's costs, after the node's action
    poses: np.ndarray        # (N, 3) sampled poses, excluding the node, ending at the goal
    directions: np.ndarray   # (N,) +1 / -1
    length_m: float


def word_cost(costs: Costs, segments_m, kinds, prev_dir: float, prev_steer: float,
              max_steer_rad: float) -> float:
    """Cost of a Reeds-Shepp word after an action (prev_dir, prev_steer), segment by segment."""
    c, pd, ps = 0.0, prev_dir, prev_steer
    for length, kind in zip(segments_m, kinds):
        if abs(length) < 1e-9:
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
                chain_steer: np.ndarray, shot: Shot, n_substeps: int, step_m: float) -> np.ndarray:
    """Dense path (N, 4) of x, y, heading, direction from the start through the chain and shot.

    Args:
      chain_poses: (M + 1, 3) poses of the start and the M nodes on the way to the shot's node.
      chain_dir, chain_steer: (M,) the action that reached each of those M nodes.
    """
    veh = problem.vehicle
    k = n_substeps
    s = step_m * np.arange(1, k + 1) / k
    rows = []
    for (px, py, pth), d, delta in zip(chain_poses[:-1], chain_dir, chain_steer):
        local = arc_poses(np.full(k, delta), np.full(k, d), s, veh.wheelbase_m)
        c, sn = math.cos(pth), math.sin(pth)
        x = px + c * local[:, 0] - sn * local[:, 1]
        y = py + sn * local[:, 0] + c * local[:, 1]
        rows.append(np.stack([x, y, pth + local[:, 2], np.full(k, d)], -1))
    rows.append(np.concatenate([shot.poses, shot.directions[:, None]], axis=-1))
    body = np.concatenate(rows)
    first_dir = body[0, 3] if len(body) else 1.0
    path = np.concatenate([np.array([[*problem.scenario.start, first_dir]]), body])
    path[-1, :3] = problem.scenario.goal
    path[:, 2] = geometry.wrap_angle(path[:, 2])
    return path
