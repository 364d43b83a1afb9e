"""Side-by-side runs of PythonRobotics' Hybrid A* on our scenarios (issue 10's speed-up figure).

Nothing of PythonRobotics ships here: `run` imports `PathPlanning/HybridAStar/hybrid_a_star.py`
from a checkout the user names (`git clone https://github.com/AtsushiSakai/PythonRobotics`) and
calls its `hybrid_a_star_planning` as its own example does, with its own resolutions, motion
set and costs. Two things are adapted, because its planner takes nothing else:
* the car: its `car` module's dimensions (WB, W, LF, LB, MAX_STEER and the bubble derived from
  them) are set to the scenario's vehicle, where the planner and its defaults read them;
* the world: it takes obstacles as points, so every polygon edge, polyline and the map's border
  is sampled every `spacing_m` (0.1 m by default: below the car's smallest dimension by far, so
  its point-in-rectangle test cannot let the body pass through an edge by more than ~5 cm).

Each plan runs in a child process of its own (started with "spawn", so it never inherits
JAX's threads; it imports no JAX work), timed around the planner call only, and is stopped at
`timeout_s`. The child inherits the caller's CPU affinity: under `runtime.pin_search` it plans
on the search's core, like ours. Its path comes back as (N, 4) x, y, heading, direction for
the independent checker.
"""
from __future__ import annotations

import contextlib
import io
import math
import multiprocessing as mp
import os
import queue
import sys
import time

import numpy as np

PLANNER = os.path.join("PathPlanning", "HybridAStar", "hybrid_a_star.py")


class CheckoutError(ValueError):
    """The directory is not a PythonRobotics checkout with the Hybrid A* example."""


def check_checkout(root: str) -> str:
    """The checkout's absolute path, or CheckoutError naming what is missing."""
    path = os.path.join(root, PLANNER)
    if not os.path.isfile(path):
        raise CheckoutError(f"{root}: not a PythonRobotics checkout (no {PLANNER})")
    return os.path.abspath(root)


def car_params(vehicle) -> dict:
    """PythonRobotics' car constants for a vehicle: the rear axle is its reference too."""
    lf = vehicle.length_m - vehicle.rear_overhang_m
    lb = vehicle.rear_overhang_m
    return {"WB": float(vehicle.wheelbase_m), "W": float(vehicle.width_m), "LF": float(lf),
            "LB": float(lb), "MAX_STEER": float(vehicle.max_steer_rad)}


def _sample_segment(a: np.ndarray, b: np.ndarray, spacing_m: float) -> np.ndarray:
    n = max(1, int(math.ceil(np.hypot(*(b - a)) / spacing_m)))
    t = np.arange(n + 1)[:, None] / n
    return a + t * (b - a)


def obstacle_points(scenario, spacing_m: float = 0.1) -> tuple[list, list]:
    """(ox, oy): every obstacle polygon's edges, every polyline and the map's border, sampled
    so that consecutive points are at most `spacing_m` apart (each segment's ends included)."""
    x0, y0 = scenario.origin
    border = np.array([[x0, y0], [x0 + scenario.width_m, y0], [x0 + scenario.width_m, y0 + scenario.height_m],
                       [x0, y0 + scenario.height_m]], np.float64)
    chains = [np.vstack([p, p[:1]]) for p in (*scenario.obstacles, border)]
    chains += [np.asarray(p, np.float64) for p in scenario.polylines]
    pts = [np.asarray(c[:1], np.float64) for c in chains]
    for c in chains:
        for a, b in zip(c[:-1], c[1:]):
            pts.append(_sample_segment(np.asarray(a, np.float64), np.asarray(b, np.float64), spacing_m))
    allp = np.unique(np.round(np.concatenate(pts), 9), axis=0)
    return allp[:, 0].tolist(), allp[:, 1].tolist()


def with_directions(xyt: np.ndarray) -> np.ndarray:
    """(N, 4): poses (N, 3) with the direction of travel (+1 forward, -1 reverse) of the step
    that arrives at each pose, along the step's mean heading (the checker's convention; the
    first pose takes the 2026-12-14 one). PythonRobotics' `Path.direction_list` has one entry per
    expansion, not per pose, so it cannot serve."""
    d = np.diff(xyt[:, :2], axis=0)
    dth = np.remainder(np.diff(xyt[:, 2]) + np.pi, 2 * np.pi) - np.pi
    mid = xyt[:-1, 2] + 0.5 * dth
    sign = np.where(d[:, 0] * np.cos(mid) + d[:, 1] * np.sin(mid) < 0.0, -1.0, 1.0)
    sign = np.concatenate([sign[:1], sign]) if len(sign) else np.ones(len(xyt))
    return np.column_stack([xyt, sign])


def _child(root: str, car: dict, start, goal, ox, oy, out) -> None:
    """Plan once in this (child) process and put the result on `out`."""
    try:
        os.environ.setdefault("MPLBACKEND", "Agg")
        here = os.path.join(root, "PathPlanning", "HybridAStar")
        sys.path[:0] = [here, os.path.join(root, "PathPlanning")]
        import car as pr_car                       # noqa: PLC0415 (the checkout's modules)
        import hybrid_a_star as pr
        for k, v in car.items():
            setattr(pr_car, k, v)
        pr_car.BUBBLE_DIST = (car["LF"] - car["LB"]) / 2.0
        pr_car.BUBBLE_R = float(np.hypot((car["LF"] + car["LB"]) / 2.0, car["W"] / 2.0))
        pr_car.VRX = [car["LF"], car["LF"], -car["LB"], -car["LB"], car["LF"]]
        pr_car.VRY = [car["W"] / 2, -car["W"] / 2, -car["W"] / 2, car["W"] / 2, car["W"] / 2]
        pr_car.move.__defaults__ = (car["WB"],)    # move(..., L=WB) bound WB when defined
        for k in ("MAX_STEER", "WB", "BUBBLE_R"):  # names hybrid_a_star imported from car
            setattr(pr, k, getattr(pr_car, k))
        pr.show_animation = False
        out.put("ready")                            # the parent's clock for timeout_s starts here
        with contextlib.redirect_stdout(io.StringIO()):
            t = time.perf_counter()
            res = pr.hybrid_a_star_planning(list(start), list(goal), list(ox), list(oy),
                                            pr.XY_GRID_RESOLUTION, pr.YAW_GRID_RESOLUTION)
            dt = time.perf_counter() - t
        if isinstance(res, tuple) or not getattr(res, "x_list", None):
            out.put({"time_s": dt, "success": False, "reason": "no path (open list exhausted)"})
            return
        path = np.column_stack([res.x_list, res.y_list, res.yaw_list]).astype(np.float64)
        out.put({"time_s": dt, "success": True, "path": with_directions(path).tolist(), "cost": float(res.cost)})
    except Exception as e:                          # reported, not raised: a case, not the run
        out.put({"time_s": float("nan"), "success": False, "reason": f"{type(e).__name__}: {e}"})


_DIED = object()


def _get(q, p, deadline: float):
    """The child's next message; None at `deadline`, _DIED if the child ended without one."""
    while True:
        try:
            return q.get(timeout=max(0.0, min(0.2, deadline - time.monotonic())))
        except queue.Empty:
            if not p.is_alive():
                try:
                    return q.get(timeout=0.5)
                except queue.Empty:
                    return _DIED
            if time.monotonic() >= deadline:
                return None


def run(root: str, scenario, vehicle, timeout_s: float = 60.0, spacing_m: float = 0.1) -> dict:
    """One PythonRobotics plan of `scenario` for `vehicle` in a child process.

    Returns {"time_s", "success", "reason", "path" (N, 4) or None, "timed_out"}; a plan that
    is still running at `timeout_s` is killed and reported with time_s = timeout_s.
    """
    root = check_checkout(root)
    ox, oy = obstacle_points(scenario, spacing_m)
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(root, car_params(vehicle), np.asarray(scenario.start).tolist(),
                                         np.asarray(scenario.goal).tolist(), ox, oy, q), daemon=True)
    p.start()
    timed_out = False
    first = _get(q, p, time.monotonic() + 120.0)    # the child's imports, not timed
    r = first if not isinstance(first, str) else _get(q, p, time.monotonic() + timeout_s + 1.0)
    if r is None:
        r, timed_out = {"time_s": float(timeout_s), "success": False, "reason": f"stopped at {timeout_s:g} s"}, True
    elif r is _DIED:
        r = {"time_s": float("nan"), "success": False, "reason": f"the child process died (exit code {p.exitcode})"}
    p.join(timeout=1.0)
    if p.is_alive():
        p.kill()
        p.join()
    if not timed_out and r["success"] and r["time_s"] > timeout_s:
        r = {"time_s": float(timeout_s), "success": False, "reason": f"took {r['time_s']:.1f} s > {timeout_s:g} s"}
        timed_out = True
    r["path"] = np.asarray(r["path"], np.float64) if r.get("path") is not None else None
    r.setdefault("reason", "")
    r["timed_out"] = timed_out
    return r


def path_length(path) -> float:
    """Length [m] of an (N, >= 2) path (NaN for None)."""
    return math.nan if path is None else float(np.sum(np.hypot(*np.diff(path[:, :2], axis=0).T)))


def gear_switches(path) -> float:
    """Direction changes along an (N, 4) path (`search.gear_switches`; NaN for None)."""
    from nhastar_jax import search
    return math.nan if path is None else float(search.gear_switches(path))


def compare(root: str, groups: dict, results: dict, names=("fixed", "tpcap"), timeout_s: float = 60.0,
            progress: bool = True, spacing_m: float = 0.1) -> dict:
    """PythonRobotics on the cases of `groups[name]` beside our rows in `results[name]` (from
    `benchmarking.run_benchmark` in the same process): per case its time, success, validity under
    our checker and the speed-up (its time / ours). Summary: the median speed-up over the cases
    both planners solved, and over all cases with its stopped runs counted at `timeout_s` (a
    lower bound of those cases' speed-ups)."""
    from tqdm.auto import tqdm

    from nhastar_jax import checker
    root = check_checkout(root)
    cases = [(n, sc, row) for n in names for (sc, _), row in zip(groups.get(n, []), results.get(n, {}).get("rows", []))]
    rows = []
    for name, sc, ours in tqdm(cases, desc="PythonRobotics", disable=not progress):
        v = sc.vehicle_or_default
        r = run(root, sc, v, timeout_s, spacing_m)
        valid = bool(r["success"] and checker.check_path(sc, r["path"], v).ok)
        both = r["success"] and ours["success"]
        rows.append({"group": name, "case": ours["case"], "ours_time_s": ours["time_s"],
                     "ours_valid": ours["valid"], "pr_time_s": r["time_s"], "pr_success": r["success"],
                     "pr_valid": valid, "pr_reason": r["reason"], "ours_length_m": ours["length_m"],
                     "pr_length_m": path_length(r["path"]), "ours_gear_switches": ours["gear_switches"],
                     "pr_gear_switches": gear_switches(r["path"]),
                     "speedup": r["time_s"] / ours["time_s"] if (both or r["timed_out"]) and ours["success"]
                     else math.nan, "pr_timed_out": r["timed_out"], "both_solved": both})
    solved = [x for x in rows if x["both_solved"]]
    every = [x["speedup"] for x in rows if not math.isnan(x["speedup"])]
    return {"rows": rows, "timeout_s": timeout_s, "point_spacing_m": spacing_m,
            "cases": len(rows), "pr_solved": sum(x["pr_success"] for x in rows),
            "pr_valid": sum(x["pr_valid"] for x in rows),
            "median_speedup_solved": float(np.median([x["speedup"] for x in solved])) if solved else math.nan,
            "median_speedup_all_lower_bound": float(np.median(every)) if every else math.nan,
            "ratio_of_medians_solved": (float(np.median([x["pr_time_s"] for x in solved]))
                                        / float(np.median([x["ours_time_s"] for x in solved]))
                                        if solved else math.nan)}
