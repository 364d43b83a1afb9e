"""The PythonRobotics side-by-side adapter, against fake checkouts (its code does not ship).

The fakes implement just what the adapter touches: `car`'s constants and `move`, and
`hybrid_a_star`'s resolutions and `hybrid_a_star_planning`. They report the constants they
saw, so the tests check that the scenario's car really reached the planner.
"""
import json
import math
import textwrap

import numpy as np
import pytest

from nhastar_jax import checker, pythonrobotics, world
from nhastar_jax.motion import Vehicle

CAR = """
WB = 3.0
W = 2.0
LF = 3.3
LB = 1.0
MAX_STEER = 0.6
BUBBLE_R = 9.0


def move(x, y, yaw, distance, steer, L=WB):
    return x, y, yaw
"""

PLANNER = """
import json
import math
import pathlib
import time
import car
from car import move, MAX_STEER, WB, BUBBLE_R

XY_GRID_RESOLUTION = 2.0
YAW_GRID_RESOLUTION = math.radians(15.0)
show_animation = True


class Path:
    def __init__(self, x, y, yaw, d, cost):
        self.x_list, self.y_list, self.yaw_list, self.direction_list, self.cost = x, y, yaw, d, cost


def hybrid_a_star_planning(start, goal, ox, oy, xy_resolution, yaw_resolution):
    print("path found")                    # the example prints; the adapter must keep it quiet
    MODE
    n = 101
    xs = [start[0] + (goal[0] - start[0]) * i / (n - 1) for i in range(n)]
    ys = [start[1]] * n
    yaws = [start[2]] * n
    # what the planner saw: its own names and car's, and move's default wheelbase
    seen = (WB, car.W, car.LF, car.LB, MAX_STEER, BUBBLE_R, move.__defaults__[0], len(ox), show_animation)
    (pathlib.Path(__file__).parent / "seen.json").write_text(json.dumps(seen))
    return Path(xs, ys, yaws, [True], 1.0)
"""


def fake_checkout(tmp_path, mode="pass"):
    d = tmp_path / "PathPlanning" / "HybridAStar"
    d.mkdir(parents=True)
    (d / "car.py").write_text(textwrap.dedent(CAR))
    (d / "hybrid_a_star.py").write_text(PLANNER.replace("MODE", mode))
    return str(tmp_path)


def open_lot():
    return world.Scenario(width_m=20.0, height_m=10.0, obstacles=(np.array([[8.0, 7.0], [12.0, 7.0], [12.0, 9.0], [8.0, 9.0]]),),
                          start=np.array([3.0, 3.0, 0.0]), goal=np.array([13.0, 3.0, 0.0]), name="open")


def test_obstacle_points_cover_every_edge_and_the_border():
    sc = open_lot()
    ox, oy = pythonrobotics.obstacle_points(sc, spacing_m=0.1)
    pts = np.column_stack([ox, oy])
    square = sc.obstacles[0]
    border = np.array([[0, 0], [20, 0], [20, 10], [0, 10]], float)
    for poly in (square, border):
        for a, b in zip(poly, np.roll(poly, -1, axis=0)):
            fine = a + np.linspace(0, 1, 400)[:, None] * (b - a)
            gap = np.min(np.hypot(fine[:, None, 0] - pts[None, :, 0], fine[:, None, 1] - pts[None, :, 1]), axis=1)
            assert gap.max() <= 0.05 + 1e-9          # half the spacing: no hole in an edge
        for v in poly:
            assert np.min(np.hypot(*(pts - v).T)) < 1e-9  # corners are points themselves
    # a polyline (a sensed boundary) is sampled too
    sc2 = world.Scenario(width_m=20.0, height_m=10.0, obstacles=(), start=sc.start, goal=sc.goal,
                         polylines=(np.array([[5.0, 5.0], [6.0, 5.0]]),))
    ox2, oy2 = pythonrobotics.obstacle_points(sc2, spacing_m=0.1)
    on = [(x, y) for x, y in zip(ox2, oy2) if abs(y - 5.0) < 1e-9 and 5.0 - 1e-9 <= x <= 6.0 + 1e-9]
    assert len(on) == 11


def test_car_params_use_the_rear_axle_reference():
    v = Vehicle(wheelbase_m=2.8, length_m=4.689, width_m=1.942, rear_overhang_m=0.929, max_steer_rad=0.75)
    c = pythonrobotics.car_params(v)
    assert c["LB"] == pytest.approx(0.929) and c["LF"] + c["LB"] == pytest.approx(4.689)
    assert (c["WB"], c["W"], c["MAX_STEER"]) == (2.8, 1.942, 0.75)


def test_directions_follow_the_checker_convention():
    # 2 m forward, then 2 m back along the same line: a valid path once flagged per pose
    x = np.concatenate([np.arange(0.0, 2.01, 0.1), np.arange(1.9, -0.01, -0.1)])
    xyt = np.column_stack([3.0 + x, np.full_like(x, 3.0), np.zeros_like(x)])
    p = pythonrobotics.with_directions(xyt)
    assert p[1, 3] == 1.0 and p[21, 3] == -1.0 and p[0, 3] == p[1, 3]
    sc = world.Scenario(width_m=20.0, height_m=10.0, obstacles=(), start=xyt[0], goal=xyt[-1])
    assert checker.check_path(sc, p).ok


def test_run_sets_the_car_and_returns_a_checkable_path(tmp_path):
    v = Vehicle(wheelbase_m=2.8, length_m=4.689, width_m=1.942, rear_overhang_m=0.929, max_steer_rad=0.75)
    sc = open_lot()
    r = pythonrobotics.run(fake_checkout(tmp_path), sc, v, timeout_s=30)
    assert r["success"] and not r["timed_out"] and r["time_s"] >= 0 and r["reason"] == "", r
    seen = json.loads((tmp_path / "PathPlanning" / "HybridAStar" / "seen.json").read_text())
    wb, w, lf, lb, steer, bubble, move_wb, n_points, anim = seen
    assert (wb, w, steer, move_wb) == (2.8, 1.942, 0.75, 2.8) and not anim
    assert lf == pytest.approx(4.689 - 0.929) and lb == pytest.approx(0.929)
    assert bubble == pytest.approx(math.hypot(4.689 / 2, 1.942 / 2))
    assert n_points == len(pythonrobotics.obstacle_points(sc)[0])
    assert r["path"].shape == (101, 4) and np.all(r["path"][:, 3] == 1.0)
    assert checker.check_path(sc, r["path"], v).ok


def test_run_stops_a_plan_at_its_timeout_and_reports_errors(tmp_path):
    sc, v = open_lot(), Vehicle()
    slow = pythonrobotics.run(fake_checkout(tmp_path / "a", "time.sleep(60)"), sc, v, timeout_s=1.0)
    assert slow["timed_out"] and not slow["success"] and slow["time_s"] == 1.0 and "stopped at 1 s" in slow["reason"]
    bad = pythonrobotics.run(fake_checkout(tmp_path / "b", "raise RuntimeError('boom')"), sc, v, timeout_s=30)
    assert not bad["success"] and not bad["timed_out"] and "RuntimeError: boom" in bad["reason"]
    with pytest.raises(pythonrobotics.CheckoutError, match="not a PythonRobotics checkout"):
        pythonrobotics.run(str(tmp_path), sc, v)


def test_path_measures():
    p = pythonrobotics.with_directions(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 0, 0]], float))
    assert pythonrobotics.path_length(p) == pytest.approx(3.0) and pythonrobotics.gear_switches(p) == 1
    assert math.isnan(pythonrobotics.path_length(None)) and math.isnan(pythonrobotics.gear_switches(None))
