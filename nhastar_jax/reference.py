"""Vectorised NumPy reference of `motion.expand`, for parity tests and a fair benchmark.

Its kinematics are written independently of `motion.make_primitives`: every sub-pose is the
node pose rotated about the instantaneous centre of rotation (no tabulated local arcs), and
the disc centres are placed from the body geometry. Arrays run over (nodes, actions, substeps,
discs) with no per-element Python loop, so `expand_np` on B nodes is what a careful NumPy
implementation would do.
"""
from __future__ import annotations

import numpy as np

from nhastar_jax import geometry
from nhastar_jax.motion import (
    Costs,
    MotionConfig,
    Vehicle,
    disc_cover,
    segment_cost,
    steering_angles,
)


def expand_np(poses, prev_dir, prev_steer, free: np.ndarray, origin_xy, resolution_m: float,
              vehicle: Vehicle = Vehicle(), motion: MotionConfig = MotionConfig(),
              costs: Costs = Costs()):
    """Same contract as `motion.expand` / `expand_batch`, in float64 NumPy.

    Args:
      poses: (3,) or (B, 3) node poses; prev_dir, prev_steer: scalars or (B,).
      free: (H, W) bool collision grid (`motion.Grid.free`).

    Returns:
      pose (..., A, 3), path (..., A, K, 3), cost (..., A), valid (..., A); the leading axis
      is present when `poses` is (B, 3).
    """
    poses = np.asarray(poses, np.float64)
    single = poses.ndim == 1
    p = poses.reshape(-1, 3)
    b = len(p)
    prev_dir = np.broadcast_to(np.asarray(prev_dir, np.float64), (b,))
    prev_steer = np.broadcast_to(np.asarray(prev_steer, np.float64), (b,))
    steer1 = steering_angles(vehicle, motion)
    steer = np.concatenate([steer1, steer1])                                  # (A,)
    direction = np.repeat([1.0, -1.0], len(steer1))                           # (A,)
    k = motion.n_substeps
    s = motion.step_m * np.arange(1, k + 1) / k                               # (K,)
    x0, y0, th0 = (p[:, i, None, None] for i in range(3))                     # (B, 1, 1)
    kappa = (np.tan(steer) / vehicle.wheelbase_m)[None, :, None]              # (1, A, 1)
    ds = (direction[:, None] * s[None, :])[None]                              # (1, A, K)
    straight = np.abs(kappa) < 1e-9
    radius = 1.0 / np.where(straight, 1.0, kappa)                             # signed, left +
    ths = th0 + np.where(straight, 0.0, ds * kappa)
    # rotation about the centre (x0 - R sin th0, y0 + R cos th0)
    xs = np.where(straight, x0 + ds * np.cos(th0), x0 - radius * np.sin(th0) + radius * np.sin(ths))
    ys = np.where(straight, y0 + ds * np.sin(th0), y0 + radius * np.cos(th0) - radius * np.cos(ths))
    path = np.stack([xs, ys, geometry.wrap_angle(ths)], axis=-1)              # (B, A, K, 3)
    discs = disc_cover(vehicle, motion).centers_m                             # (D, 2)
    c, sn = np.cos(ths)[..., None], np.sin(ths)[..., None]
    px = xs[..., None] + c * discs[:, 0] - sn * discs[:, 1]
    py = ys[..., None] + sn * discs[:, 0] + c * discs[:, 1]
    row, col, inside = geometry.pixel_index(np.stack([px, py], -1), np.asarray(origin_xy, np.float64),
                                            resolution_m, free.shape)
    ok = (inside & free[row, col]).reshape(b, len(steer), -1).all(-1)
    ok &= np.isfinite(p).all(-1)[:, None]
    cost = segment_cost(costs, motion.step_m, direction[None], steer[None], prev_dir[:, None],
                        prev_steer[:, None], vehicle.max_steer_rad, xp=np)
    out = (path[:, :, -1], path, np.broadcast_to(cost, ok.shape), ok)
    return tuple(o[0] for o in out) if single else out
