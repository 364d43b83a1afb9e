"""Parking world: condition image, scenario files, the random generator."""
import dataclasses
import json
import math
import re

import numpy as np
import pytest

from nhastar_jax import problem, search, world


def test_condition_image_values_and_arrows():
    sc = world.load_fixed_scenario(2)
    img = world.condition_image(sc)
    assert img.shape == (150, 250) and img.dtype == np.uint8
    assert set(np.unique(img)) == {0, 1, 2, 3}
    for value, pose in ((2, sc.start), (3, sc.goal)):
        r, c = int(pose[1] / 0.1), int(pose[0] / 0.1)
        assert img[r, c] == value
        rows, cols = np.nonzero(img == value)
        centroid = np.array([cols.mean() + 0.5, rows.mean() + 0.5]) * 0.1
        offset = centroid - pose[:2]
        # the arrow extends along the heading, so its pixels' centroid lies ahead of the pose
        assert offset @ np.array([math.cos(pose[2]), math.sin(pose[2])]) > 0.3
    # kerb along the bottom is obstacle; the aisle is free
    assert img[5, 100] == 1 and img[50, 50] in (0, 2, 3)


def test_scenario_json_roundtrip(tmp_path):
    sc = world.load_fixed_scenario(3)
    p = tmp_path / "s.json"
    world.save_scenario(sc, p)
    back = world.load_scenario(p)
    np.testing.assert_allclose(back.start, sc.start)
    np.testing.assert_allclose(back.goal, sc.goal)
    assert len(back.obstacles) == len(sc.obstacles)
    np.testing.assert_allclose(back.obstacles[1], sc.obstacles[1], atol=1e-6)


@pytest.mark.parametrize("mutate,needle", [
    (lambda d: d.pop("start"), "missing field 'start'"),
    (lambda d: d["goal"].update(heading_deg="north"), "goal: field 'heading_deg'"),
    (lambda d: d["map"].pop("width_m"), "map: missing field 'width_m'"),
    (lambda d: d["obstacles"].append([[0, 0], [1, 1]]), "obstacles[3]"),
    (lambda d: d["start"].update(x=float("nan")), "start: field 'x'"),
    (lambda d: d.update(vehicle={"wheelbase": 2.0}), "vehicle: unknown keys"),
    # unknown keys inside a section (a misspelt key would silently keep its default)
    (lambda d: d["map"].update(resolution=0.2), "map: unknown fields ['resolution']"),
    (lambda d: d["start"].update(heading=90), "start: unknown fields ['heading']"),
    # booleans are not numbers, nor is a dict a name
    (lambda d: d["map"].update(origin=[True, 0]), "map: field 'origin' must be [x, y]"),
    (lambda d: d.update(polylines=[[[0, 0], [False, 1]]]), "polylines[0]"),
    (lambda d: d["obstacles"][0].__setitem__(0, [True, 0]), "obstacles[0]"),
    (lambda d: d.update(name={"a": 1}), "field 'name' must be a string"),
    # numbers beyond float64 or any map's reach, cut short in the line
    (lambda d: d["start"].update(x=10 ** 400), "start: field 'x' must be a finite number"),
    (lambda d: d["map"].update(origin=[1e300, 1e300]), "map: field 'origin'"),
])
def test_malformed_scenario_file_names_file_and_field(tmp_path, mutate, needle):
    d = world.scenario_to_dict(world.load_fixed_scenario(1))
    d["obstacles"] = d["obstacles"][:3]
    mutate(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(world.ScenarioError) as e:
        world.load_scenario(p)
    assert str(p) in str(e.value) and needle in str(e.value)


def test_json_that_reads_two_ways_is_refused(tmp_path):
    """A duplicate key (the last would silently win, hiding the first) and nesting deeper than
    the parser can follow each get one line naming the file."""
    dup = tmp_path / "dup.json"
    dup.write_text('{"map": {"width_m": 25, "width_m": -1}}')
    with pytest.raises(world.ScenarioError, match="dup.json: key 'width_m' appears twice"):
        world.load_scenario(dup)
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(world.ScenarioError, match="deep.json: .*nested too deeply"):
        world.load_scenario(deep)
    long = tmp_path / "long.json"
    d = world.scenario_to_dict(world.load_fixed_scenario(1))
    d["start"]["x"] = 10 ** 400
    long.write_text(json.dumps(d))
    with pytest.raises(world.ScenarioError) as e:
        world.load_scenario(long)
    assert len(str(e.value)) < 300


def test_unparseable_and_missing_files(tmp_path):
    p = tmp_path / "x.json"
    p.write_text("{not json")
    with pytest.raises(world.ScenarioError, match="not valid JSON"):
        world.load_scenario(p)
    with pytest.raises(world.ScenarioError, match="cannot read"):
        world.load_scenario(tmp_path / "absent.json")


def test_generator_is_reproducible_and_follows_the_paper():
    check = problem.make_pose_check()
    a = world.sample_scenario(np.random.default_rng(7), pose_ok=check)
    b = world.sample_scenario(np.random.default_rng(7), pose_ok=check)
    np.testing.assert_array_equal(a.start, b.start)
    np.testing.assert_array_equal(a.goal, b.goal)
    rng = np.random.default_rng(1)
    for _ in range(20):
        s = world.sample_scenario(rng, pose_ok=check)
        assert s.start[2] in (0.0, math.pi)
        assert s.goal[2] in (math.pi / 2, -math.pi / 2)
        assert check(s, s.start) and check(s, s.goal)
        assert world.footprint_clear(s, s.start) and world.footprint_clear(s, s.goal)


def test_generator_rejects_collisions():
    with pytest.raises(world.ScenarioError, match="collision"):
        world.sample_scenario(np.random.default_rng(0), pose_ok=lambda s, p: False)
    # a check that only rejects starts exhausts the tries and says so
    with pytest.raises(world.ScenarioError, match="no collision-free start"):
        world.sample_scenario(np.random.default_rng(0), max_tries=20,
                              pose_ok=lambda s, p: abs(p[2]) == math.pi / 2)


def test_fixed_scenarios_match_the_paper_headings():
    assert math.degrees(world.load_fixed_scenario(2).start[2]) == pytest.approx(170.0)
    assert math.degrees(world.load_fixed_scenario(3).start[2]) == pytest.approx(30.0)
    goals = {tuple(np.round(world.load_fixed_scenario(n).goal, 3)) for n in (1, 2, 3, 4)}
    assert len(goals) == 4
    with pytest.raises(world.ScenarioError):
        world.load_fixed_scenario(5)


def _lot_as_sensor_map(sc):
    """The lot's obstacles as open 2-node boundary segments plus points sampled on them."""
    segs, pts = [], []
    for poly in sc.obstacles:
        for a, b in zip(poly, np.roll(poly, -1, axis=0)):
            segs.append(np.stack([a, b]))
            pts += [a + t * (b - a) for t in (0.25, 0.75)]
    return dataclasses.replace(sc, obstacles=(), polylines=tuple(segs) + tuple(np.stack([p, p]) for p in pts))


def test_condition_image_from_map_building_equals_the_rasterised_one():
    """The neural query reuses map building's obstacle raster: identical to rasterising anew,
    for random lots, a polygon lot with sensor segments on top, and a lot of segments only."""
    from nhastar_jax import config
    cfg = config.PlannerConfig()
    cases = [world.sample_scenario(np.random.default_rng([7, i]), world.LotConfig()) for i in range(3)]
    base = world.load_fixed_scenario(3)
    cases += [dataclasses.replace(base, polylines=_lot_as_sensor_map(base).polylines[:6]),
              _lot_as_sensor_map(world.load_fixed_scenario(1))]
    for sc in cases:
        pr = problem.prepare(sc, cfg)
        np.testing.assert_array_equal(world.condition_image(sc, pr.occupancy), world.condition_image(sc))
        assert pr.occupancy.any()


def test_plans_through_a_lot_made_only_of_segments_and_points(tmp_path):
    from nhastar_jax import checker, config
    cfg = config.PlannerConfig()
    sc = _lot_as_sensor_map(world.load_fixed_scenario(1))
    p = tmp_path / "sensor.json"
    world.save_scenario(sc, p)
    d = json.loads(p.read_text())
    assert "obstacles" in d and not d["obstacles"] and len(d["points"]) > 0 and len(d["polylines"]) > 0
    back = world.load_scenario(p)
    assert len(back.polylines) == len(sc.polylines)
    r = search.plan(problem.prepare(back, cfg), cfg)
    assert r.success and checker.check_path(back, r.path).ok
    img = world.condition_image(back)
    assert img[0, 100] == 1 and img[14, 100] == 1 and img[7, 100] == 0   # boundaries drawn, no inside
    # the checker sees a segment the path crosses
    mid = r.path[len(r.path) // 2, :2]
    wall = dataclasses.replace(back, polylines=back.polylines + (np.stack([mid - [0, 1.0], mid + [0, 1.0]]),))
    rep = checker.check_path(wall, r.path)
    assert not rep.ok and any("polyline" in q for q in rep.problems)
    pt = dataclasses.replace(back, polylines=back.polylines + (np.stack([mid, mid]),))
    assert not checker.check_path(pt, r.path).ok


def test_bad_polylines_and_points_are_named(tmp_path):
    d = world.scenario_to_dict(world.load_fixed_scenario(1))
    for key, val, needle in (("polylines", [[[0, 0]]], "polylines[0] must be a list of >= 2"),
                             ("points", [[0, float("nan")]], "field 'points' must be a list of finite"),
                             ("extra", 1, "unknown fields ['extra']")):
        p = tmp_path / f"{key}.json"
        p.write_text(json.dumps({**d, key: val}))
        with pytest.raises(world.ScenarioError, match=re.escape(needle)):
            world.load_scenario(p)


def test_pixel_index_is_the_documented_mapping_in_numpy_and_jax():
    """Row i covers y in [oy + i res, oy + (i + 1) res): checked against integer arithmetic on
    points at pixel corners, centres, off the map and non-finite, in NumPy and jitted JAX (the
    x/y-apart form the collision check uses gives the same indices)."""
    import jax
    import jax.numpy as jnp

    from nhastar_jax import geometry, motion
    h, w, res, origin = 7, 11, 0.25, np.array([-1.0, 2.0])
    i, j = np.meshgrid(np.arange(-2, h + 2), np.arange(-2, w + 2), indexing="ij")
    frac = np.array([0.0, 0.5, 0.999])
    rows, cols, xs, ys = [], [], [], []
    for f in frac:
        xs.append(origin[0] + (j + f) * res)
        ys.append(origin[1] + (i + f) * res)
        rows.append(i)
        cols.append(j)
    x, y = np.concatenate(xs).ravel(), np.concatenate(ys).ravel()
    row, col = np.concatenate(rows).ravel(), np.concatenate(cols).ravel()
    x = np.r_[x, np.nan, 0.0, np.inf, -np.inf]
    y = np.r_[y, 3.0, np.nan, 3.0, 3.0]
    row, col = np.r_[row, -1, -1, -1, -1], np.r_[col, -1, -1, -1, -1]
    inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
    want = (np.clip(row, 0, h - 1), np.clip(col, 0, w - 1), inside)
    xy = np.stack([x, y], -1)
    for got in (geometry.pixel_index(xy, origin, res, (h, w)),
                jax.jit(lambda p: geometry.pixel_index(p, jnp.asarray(origin, jnp.float32), res, (h, w), jnp))(
                    jnp.asarray(xy, jnp.float32))):
        for g, e in zip(got, want):
            np.testing.assert_array_equal(np.asarray(g), e)
    free = np.random.default_rng(0).random((h, w)) > 0.5
    grid = motion.Grid(free=jnp.asarray(free), origin_xy=jnp.asarray(origin, jnp.float32), resolution_m=res)
    pts = jnp.asarray(xy, jnp.float32)
    got = np.asarray(jax.jit(motion.points_free)(grid, pts))
    np.testing.assert_array_equal(got, inside & free[want[0], want[1]])
    np.testing.assert_array_equal(np.asarray(jax.jit(motion.points_free_xy)(grid, pts[:, 0], pts[:, 1])), got)


def test_large_point_sets_give_the_same_verdicts_with_indices_computed_apart():
    """From `motion.SPLIT_INDEX_MIN` points on, `points_free_xy` computes the pixel indices in a
    computation of their own (`runtime.apart`): the verdicts are those of the documented
    mapping, for points on, off and at the edge of the map and non-finite ones, jitted and
    under vmap (where the conditional must stay one)."""
    import jax
    import jax.numpy as jnp

    from nhastar_jax import geometry, motion
    rng = np.random.default_rng(3)
    h, w, res, origin = 60, 90, 0.1, np.array([-2.0, 1.0])
    free = rng.random((h, w)) > 0.4
    grid = motion.Grid(free=jnp.asarray(free), origin_xy=jnp.asarray(origin, jnp.float32), resolution_m=res)
    n = motion.SPLIT_INDEX_MIN + 17
    x = rng.uniform(origin[0] - 1.0, origin[0] + w * res + 1.0, (2, n)).astype(np.float32)
    y = rng.uniform(origin[1] - 1.0, origin[1] + h * res + 1.0, (2, n)).astype(np.float32)
    x[:, :3], y[:, 3:6] = [np.nan, np.inf, -np.inf], [np.nan, np.inf, -np.inf]
    x[:, 6], y[:, 6] = origin[0], origin[1]                                     # the corner pixel
    row, col, inside = geometry.pixel_index_xy(x.astype(np.float64), y.astype(np.float64), origin, res, (h, w))
    want = inside & free[row, col]
    assert 0 < want.mean() < 1 and not want[:, :6].any() and want[:, 6].all() == free[0, 0]
    one = jax.jit(motion.points_free_xy)
    for i in range(2):
        np.testing.assert_array_equal(np.asarray(one(grid, jnp.asarray(x[i]), jnp.asarray(y[i]))), want[i])
    batched = jax.jit(jax.vmap(motion.points_free_xy, in_axes=(None, 0, 0)))(grid, jnp.asarray(x), jnp.asarray(y))
    np.testing.assert_array_equal(np.asarray(batched), want)
    # the fused form (below the threshold) agrees on the same points
    small = motion.SPLIT_INDEX_MIN // 2
    np.testing.assert_array_equal(np.asarray(one(grid, jnp.asarray(x[0, :small]), jnp.asarray(y[0, :small]))),
                                  want[0, :small])


@pytest.mark.parametrize("section,field,value", [
    ("motion", "n_steer", 10_000_000),          # 2 x 10 M arcs per node: refused, not allocated
    ("search", "holo_cell_m", 1e-4),           # a 279 GiB heuristic grid: refused up front
    ("vehicle", "length_m", 100.0),            # a ship, not a car: named itself, not substep_m
    ("vehicle", "wheelbase_m", 1e-9),
])
def test_sizes_the_planner_cannot_build_are_refused_naming_their_field(section, field, value):
    from nhastar_jax import config
    with pytest.raises(config.ConfigError, match=rf"x.json: {section}: field '{field}'"):
        config.from_dict({section: {field: value}}, "x.json")


def test_a_seed_beyond_64_bits_and_a_bogus_checkpoint_dtype_get_one_line(tmp_path):
    import argparse
    import shutil
    from nhastar_jax import checkpoint, cli
    with pytest.raises(argparse.ArgumentTypeError, match="below 2\\*\\*63"):
        cli.nonneg_int(str(2 ** 70))
    ck = tmp_path / "ck"
    shutil.copytree("checkpoints/cvae", ck)
    meta = json.loads((ck / "meta.json").read_text())
    meta["dtype"] = "bogus"
    (ck / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="field 'dtype' must be float16"):
        checkpoint.load_model(str(ck))


def test_an_obstacle_count_beyond_the_stated_limit_is_refused_before_any_work(tmp_path):
    """100,000 points, or one polygon of 100,000 vertices, is one line naming the limit (it
    planned for minutes with no output before), checked while reading the file."""
    from nhastar_jax.scenario import MAX_VERTICES
    d = world.scenario_to_dict(world.load_fixed_scenario(1))
    for key, value in (("points", [[20.0, 4.0]] * 100_000),
                       ("obstacles", d["obstacles"] + [[[1.0 + 1e-5 * i, 1.0] for i in range(100_000)]])):
        p = tmp_path / f"{key}.json"
        p.write_text(json.dumps({**d, key: value}))
        with pytest.raises(world.ScenarioError, match=f"exceed the limit of {MAX_VERTICES:,}"):
            world.load_scenario(p)
