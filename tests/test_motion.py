"""Transition model, collision grid and the jitted expand: shapes, parity, kinematics, conservatism."""
import dataclasses
import math
import os

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely.geometry as sg

from nhastar_jax import config as config_lib
from nhastar_jax import geometry, motion, raster, reference, world
from nhastar_jax.schema import ConfigError

VEH = motion.Vehicle()
MOT = motion.MotionConfig()
PRIMS = motion.make_primitives(VEH, MOT)
A, K, D = 18, MOT.n_substeps, MOT.n_discs


def grid_for(polys, w=25.0, h=15.0, res=0.1):
    dist = geometry.distance_field((int(round(h / res)), int(round(w / res))), (0.0, 0.0), res, polys)
    return motion.make_grid(dist, (0.0, 0.0), res, PRIMS, MOT), dist


EMPTY_GRID, _ = grid_for([])
LOT = world.load_fixed_scenario(1)
LOT_GRID, _ = grid_for(list(LOT.obstacles))


def test_action_set_is_the_papers():
    steer_deg = np.degrees(np.asarray(PRIMS.steer))
    np.testing.assert_allclose(steer_deg[:9], np.arange(-40, 41, 10), atol=1e-4)
    np.testing.assert_allclose(steer_deg[9:], np.arange(-40, 41, 10), atol=1e-4)
    np.testing.assert_array_equal(np.asarray(PRIMS.direction), [1.0] * 9 + [-1.0] * 9)
    assert MOT.step_m / K <= 0.1 + 1e-9


def test_shapes_and_dtypes_single_and_batch():
    pose = jnp.array([12.0, 5.0, 0.3])
    out = motion.expand_jit(PRIMS, LOT_GRID, pose, 1.0, 0.0)
    chex.assert_shape(out.pose, (A, 3))
    chex.assert_shape(out.path, (A, K, 3))
    chex.assert_shape(out.cost, (A,))
    chex.assert_shape(out.valid, (A,))
    chex.assert_type([out.pose, out.path, out.cost], jnp.float32)
    assert out.valid.dtype == jnp.bool_



def test_batch_rows_equal_single_calls_for_distinct_nodes():
    rng = np.random.default_rng(5)
    poses = np.c_[rng.uniform(3, 22, 6), rng.uniform(3, 12, 6), rng.uniform(-3, 3, 6)].astype(np.float32)
    dirs = np.array([1, -1, 0, 1, -1, 1], np.float32)
    steers = rng.uniform(-0.6, 0.6, 6).astype(np.float32)
    b = motion.expand_batch(PRIMS, LOT_GRID, poses, dirs, steers, motion.Costs())
    chex.assert_shape([b.pose, b.path, b.cost, b.valid], [(6, A, 3), (6, A, K, 3), (6, A), (6, A)])
    assert len({tuple(np.asarray(b.pose[i, 0]).round(3)) for i in range(6)}) == 6      # rows differ
    assert len({tuple(np.asarray(b.cost[i]).round(4)) for i in range(6)}) > 1
    for i in range(6):
        one = motion.expand_jit(PRIMS, LOT_GRID, poses[i], dirs[i], steers[i])
        chex.assert_trees_all_close(jax.tree_util.tree_map(lambda x: x[i], b), one, atol=1e-6)


def test_bound_expander_equals_expand_single_and_batch():
    """motion.NodeExpander (tables bound, one packed input and output) gives `expand`'s
    successors, for one node and for a batch, mixed validity, previous directions and costs."""
    costs = motion.Costs(reverse_factor=2.0, switch_m=3.0, steer_w=0.3, steer_change_w=0.7)
    e = motion.NodeExpander(PRIMS, LOT_GRID, costs)
    rng = np.random.default_rng(9)
    poses = np.c_[rng.uniform(1, 24, 12), rng.uniform(1, 14, 12), rng.uniform(-3, 3, 12)].astype(np.float32)
    dirs = np.array([1, -1, 0] * 4, np.float32)
    steers = rng.uniform(-0.6, 0.6, 12).astype(np.float32)
    b = e.batch(poses, dirs, steers)
    chex.assert_shape([b.pose, b.path, b.cost, b.valid], [(12, A, 3), (12, A, K, 3), (12, A), (12, A)])
    assert b.valid.dtype == bool and 0 < b.valid.sum() < b.valid.size           # some of each
    for i in range(12):
        ref = motion.expand_jit(PRIMS, LOT_GRID, poses[i], dirs[i], steers[i], costs)
        got = e(poses[i], dirs[i], steers[i])
        for g in (got, jax.tree_util.tree_map(lambda x: x[i], b)):
            np.testing.assert_array_equal(g.valid, np.asarray(ref.valid))
            for f in ("pose", "path", "cost"):
                np.testing.assert_allclose(getattr(g, f), np.asarray(getattr(ref, f)), atol=1e-5)


def test_jit_equals_plain():
    pose = jnp.array([10.0, 6.0, -2.0])
    jitted = motion.expand_jit(PRIMS, LOT_GRID, pose, -1.0, 0.2)
    plain = motion.expand(PRIMS, LOT_GRID, pose, -1.0, 0.2)
    chex.assert_trees_all_close(jitted, plain, atol=1e-6)


def test_parity_with_numpy_reference():
    rng = np.random.default_rng(0)
    free = np.asarray(LOT_GRID.free)
    agree = 0
    for _ in range(40):
        pose = np.array([rng.uniform(2, 23), rng.uniform(2, 13), rng.uniform(-math.pi, math.pi)])
        prev_dir, prev_steer = float(rng.choice([-1, 0, 1])), float(rng.uniform(-0.7, 0.7))
        out = motion.expand_jit(PRIMS, LOT_GRID, jnp.asarray(pose, jnp.float32), prev_dir, prev_steer)
        p_ref, path_ref, c_ref, v_ref = reference.expand_np(pose, prev_dir, prev_steer, free, (0, 0), 0.1)
        np.testing.assert_allclose(np.asarray(out.path)[..., :2], path_ref[..., :2], atol=1e-5)
        dth = geometry.wrap_angle(np.asarray(out.path)[..., 2] - path_ref[..., 2])
        np.testing.assert_allclose(dth, 0.0, atol=1e-5)
        np.testing.assert_allclose(np.asarray(out.cost), c_ref, atol=1e-5)
        agree += int(np.array_equal(np.asarray(out.valid), v_ref))
    # float32 vs float64 may put a disc centre on the other side of a pixel edge; rarely.
    assert agree >= 38


def test_batched_reference_matches_batched_jax():
    rng = np.random.default_rng(9)
    poses = np.c_[rng.uniform(2, 23, 64), rng.uniform(2, 13, 64), rng.uniform(-math.pi, math.pi, 64)]
    dirs, steers = rng.choice([-1.0, 0.0, 1.0], 64), rng.uniform(-0.7, 0.7, 64)
    b = motion.expand_batch(PRIMS, LOT_GRID, jnp.asarray(poses, jnp.float32), jnp.asarray(dirs, jnp.float32),
                            jnp.asarray(steers, jnp.float32), motion.Costs())
    p_ref, path_ref, c_ref, v_ref = reference.expand_np(poses, dirs, steers, np.asarray(LOT_GRID.free), (0, 0), 0.1)
    chex.assert_shape([p_ref, path_ref, c_ref, v_ref], [(64, A, 3), (64, A, K, 3), (64, A), (64, A)])
    np.testing.assert_allclose(np.asarray(b.path)[..., :2], path_ref[..., :2], atol=2e-5)
    np.testing.assert_allclose(np.asarray(b.cost), c_ref, atol=1e-5)
    assert np.mean(np.asarray(b.valid) == v_ref) > 0.99


def test_successor_validity_against_exact_shapely_sweep():
    """The collision model of `expand`, checked without discs or grids: every sub-pose of an
    accepted action clears every polygon by the margin (exact footprints, shapely), the motion
    between sub-poses (sampled every centimetre) keeps the clearance `make_primitives` states,
    and every rejected action has a sub-pose within the cover's conservative band of an
    obstacle."""
    rng = np.random.default_rng(11)
    polys = [sg.Polygon(p) for p in LOT.obstacles]
    bounds = sg.box(0, 0, LOT.width_m, LOT.height_m).exterior
    discs = motion.disc_cover(VEH, MOT)
    band = max(discs.lateral_overhang_m, discs.end_overhang_m) + 0.1 * math.sqrt(2) + MOT.margin_m
    assert 0 <= PRIMS.between_clearance_m < MOT.margin_m
    s_dense = np.linspace(0.0, MOT.step_m, 251)[1:]
    seen = {True: 0, False: 0}
    closest = math.inf
    for _ in range(25):
        pose = np.array([rng.uniform(2, 23), rng.uniform(2.5, 12), rng.uniform(-math.pi, math.pi)])
        out = motion.expand_jit(PRIMS, LOT_GRID, jnp.asarray(pose, jnp.float32), 1.0, 0.0)
        for a in range(A):
            sub = np.asarray(out.path[a], np.float64)
            rects = [sg.Polygon(r) for r in geometry.footprint_corners(sub, VEH.length_m, VEH.width_m, VEH.rear_overhang_m)]
            clear = min(min(r.distance(p) for p in polys) for r in rects)
            inside = all(sg.box(0, 0, LOT.width_m, LOT.height_m).contains(r) for r in rects)
            if bool(out.valid[a]):
                assert inside and clear >= MOT.margin_m - 1e-6, (pose, a, clear)
                if clear < 0.3:        # near an obstacle: the sweep between sub-poses as well
                    local = motion.arc_poses(float(PRIMS.steer[a]), float(PRIMS.direction[a]), s_dense,
                                             VEH.wheelbase_m)
                    c, sn = math.cos(pose[2]), math.sin(pose[2])
                    dense = np.c_[pose[0] + c * local[:, 0] - sn * local[:, 1],
                                  pose[1] + sn * local[:, 0] + c * local[:, 1], pose[2] + local[:, 2]]
                    swept = min(min(sg.Polygon(r).distance(p) for p in polys) for r in
                                geometry.footprint_corners(dense, VEH.length_m, VEH.width_m, VEH.rear_overhang_m))
                    assert swept >= PRIMS.between_clearance_m - 1e-6, (pose, a, swept)
                    closest = min(closest, swept)
            else:
                wall = min(r.distance(bounds) for r in rects)
                assert not inside or min(clear, wall) < band, (pose, a, clear)
            seen[bool(out.valid[a])] += 1
    assert seen[True] > 50 and seen[False] > 50
    assert closest < 0.2          # the sweep check saw motions close to an obstacle


def test_checking_at_substeps_is_refused_when_the_body_could_touch_in_between():
    """The inequality behind checking only at sub-poses, on the shipped configs and a coarse one."""
    for name in ("default", "tpcap", "level_normal", "level_complex", "level_extreme"):
        exp = config_lib.load(os.path.join(config_lib.CONFIG_DIR, f"{name}.json"))
        assert 0 < motion.substep_clearance_m(exp.vehicle, exp.motion) < exp.motion.margin_m, name
    tpcap_car = motion.Vehicle(2.8, 4.689, 1.942, 0.929, 0.75)
    fine = motion.MotionConfig(disc_rows=4, disc_cols=12)
    assert motion.make_primitives(tpcap_car, fine).between_clearance_m > 0
    coarse = motion.MotionConfig(substep_m=0.5, disc_rows=4, disc_cols=12)
    with pytest.raises(ConfigError, match="'substep_m'.*lower substep_m or raise margin_m"):
        motion.make_primitives(tpcap_car, coarse)
    with pytest.raises(ConfigError, match=r"x\.json: field 'motion\.substep_m' 0\.5 m is too coarse"):
        config_lib.from_dict({"vehicle": tpcap_car.to_dict(), "motion": {"substep_m": 0.5, "disc_rows": 4,
                                                                          "disc_cols": 12}}, "x.json")
    # a larger margin makes the same spacing safe again
    assert motion.make_primitives(tpcap_car, dataclasses.replace(coarse, margin_m=0.3)).between_clearance_m > 0


def test_straight_action_moves_arc_length_along_heading():
    th = 0.7
    out = motion.expand_jit(PRIMS, EMPTY_GRID, jnp.array([10.0, 7.0, th]), 1.0, 0.0)
    fwd, rev = np.asarray(out.pose[4]), np.asarray(out.pose[13])
    np.testing.assert_allclose(fwd, [10 + 2.5 * math.cos(th), 7 + 2.5 * math.sin(th), th], atol=1e-5)
    np.testing.assert_allclose(rev, [10 - 2.5 * math.cos(th), 7 - 2.5 * math.sin(th), th], atol=1e-5)


@pytest.mark.parametrize("action", [0, 2, 6, 8, 9, 12, 17])
def test_constant_steer_traces_circle_of_radius_L_over_tan(action):
    delta = float(PRIMS.steer[action])
    if abs(delta) < 1e-6:
        pytest.skip("straight")
    r = VEH.wheelbase_m / math.tan(delta)
    x0, y0, th0 = 12.0, 7.0, 0.4
    cx, cy = x0 - r * math.sin(th0), y0 + r * math.cos(th0)
    path = np.asarray(motion.expand_jit(PRIMS, EMPTY_GRID, jnp.array([x0, y0, th0]), 1.0, 0.0).path[action])
    np.testing.assert_allclose(np.hypot(path[:, 0] - cx, path[:, 1] - cy), abs(r), atol=2e-5)
    turned = geometry.wrap_angle(path[-1, 2] - th0)
    np.testing.assert_allclose(turned, float(PRIMS.direction[action]) * 2.5 / r, atol=1e-5)


def test_reverse_undoes_forward():
    start = jnp.array([12.0, 7.0, 0.2])
    for a in range(9):
        mid = motion.expand_jit(PRIMS, EMPTY_GRID, start, 1.0, 0.0).pose[a]
        back = motion.expand_jit(PRIMS, EMPTY_GRID, mid, 1.0, 0.0).pose[a + 9]
        chex.assert_trees_all_close(back, start, atol=2e-5)


def test_costs_penalise_reverse_switch_and_steering():
    c = np.asarray(motion.expand_jit(PRIMS, EMPTY_GRID, jnp.array([12.0, 7.0, 0.0]), 1.0, 0.0).cost)
    assert c[4] == pytest.approx(2.5)          # straight forward, no change: pure length
    assert c[13] > c[4]                        # reverse costs more (and switches direction)
    assert c[0] > c[4] and c[8] > c[4]         # steering costs more
    c0 = np.asarray(motion.expand_jit(PRIMS, EMPTY_GRID, jnp.array([12.0, 7.0, 0.0]), 0.0, 0.0).cost)
    assert c0[13] < c[13]                      # no switch penalty at the start node


def _body_rect(pose):
    return geometry.footprint_corners(np.asarray(pose)[None], VEH.length_m, VEH.width_m,
                                      VEH.rear_overhang_m)[0]


@pytest.mark.parametrize("where", ["rear-right", "front-right", "front-left", "rear-left",
                                   "right", "left", "front", "rear"])
def test_obstacle_at_each_corner_and_side_is_detected(where):
    pose = np.array([12.0, 7.0, 0.35])
    rect = _body_rect(pose)
    corners = dict(zip(["rear-right", "front-right", "front-left", "rear-left"], rect))
    sides = {"right": (rect[0] + rect[1]) / 2, "front": (rect[1] + rect[2]) / 2,
             "left": (rect[2] + rect[3]) / 2, "rear": (rect[3] + rect[0]) / 2}
    p = {**corners, **sides}[where]
    centre = rect.mean(axis=0)
    inward = (centre - p) / np.linalg.norm(centre - p)
    q = p + 0.02 * inward                       # 2 cm inside the body
    square = np.array([[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]]) + q
    grid, _ = grid_for([square])
    assert not bool(motion.poses_free(PRIMS, grid, jnp.asarray(pose[None], jnp.float32))[0])


@pytest.mark.parametrize("side", ["left", "right", "front", "rear"])
def test_pose_clearing_obstacle_by_more_than_margin_is_accepted(side):
    pose = np.array([12.0, 7.0, 0.0])
    discs = motion.disc_cover(VEH, MOT)
    slack = 0.1 * math.sqrt(2) + MOT.margin_m + 0.03
    over = discs.lateral_overhang_m if side in ("left", "right") else discs.end_overhang_m
    gap = over + slack
    front_x = pose[0] + VEH.length_m - VEH.rear_overhang_m
    rear_x = pose[0] - VEH.rear_overhang_m
    box = {"left": (rear_x, pose[1] + VEH.width_m / 2 + gap, front_x, pose[1] + VEH.width_m / 2 + gap + 0.5),
           "right": (rear_x, pose[1] - VEH.width_m / 2 - gap - 0.5, front_x, pose[1] - VEH.width_m / 2 - gap),
           "front": (front_x + gap, pose[1] - 1, front_x + gap + 0.5, pose[1] + 1),
           "rear": (rear_x - gap - 0.5, pose[1] - 1, rear_x - gap, pose[1] + 1)}[side]
    x0, y0, x1, y1 = box
    grid, _ = grid_for([np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])])
    assert bool(motion.poses_free(PRIMS, grid, jnp.asarray(pose[None], jnp.float32))[0])


def test_random_poses_agree_with_exact_shapely_check():
    rng = np.random.default_rng(3)
    polys = [sg.Polygon(p) for p in LOT.obstacles]
    bounds = sg.box(0, 0, LOT.width_m, LOT.height_m)
    poses = np.c_[rng.uniform(0, 25, 3000), rng.uniform(0, 15, 3000), rng.uniform(-math.pi, math.pi, 3000)]
    ok = np.asarray(motion.poses_free(PRIMS, LOT_GRID, jnp.asarray(poses, jnp.float32)))
    discs = motion.disc_cover(VEH, MOT)
    worst = max(discs.lateral_overhang_m, discs.end_overhang_m) + 0.1 * math.sqrt(2) * 2 + MOT.margin_m
    accepted_far = 0
    for pose, acc in zip(poses, ok):
        body = sg.Polygon(_body_rect(pose))
        hits = (not bounds.contains(body)) or any(body.intersects(p) for p in polys)
        if acc:
            assert not hits, f"accepted a colliding pose {pose}"
            assert min(body.distance(p) for p in polys) >= MOT.margin_m - 1e-6
        else:
            clear = bounds.contains(body.buffer(worst)) and \
                min(body.distance(p) for p in polys) > worst
            assert not clear, f"rejected a pose {pose} that clears everything by > {worst:.2f} m"
        accepted_far += int(acc)
    assert accepted_far > 300      # the test saw plenty of accepted poses


def test_nan_and_off_map_poses_are_invalid_not_errors():
    for pose in ([np.nan, 5.0, 0.0], [5.0, 5.0, np.inf], [-10.0, 5.0, 0.0], [12.0, 40.0, 0.0]):
        out = motion.expand_jit(PRIMS, EMPTY_GRID, jnp.array(pose, jnp.float32), 1.0, 0.0)
        assert not np.asarray(out.valid).any(), pose
    assert not bool(motion.poses_free(PRIMS, EMPTY_GRID, jnp.array([[np.nan, 1.0, 0.0]]))[0])


def test_edge_of_map_is_a_wall():
    # Close to the map boundary with no obstacles: the body would leave the map.
    out = motion.expand_jit(PRIMS, EMPTY_GRID, jnp.array([0.5, 7.0, 0.0]), 1.0, 0.0)
    assert not np.asarray(out.valid).any()
    out = motion.expand_jit(PRIMS, EMPTY_GRID, jnp.array([12.0, 7.0, 0.0]), 1.0, 0.0)
    assert np.asarray(out.valid).all()


@pytest.mark.parametrize("modules", ["nhastar_jax.motion, nhastar_jax.reference",
                                     "nhastar_jax.guidance, nhastar_jax.search"])
def test_core_and_guidance_import_no_training_code(modules):
    import subprocess
    import sys
    code = (f"import sys, {modules}; "
            "bad = [m for m in ('optax', 'orbax', 'orbax.checkpoint', 'nhastar_jax.training', "
            "'nhastar_jax.checkpoint', 'nhastar_jax.cvae') if m in sys.modules]; print(bad); assert not bad")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr


def test_exact_footprint_test_agrees_with_shapely():
    from nhastar_jax import exact
    rng = np.random.default_rng(21)
    polys = [sg.Polygon(p) for p in LOT.obstacles]
    inside = np.asarray(geometry.distance_field((150, 250), (0, 0), 0.1, list(LOT.obstacles))) <= 0
    fp = exact.make_footprint(raster.segments(LOT.obstacles), inside, (0, 0), (25, 15), 0.1, VEH, MOT)
    poses = np.c_[rng.uniform(0, 25, 3000), rng.uniform(0, 15, 3000), rng.uniform(-math.pi, math.pi, 3000)]
    d = 0.05
    got = np.asarray(exact.poses_clear(fp, jnp.asarray(poses, jnp.float32), d))
    bounds = sg.box(0, 0, 25, 15)
    disagree = 0
    for pose, ok in zip(poses, got):
        body = sg.Polygon(_body_rect(pose)).buffer(d, join_style=2)        # the grown rectangle
        truth = bounds.contains(body) and not any(body.intersects(p) for p in polys)
        if ok != truth:
            # float32 may only disagree within a hair of contact
            gap = min([body.distance(p) for p in polys] + [body.exterior.distance(bounds.exterior)])
            assert gap < 1e-3, (pose, ok, truth, gap)
            disagree += 1
    assert got.sum() > 300 and disagree <= 3
    # its cheap part (what lets the shot skip the edge test): only poses the full test refuses
    surely = np.asarray(exact.surely_blocked(fp, jnp.asarray(poses, jnp.float32), d))
    assert not np.any(surely & got) and 100 < surely.sum() < (~got).sum()


def test_the_local_exact_test_equals_the_full_one():
    """poses_clear_near tests only the edges nearest to the node (from the map's table of
    nearest edges per 1 m cell, or by top_k where the table does not apply): the same verdicts
    as testing every edge, where those hold every edge in reach and where they do not (then all
    edges are tested); a reach 3 m too short makes this test fail."""
    from nhastar_jax import exact
    rng = np.random.default_rng(5)
    exp = config_lib.load(config_lib.level_config("complex"))

    def clutter(n):                                                           # n squares of 0.3 m
        return [np.array([[x, y], [x + 0.3, y], [x + 0.3, y + 0.3], [x, y + 0.3]])
                for x, y in rng.uniform(2, 23, (n, 2))]
    branches, table = set(), set()
    for obstacles in (clutter(15), clutter(60)):                              # 60 and 240 edges
        inside = np.asarray(geometry.distance_field((150, 250), (0, 0), 0.1, obstacles)) <= 0
        fp = exact.make_footprint(raster.segments(obstacles), inside, (0, 0), (25, 15), 0.1, exp.vehicle, exp.motion)
        assert fp.a.shape[0] > exact.LOCAL_EDGES
        reach = exact.reach_m(fp, exp.motion.step_m)
        near = jax.jit(lambda p, c: exact.poses_clear_near(fp, p, c, reach))
        top_k = jax.jit(lambda p, c: exact.poses_clear_near(fp.replace(near_idx=None, near_ok=None), p, c, reach))
        assert fp.near_idx is not None and reach <= fp.table_radius_m
        seen = set()
        for _ in range(40):
            centre = rng.uniform([1, 1], [24, 14])
            in_reach = sum(sg.LineString([a, b]).distance(sg.Point(centre)) <= reach
                           for a, b in zip(np.asarray(fp.a), np.asarray(fp.b)))
            branches.add(in_reach > exact.LOCAL_EDGES)
            r = rng.uniform(0, exp.motion.step_m, 64)
            a = rng.uniform(-math.pi, math.pi, 64)
            poses = np.c_[centre[0] + r * np.cos(a), centre[1] + r * np.sin(a), rng.uniform(-math.pi, math.pi, 64)]
            poses = jnp.asarray(poses, jnp.float32)
            full = np.asarray(exact.poses_clear(fp, poses))
            c32 = jnp.asarray(centre, jnp.float32)
            np.testing.assert_array_equal(np.asarray(near(poses, c32)), full)
            np.testing.assert_array_equal(np.asarray(top_k(poses, c32)), full)
            table.add(bool(fp.near_ok[int(centre[1] // fp.table_cell_m), int(centre[0] // fp.table_cell_m)]))
            seen.update(full.tolist())
        assert seen == {True, False}
    assert branches == {True, False}                  # both ways of the test were taken
    assert table == {True, False}                     # cells whose table holds all in reach, and not
