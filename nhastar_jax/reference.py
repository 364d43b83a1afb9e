"""Plain NumPy reference of `motion.expand`, written independently for parity tests and benchmarks.

It rotates each pose about the instantaneous centre of rotation instead of using the tabulated
closed-form arcs, and looks discs up one node at a time.
"""
from __future__ import annotations

import math

import numpy as np

from nhastar_jax.motion import Costs, MotionConfig, Vehicle, disc_cover


def expand_np(pose, prev_dir: float, prev_steer: float, free: np.ndarray, origin_xy,
              resolution_m: float, vehicle: Vehicle = Vehicle(),
              motion: MotionConfig = MotionConfig(), costs: Costs = Costs()):
    """Same contract as `motion.expand`, in float64 NumPy.

    Returns:
      (pose (A, 3), path (A, K, 3), cost (A,), valid (A,)).
    """
    x0, y0, th0 = (float(v) for v in pose)
    steers = np.linspace(-vehicle.max_steer_rad, vehicle.max_steer_rad, motion.n_steer)
    k = motion.n_substeps
    s = motion.step_m * np.arange(1, k + 1) / k
    discs = disc_cover(vehicle, motion)
    disc_x, disc_y = discs.centers_m[:, 0], discs.centers_m[:, 1]
    h, w = free.shape
    paths, costs_out, valid = [], [], []
    for direction in (1.0, -1.0):
        for delta in steers:
            if abs(math.tan(delta)) < 1e-9:
                xs = x0 + direction * s * math.cos(th0)
                ys = y0 + direction * s * math.sin(th0)
                ths = np.full_like(s, th0)
            else:
                radius = vehicle.wheelbase_m / math.tan(delta)     # signed, left positive
                cx, cy = x0 - radius * math.sin(th0), y0 + radius * math.cos(th0)
                ang = direction * s / radius
                ths = th0 + ang
                xs = cx + radius * np.sin(ths)
                ys = cy - radius * np.cos(ths)
            ths_w = (ths + math.pi) % (2 * math.pi) - math.pi
            paths.append(np.stack([xs, ys, ths_w], axis=-1))
            ok = np.isfinite([x0, y0, th0]).all()
            if ok:
                c, sn = np.cos(ths)[:, None], np.sin(ths)[:, None]
                px = xs[:, None] + c * disc_x[None, :] - sn * disc_y[None, :]
                py = ys[:, None] + sn * disc_x[None, :] + c * disc_y[None, :]
                col = np.floor((px - origin_xy[0]) / resolution_m)
                row = np.floor((py - origin_xy[1]) / resolution_m)
                inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
                ok = bool(inside.all()) and bool(free[row.astype(int), col.astype(int)].all())
            valid.append(ok)
            norm = vehicle.max_steer_rad
            c = motion.step_m * (1.0 + costs.reverse_factor * (direction < 0))
            c += costs.steer_w * abs(delta) / norm * motion.step_m
            if prev_dir != 0:
                c += costs.steer_change_w * abs(delta - prev_steer) / norm
                c += costs.switch_m * (direction != prev_dir)
            costs_out.append(c)
    path = np.stack(paths)
    return path[:, -1], path, np.asarray(costs_out), np.asarray(valid)
