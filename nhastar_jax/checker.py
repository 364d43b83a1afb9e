"""Independent path checker: exact polygon geometry and kinematics, no planner grids or discs."""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from nhastar_jax import geometry
from nhastar_jax.motion import Vehicle
from nhastar_jax.world import Scenario


@dataclasses.dataclass
class CheckReport:
    ok: bool
    problems: list

    def __bool__(self) -> bool:
        return self.ok


def _densify(path: np.ndarray, max_step_m: float) -> np.ndarray:
    """Insert poses between neighbours further apart than max_step_m (linear in x, y, heading)."""
    out = [path[:1, :3]]
    for a, b in zip(path[:-1], path[1:]):
        d = math.hypot(b[0] - a[0], b[1] - a[1])
        n = max(1, math.ceil(d / max_step_m))
        t = (np.arange(1, n + 1) / n)[:, None]
        dth = geometry.wrap_angle(b[2] - a[2])
        seg = np.concatenate([a[None, :2] + t * (b[None, :2] - a[None, :2]),
                              a[2] + t * dth], axis=-1)
        out.append(seg)
    return np.concatenate(out)


def check_path(scenario: Scenario, path: np.ndarray, vehicle: Vehicle | None = None,
               pos_tol_m: float = 0.1, yaw_tol_rad: float = math.radians(2.0),
               max_spacing_m: float = 0.25, curvature_slack: float = 1.02,
               sweep_step_m: float = 0.02) -> CheckReport:
    """Verify a path (N, 4) of x, y, heading, direction against the scenario's polygons.

    Checks: finite values; start and goal matched; spacing <= max_spacing_m; every pose and
    the motion between poses (densified to `sweep_step_m`) keeps the exact body rectangle
    inside the map and off every obstacle polygon; curvature |dtheta/ds| within the vehicle's
    limit; each step moves along the heading in the sense the direction flag says.
    """
    v = vehicle or scenario.vehicle_or_default
    problems = []
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 4 or len(path) < 2:
        return CheckReport(False, [f"path must be (N >= 2, 4), got {path.shape}"])
    if not np.all(np.isfinite(path)):
        return CheckReport(False, ["path has non-finite values"])
    for name, pose, row in (("start", scenario.start, path[0]), ("goal", scenario.goal, path[-1])):
        dp = math.hypot(row[0] - pose[0], row[1] - pose[1])
        dth = abs(float(geometry.wrap_angle(row[2] - pose[2])))
        if dp > pos_tol_m or dth > yaw_tol_rad:
            problems.append(f"{name} mismatch: {dp:.3f} m, {math.degrees(dth):.2f} deg")
    if not np.all(np.isin(path[:, 3], (-1.0, 1.0))):
        problems.append("direction flags must be +1 or -1")

    step = np.diff(path[:, :2], axis=0)
    ds = np.hypot(step[:, 0], step[:, 1])
    if ds.max() > max_spacing_m + 1e-9:
        problems.append(f"pose spacing {ds.max():.3f} m exceeds {max_spacing_m} m")
    dth = geometry.wrap_angle(np.diff(path[:, 2]))
    moving = ds > 1e-6
    kmax = math.tan(v.max_steer_rad) / v.wheelbase_m
    # Chord length of an arc slightly underestimates arc length; the slack covers that.
    curv = np.abs(dth[moving]) / ds[moving]
    if curv.size and curv.max() > kmax * curvature_slack:
        problems.append(f"curvature {curv.max():.4f} 1/m exceeds limit {kmax:.4f} 1/m")
    if np.any(~moving & (np.abs(dth) > 1e-6)):
        problems.append("heading changes without motion (turning on the spot)")
    # The chord of an arc points along the mean heading; its sign along it must match the flag.
    mid = path[:-1, 2] + 0.5 * dth
    along = step[:, 0] * np.cos(mid) + step[:, 1] * np.sin(mid)
    lateral = -step[:, 0] * np.sin(mid) + step[:, 1] * np.cos(mid)
    flag = path[1:, 3]
    bad_dir = moving & (np.sign(along) != flag)
    if np.any(bad_dir):
        problems.append(f"{int(bad_dir.sum())} steps move against their direction flag")
    bad_lat = moving & (np.abs(lateral) > 1e-3 + 1e-2 * ds)
    if np.any(bad_lat):
        problems.append(f"{int(bad_lat.sum())} steps slide sideways (non-holonomic violation)")

    dense = _densify(path, sweep_step_m)
    rects = geometry.footprint_corners(dense, v.length_m, v.width_m, v.rear_overhang_m)
    ox, oy = scenario.origin
    outside = ((rects[..., 0] < ox) | (rects[..., 0] > ox + scenario.width_m) |
               (rects[..., 1] < oy) | (rects[..., 1] > oy + scenario.height_m)).any(axis=1)
    if outside.any():
        problems.append(f"{int(outside.sum())} poses leave the map")
    hits = [(f"obstacle {i}", geometry.rectangles_hit_polygon(rects, poly))
            for i, poly in enumerate(scenario.obstacles)]
    hits += [(f"polyline {i}", geometry.rectangles_hit_polyline(rects, line))
             for i, line in enumerate(scenario.polylines)]
    for name, hit in hits:
        if hit.any():
            j = int(np.argmax(hit))
            problems.append(f"collision with {name} at pose ({dense[j, 0]:.2f}, "
                            f"{dense[j, 1]:.2f}, {math.degrees(dense[j, 2]):.1f} deg)")
    return CheckReport(not problems, problems)
