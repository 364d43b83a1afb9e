"""Map building by row intervals (`raster`) against the exact distance field it replaces
(`geometry.distance_field`, the NumPy reference), and sensor-sized maps end to end."""
import math
import os

import chex
import numpy as np
import pytest

from nhastar_jax import checker, collision, config, geometry, heuristics, problem, raster, search, tpcap, world

SHAPE, ORIGIN, RES = (60, 80), (-1.3, 2.2), 0.1


def _scene(seed):
    """Rotated rectangles and a concave polygon (two overlapping), polylines with horizontal,
    vertical and slanted segments, and points, some on pixel-centre lines."""
    rng = np.random.default_rng(seed)
    ox, oy = ORIGIN
    polys = [world.rectangle(ox + rng.uniform(1, 7), oy + rng.uniform(1, 5), rng.uniform(0.3, 2.5),
                             rng.uniform(0.3, 1.5), rng.uniform(-3, 3)) for _ in range(3)]
    polys.append(np.array([[ox + 5, oy + 1], [ox + 7.5, oy + 1], [ox + 7.5, oy + 4], [ox + 6.5, oy + 2],
                           [ox + 5, oy + 3.5]]))
    polys.append(polys[0] + 0.3)
    lines = [np.c_[ox + rng.uniform(0, 8, 4), oy + rng.uniform(0, 6, 4)] for _ in range(3)]
    lines += [np.array([[ox + 1.0, oy + 2.05], [ox + 4.0, oy + 2.05]]),       # horizontal, on a row
              np.array([[ox + 2.05, oy + 0.5], [ox + 2.05, oy + 5.0]])]       # vertical, on a column
    pts = np.c_[ox + rng.uniform(0, 8, 30), oy + rng.uniform(0, 6, 30)]
    pts[:5] = np.round(pts[:5] / RES) * RES + 0.5 * RES                         # on pixel centres
    lines += [np.stack([q, q]) for q in pts]
    return polys, lines


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("radius", [0.06, 0.37, 1.2])
def test_near_mask_is_the_distance_field_below_the_radius(seed, radius):
    polys, lines = _scene(seed)
    dist, inside = geometry.distance_field(SHAPE, ORIGIN, RES, polys, polylines=lines, with_inside=True)
    edges = raster.segments(polys, lines)
    near = raster.near_mask(SHAPE, ORIGIN, RES, edges, raster.inside(SHAPE, ORIGIN, RES, polys), radius)
    chex.assert_shape(near, SHAPE)
    d64 = geometry.distance_field(SHAPE, ORIGIN, RES, polys, polylines=lines).astype(np.float64)
    decided = np.abs(d64 - radius) > 1e-5                  # float32 ties of the reference aside
    np.testing.assert_array_equal(near[decided], (dist < radius)[decided])
    assert (~decided).sum() < 0.01 * near.size and near.any() and (radius > 1 or not near.all())


@pytest.mark.parametrize("closed", [False, True])
def test_near_counts_count_the_segments_within_the_radius(closed):
    polys, lines = _scene(3)
    a, b, _ = raster.segments(polys, lines)
    xs = ORIGIN[0] + (np.arange(SHAPE[1]) + 0.5) * RES
    ys = ORIGIN[1] + (np.arange(SHAPE[0]) + 0.5) * RES
    centres = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    d = geometry.segment_distances(centres, a, b)
    r = 0.83
    want = ((d <= r) if closed else (d < r)).sum(1).reshape(SHAPE)
    got = raster.near_counts(SHAPE, ORIGIN, RES, a, b, r, closed=closed)
    tie = (np.abs(d - r) < 1e-9).any(1).reshape(SHAPE)
    np.testing.assert_array_equal(got[~tie], want[~tie])
    assert want.max() >= 3


def test_inside_is_the_even_odd_rule_of_points_in_polygon():
    polys, _ = _scene(4)
    xs = ORIGIN[0] + (np.arange(SHAPE[1]) + 0.5) * RES
    ys = ORIGIN[1] + (np.arange(SHAPE[0]) + 0.5) * RES
    want = geometry.inside_polygons(np.stack(np.meshgrid(xs, ys), -1), polys)
    np.testing.assert_array_equal(raster.inside(SHAPE, ORIGIN, RES, polys), want)
    assert want.sum() > 50


def test_near_lists_hold_every_edge_in_reach_where_few():
    polys, lines = _scene(5)
    a, b, _ = raster.segments(polys, lines)
    shape, cell, r, n = (7, 9), 1.0, 1.4, 8
    lists, ok = raster.near_lists(shape, ORIGIN, cell, a, b, r, n)
    chex.assert_shape(lists, shape + (n,))
    xs = ORIGIN[0] + (np.arange(shape[1]) + 0.5) * cell
    ys = ORIGIN[1] + (np.arange(shape[0]) + 0.5) * cell
    d = geometry.segment_distances(np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2), a, b).reshape(shape + (-1,))
    within = d <= r
    np.testing.assert_array_equal(ok, within.sum(-1) <= n)
    assert ok.any() and not ok.all()
    for i, j in zip(*np.nonzero(ok)):
        assert set(np.flatnonzero(within[i, j])) == set(lists[i, j].tolist()) or not within[i, j].any()
        assert set(np.flatnonzero(within[i, j])) <= set(lists[i, j].tolist()) | {0}


def test_near_lists_decide_crowded_cells_as_the_distances_do():
    # a fused sensor map's table: most cells crowded (decided by the start-point bound), the
    # open aisle not; the lists and verdicts are those of every cell-edge distance
    sc = world.as_sensor_map(world.load_fixed_scenario(1), 600, 2400, seed=3)
    a, b, _ = raster.segments(sc.obstacles, sc.polylines)
    shape, cell, r, n = (15, 25), 1.0, 2.5, 32
    lists, ok = raster.near_lists(shape, sc.origin, cell, a, b, r, n)
    xs = sc.origin[0] + (np.arange(shape[1]) + 0.5) * cell
    ys = sc.origin[1] + (np.arange(shape[0]) + 0.5) * cell
    d = geometry.segment_distances(np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2), a, b).reshape(shape + (-1,))
    within = d <= r
    np.testing.assert_array_equal(ok, within.sum(-1) <= n)
    assert 0.2 < ok.mean() < 0.8
    for i, j in zip(*np.nonzero(ok)):
        if within[i, j].any():
            assert set(np.flatnonzero(within[i, j])) == set(lists[i, j].tolist())


def _reference_grids(sc, cfg):
    """What map building was before the row intervals: every grid from the distance field."""
    prims = problem.primitives(sc.vehicle_or_default, cfg.motion)
    dist, inside = geometry.distance_field(sc.shape_hw, sc.origin, sc.resolution_m, list(sc.obstacles),
                                           polylines=list(sc.polylines), with_inside=True)
    free = collision.free_mask(dist, sc.resolution_m, prims.disc_radius_m, cfg.motion.margin_m)
    occ = geometry.occupancy(sc.shape_hw, sc.origin, sc.resolution_m, list(sc.obstacles), list(sc.polylines),
                             inside=inside)
    cell, v = cfg.search.holo_cell_m, sc.vehicle_or_default
    coarse = geometry.distance_field((math.ceil(sc.height_m / cell), math.ceil(sc.width_m / cell)), sc.origin, cell,
                                     list(sc.obstacles), polylines=list(sc.polylines))
    return free, occ, heuristics.blocked_cells(coarse, cell, min(0.5 * v.width_m, v.rear_overhang_m))


CASE3 = os.path.join(config.REPO, "..", "shared", "tpcap", "Case3.csv")


@pytest.mark.parametrize("which", ["scenario-2", "sensor", "tpcap-3"])
def test_prepare_builds_the_grids_the_distance_field_gives(which):
    cfg = config.load(config.DEFAULT_CONFIG).planner
    if which == "scenario-2":
        sc = world.load_fixed_scenario(2)
    elif which == "sensor":
        sc = world.as_sensor_map(world.load_fixed_scenario(1), 300, 1200)
    else:
        if not os.path.exists(CASE3):
            pytest.skip("the TPCAP cases are not here (../shared/tpcap)")
        sc = tpcap.load_tpcap(CASE3)
        cfg = config.load(config.TPCAP_CONFIG).planner
    pr = problem.prepare(sc, cfg)
    free, occ, blocked = _reference_grids(pr.scenario, cfg)
    np.testing.assert_array_equal(np.asarray(pr.grid.free), free)
    np.testing.assert_array_equal(pr.occupancy, occ)
    np.testing.assert_array_equal(pr.holo_blocked, blocked)
    assert set(pr.map_times) >= {"collision_grid", "exact_edges", "holonomic_grid"}


def test_a_sensor_map_plans_what_its_polygons_plan():
    cfg = config.load(config.DEFAULT_CONFIG).planner
    lot = world.load_fixed_scenario(1)
    sensor = world.as_sensor_map(lot, 1000, 4000)
    assert not sensor.obstacles and len(sensor.polylines) >= 4900
    r_poly = search.plan(problem.prepare(lot, cfg), cfg)
    r_sens = search.plan(problem.prepare(sensor, cfg), cfg)
    assert r_sens.success and checker.check_path(sensor, r_sens.path).ok
    assert r_sens.cost == pytest.approx(r_poly.cost, rel=0.05)
