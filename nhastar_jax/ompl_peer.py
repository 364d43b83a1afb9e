"""OMPL (the Open Motion Planning Library, `pip install ompl`) on our scenarios: the peer a Python
user would pick instead of this planner.

`plan(scenario, planner, time_s)` plans with OMPL's Reeds–Shepp state space at the car's minimum
turning radius, bounded by the map, with an exact footprint validity check (the body rectangle
against every obstacle polygon, polyline and point: `FootprintCheck`, the verdicts of
`world.footprint_clear` in ~1/50 of its time) at every state and every 0.05 m of every motion
OMPL checks. "rrtconnect" returns OMPL's first solution;
"bitstar" (BIT*, asymptotically optimal for path length) improves it until the time is up. The
path is then sampled every 0.05 m along its Reeds–Shepp pieces, labelled forward or reverse by
the motion against the heading, and goes through our independent checker like ours.
"""
from __future__ import annotations

import math
import time

import numpy as np

from nhastar_jax import checker, geometry, reeds_shepp, world

PLANNERS = ("rrtconnect", "bitstar")
#: the spacing of checked states along a motion and of the returned path's samples [m]
SPACING_M = 0.05


def available() -> bool:
    try:
        import ompl  # noqa: F401
    except ImportError:
        return False
    return True


def plan(sc: world.Scenario, planner: str = "rrtconnect", time_s: float = 10.0, seed: int = 0) -> dict:
    """One OMPL plan of `sc` -> {success, time_s (OMPL's solve), path (N, 4), length_m,
    gear_switches, valid (our checker)}."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou
    if planner not in PLANNERS:
        raise ValueError(f"planner must be one of {', '.join(PLANNERS)}, got {planner!r}")
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(int(seed) + 1)
    v = sc.vehicle_or_default
    space = ob.ReedsSheppStateSpace(float(v.min_turn_radius_m))
    b = ob.RealVectorBounds(2)
    ox, oy = sc.origin
    b.setLow(0, ox)
    b.setHigh(0, ox + sc.width_m)
    b.setLow(1, oy)
    b.setHigh(1, oy + sc.height_m)
    space.setBounds(b)
    ss = og.SimpleSetup(space)
    check = FootprintCheck(sc)
    ss.setStateValidityChecker(lambda s: check(s.getX(), s.getY(), s.getYaw()))
    ss.getSpaceInformation().setStateValidityCheckingResolution(SPACING_M / space.getMaximumExtent())
    start, goal = space.allocState(), space.allocState()
    for st, pose in ((start, sc.start), (goal, sc.goal)):
        st.setX(float(pose[0]))
        st.setY(float(pose[1]))
        st.setYaw(float((pose[2] + math.pi) % (2 * math.pi) - math.pi))     # OMPL's SO(2) is [-pi, pi)
    ss.setStartAndGoalStates(start, goal)
    si = ss.getSpaceInformation()
    if planner == "bitstar":
        ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
        ss.setPlanner(og.BITstar(si))
    else:
        ss.setPlanner(og.RRTConnect(si))
    t0 = time.perf_counter()
    status = ss.solve(float(time_s))
    elapsed = time.perf_counter() - t0
    out = {"planner": planner, "success": False, "time_s": elapsed, "path": np.zeros((0, 4)), "length_m": math.nan,
           "gear_switches": 0, "valid": False}
    if not ss.haveExactSolutionPath() or "Exact" not in str(status):
        return out
    p = ss.getSolutionPath()
    waypoints = np.array([[p.getState(i).getX(), p.getState(i).getY(), p.getState(i).getYaw()]
                          for i in range(p.getStateCount())])
    path = sampled(waypoints, float(v.min_turn_radius_m), check)
    length = float(np.sum(np.hypot(*np.diff(path[:, :2], axis=0).T)))
    path[0, :3], path[-1, :3] = sc.start, sc.goal
    rep = checker.check_path(sc, path)
    out.update(success=True, path=path, length_m=length, gear_switches=geometry.gear_switches(path), valid=rep.ok,
               problems=rep.problems[:3])
    return out


class FootprintCheck:
    """Exact validity of one pose, vectorised over the scenario's obstacles (built once): the
    body rectangle inside the map, no obstacle vertex inside it, none of its corners inside a
    polygon, and no edge of it crossing an obstacle edge. The verdicts are
    `world.footprint_clear`'s (tests/test_ompl.py)."""

    def __init__(self, sc: world.Scenario):
        self.sc, v = sc, sc.vehicle_or_default
        self.length, self.width, self.rear = v.length_m, v.width_m, v.rear_overhang_m
        polys = [np.asarray(p, np.float64) for p in sc.obstacles]
        lines = [np.asarray(p, np.float64) for p in sc.polylines]
        closed = [np.stack([p, np.roll(p, -1, 0)], 1) for p in polys]              # (n, 2, 2) each
        opened = [np.stack([p[:-1], p[1:]], 1) for p in lines if len(p) > 1]
        e = closed + opened
        self.edges = np.concatenate(e) if e else np.zeros((0, 2, 2))
        self.verts = np.concatenate(polys + lines) if polys or lines else np.zeros((0, 2))
        self.poly_edges = np.concatenate(closed) if closed else np.zeros((0, 2, 2))
        self.starts = np.cumsum([0] + [len(p) for p in polys[:-1]]) if polys else np.zeros(0, int)

    def __call__(self, x: float, y: float, theta: float) -> bool:
        sc, c, s = self.sc, math.cos(theta), math.sin(theta)
        lx = np.array([-self.rear, self.length - self.rear, self.length - self.rear, -self.rear])
        ly = np.array([-0.5, -0.5, 0.5, 0.5]) * self.width
        corners = np.stack([x + c * lx - s * ly, y + s * lx + c * ly], -1)             # (4, 2)
        ox, oy = sc.origin
        if (corners[:, 0].min() < ox or corners[:, 0].max() > ox + sc.width_m or
                corners[:, 1].min() < oy or corners[:, 1].max() > oy + sc.height_m):
            return False
        if len(self.verts):
            d = self.verts - (x, y)
            u, w = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
            if np.any((u >= lx[0]) & (u <= lx[1]) & (np.abs(w) <= 0.5 * self.width)):
                return False
        if len(self.poly_edges):            # a corner inside a polygon (even-odd crossings)
            a, b = self.poly_edges[:, 0], self.poly_edges[:, 1]
            px, py = corners[:, None, 0], corners[:, None, 1]
            up = (a[:, 1] > py) != (b[:, 1] > py)
            t = (py - a[:, 1]) / np.where(b[:, 1] != a[:, 1], b[:, 1] - a[:, 1], 1.0)
            cross = up & (px < a[:, 0] + t * (b[:, 0] - a[:, 0]))
            if np.any(np.add.reduceat(cross.astype(np.int64), self.starts, axis=1) % 2):
                return False
        if len(self.edges):                 # an edge of the body crossing an obstacle edge
            p, r = corners, np.roll(corners, -1, 0) - corners                               # (4, 2)
            q, e = self.edges[:, 0], self.edges[:, 1] - self.edges[:, 0]                    # (E, 2)
            den = r[:, None, 0] * e[None, :, 1] - r[:, None, 1] * e[None, :, 0]             # (4, E)
            qp = q[None] - p[:, None]
            with np.errstate(divide="ignore", invalid="ignore"):
                tt = (qp[..., 0] * e[None, :, 1] - qp[..., 1] * e[None, :, 0]) / den
                uu = (qp[..., 0] * r[:, None, 1] - qp[..., 1] * r[:, None, 0]) / den
            if np.any((den != 0) & (tt >= 0) & (tt <= 1) & (uu >= 0) & (uu <= 1)):
                return False
        return True


def sampled(waypoints: np.ndarray, turn_radius_m: float, check=None) -> np.ndarray:
    """OMPL's waypoints (M, 3) joined by the shortest Reeds–Shepp word between each pair (the
    curve OMPL's space connects them by; of words of equal length, the first that `check`
    passes at every sample), sampled every SPACING_M with cusps exact -> (N, 4) rows of x, y,
    heading and the direction of the motion that reached each."""
    rows = [np.r_[waypoints[0], 1.0][None]]
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        words = reeds_shepp.shortest_paths(a, b, turn_radius_m, 6)
        if not words:
            continue
        best = float(np.abs(words[0][0]).sum())
        pick = None
        for seg, kinds in words:
            if float(np.abs(seg).sum()) > best + 1e-6:
                break
            poses, dirs, _ = reeds_shepp.sample_path(a, seg, kinds, turn_radius_m, SPACING_M)
            if check is None or all(check(*q) for q in poses):
                pick = poses, dirs
                break
        poses, dirs = pick if pick is not None else reeds_shepp.sample_path(a, *words[0], turn_radius_m, SPACING_M)[:2]
        if len(poses):
            poses[-1] = b
            rows.append(np.concatenate([poses, dirs[:, None]], axis=1))
    path = np.concatenate(rows)
    path[0, 3] = path[1, 3] if len(path) > 1 else 1.0
    path[:, 2] = geometry.wrap_angle(path[:, 2])
    return path


def drive_cost(length_m: float, gear_switches: int, switch_m: float) -> float:
    """A path's length plus `switch_m` per gear switch: the planner's cost terms that any
    path can be scored by (OMPL's paths carry no steering, so its steering terms are left out)."""
    return length_m + switch_m * gear_switches


def compare(groups: dict, ours: dict, first_s: float = 20.0, optimal_s: float = 10.0, seed: int = 0,
            progress: bool = True, switch_m: float = 3.0) -> dict:
    """OMPL beside our planner on the benchmark's groups (`benchmarking.benchmark_groups`):
    per case RRTConnect (its first solution, within `first_s`) and BIT* after `optimal_s`, with
    our run of the same case (`ours`: `benchmarking.run_benchmark`'s result), every path through
    our checker; paths are compared by length and by `drive_cost` (`switch_m` per gear switch).
    Returns the rows and the medians."""
    from tqdm.auto import tqdm
    rows = []
    cases = [(g, sc, r) for g, v in groups.items() for (sc, _), r in zip(v, ours[g]["rows"])]
    for g, sc, r in tqdm(cases, desc="OMPL", disable=not progress):
        rc = plan(sc, "rrtconnect", first_s, seed)
        bit = plan(sc, "bitstar", optimal_s, seed)
        rows.append({"group": g, "case": sc.name, "ours_success": r["success"], "ours_valid": r["valid"],
                     "ours_time_s": r["time_s"], "ours_length_m": r["length_m"],
                     "ours_gear_switches": r["gear_switches"],
                     "rrtconnect_success": rc["success"], "rrtconnect_valid": rc["valid"],
                     "rrtconnect_time_s": rc["time_s"], "rrtconnect_length_m": rc["length_m"],
                     "rrtconnect_gear_switches": rc["gear_switches"], "bitstar_success": bit["success"],
                     "bitstar_valid": bit["valid"], "bitstar_length_m": bit["length_m"],
                     "bitstar_gear_switches": bit["gear_switches"],
                     "time_ratio_vs_rrtconnect": r["time_s"] / rc["time_s"] if rc["success"] and r["success"] else math.nan,
                     "length_ratio_vs_bitstar": r["length_m"] / bit["length_m"] if bit["success"] and r["success"]
                     else math.nan,
                     "cost_ratio_vs_bitstar": drive_cost(r["length_m"], r["gear_switches"], switch_m)
                     / drive_cost(bit["length_m"], bit["gear_switches"], switch_m) if bit["success"] and r["success"]
                     else math.nan})
    med = lambda k: float(np.nanmedian([x[k] for x in rows])) if rows else math.nan   # noqa: E731
    return {"rows": rows, "first_s": first_s, "optimal_s": optimal_s,
            "success": {k: sum(x[f"{k}_success"] and x[f"{k}_valid"] for x in rows) for k in ("ours", "rrtconnect", "bitstar")},
            "cases": len(rows), "median_time_ratio_vs_rrtconnect": med("time_ratio_vs_rrtconnect"),
            "median_length_ratio_vs_bitstar": med("length_ratio_vs_bitstar"),
            "median_cost_ratio_vs_bitstar": med("cost_ratio_vs_bitstar"), "switch_m": switch_m}
