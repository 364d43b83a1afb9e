"""The independent checker catches what it must and agrees with shapely."""
import math

import numpy as np
import shapely.geometry as sg

from nhastar_jax import checker, geometry, motion, world


def straight_path(sc, x0, x1, y, th=0.0, d=1.0):
    xs = np.linspace(x0, x1, int(abs(x1 - x0) / 0.1) + 1)
    return np.c_[xs, np.full_like(xs, y), np.full_like(xs, th), np.full_like(xs, d)]


def scenario_with(start, goal, obstacles=()):
    return world.Scenario(width_m=30, height_m=15, obstacles=tuple(obstacles),
                          start=np.array(start, float), goal=np.array(goal, float))


def test_accepts_clean_path_and_flags_each_problem():
    sc = scenario_with([3, 7, 0], [20, 7, 0])
    good = straight_path(sc, 3, 20, 7)
    assert checker.check_path(sc, good).ok
    box = np.array([[10, 6.5], [11, 6.5], [11, 7.5], [10, 7.5]])
    hit = checker.check_path(scenario_with([3, 7, 0], [20, 7, 0], [box]), good)
    assert not hit.ok and any("collision with obstacle 0" in p for p in hit.problems)
    wrong_dir = good.copy()
    wrong_dir[:, 3] = -1
    assert any("against their direction" in p for p in checker.check_path(sc, wrong_dir).problems)
    sideways = np.c_[np.full(50, 5.0), np.linspace(5, 10, 50), np.zeros(50), np.ones(50)]
    rep = checker.check_path(scenario_with([5, 5, 0], [5, 10, 0]), sideways)
    assert any("sideways" in p for p in rep.problems)
    sparse = good[::5]
    assert any("spacing" in p for p in checker.check_path(sc, sparse).problems)
    short = good[:-20]
    assert any("goal mismatch" in p for p in checker.check_path(sc, short).problems)


def test_flags_too_tight_curvature():
    v = motion.Vehicle()
    r = 0.8 * v.min_turn_radius_m
    ang = np.linspace(0, 1.2, 60)
    path = np.c_[10 + r * np.sin(ang), 5 + r * (1 - np.cos(ang)), ang, np.ones_like(ang)]
    sc = scenario_with(path[0, :3], path[-1, :3])
    rep = checker.check_path(sc, path)
    assert any("curvature" in p for p in rep.problems)
    r = 1.05 * v.min_turn_radius_m
    path = np.c_[10 + r * np.sin(ang), 5 + r * (1 - np.cos(ang)), ang, np.ones_like(ang)]
    assert checker.check_path(scenario_with(path[0, :3], path[-1, :3]), path).ok


def test_catches_corner_cutting_between_poses():
    # Poses 0.25 m apart straddle a thin post that only the swept motion touches.
    post = np.array([[12.0, 7.96], [12.02, 7.96], [12.02, 7.98], [12.0, 7.98]])
    sc = scenario_with([3, 7, 0], [20, 7, 0], [post])
    xs = np.arange(3, 20.001, 0.25)
    path = np.c_[xs, np.full_like(xs, 7.0), np.zeros_like(xs), np.ones_like(xs)]
    # body spans y in [6.05, 7.95]; post at y >= 7.96 is clear, so this is valid
    assert checker.check_path(sc, path).ok
    post_in = post - [0, 0.05]
    rep = checker.check_path(scenario_with([3, 7, 0], [20, 7, 0], [post_in]), path)
    assert not rep.ok


def test_rectangle_polygon_test_agrees_with_shapely():
    rng = np.random.default_rng(0)
    for _ in range(300):
        pose = np.array([rng.uniform(0, 10), rng.uniform(0, 10), rng.uniform(-math.pi, math.pi)])
        rect = geometry.footprint_corners(pose[None], 4.6, 1.9, 0.9)
        k = rng.integers(3, 8)
        ang = np.sort(rng.uniform(0, 2 * np.pi, k))
        rad = rng.uniform(0.3, 2.5, k)
        c = rng.uniform(0, 10, 2)
        poly = np.c_[c[0] + rad * np.cos(ang), c[1] + rad * np.sin(ang)]   # star-shaped, maybe concave
        ours = bool(geometry.rectangles_hit_polygon(rect, poly)[0])
        theirs = sg.Polygon(rect[0]).intersects(sg.Polygon(poly))
        assert ours == theirs


def test_distance_field_matches_shapely():
    poly = np.array([[3.0, 2.0], [6.0, 2.5], [5.0, 6.0], [4.0, 4.0], [2.5, 5.0]])
    d = geometry.distance_field((40, 50), (0.0, 0.0), 0.2, [poly], bounds_are_walls=False)
    shp = sg.Polygon(poly)
    rng = np.random.default_rng(1)
    for r, c in zip(rng.integers(0, 40, 200), rng.integers(0, 50, 200)):
        p = sg.Point((c + 0.5) * 0.2, (r + 0.5) * 0.2)
        assert abs(d[r, c] - (0.0 if shp.contains(p) else shp.exterior.distance(p))) < 1e-5
