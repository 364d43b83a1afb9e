"""Hard parking levels: configs, the pure generator, its guarantees, and planning on them."""
import dataclasses
import json
import os

import numpy as np
import pytest

from nhastar_jax import checker, config, dataset, levels, problem, schema, search, world

HARD = ("normal", "complex", "extreme")


@pytest.fixture(scope="module", params=HARD)
def level(request):
    return config.load(config.level_config(request.param))


#: each shipped model and the experiment file that makes it
SHIPPED = {"cvae": "configs/default.json", "cvae_paper": "configs/train_paper.json",
           "cvae_complex": "configs/level_complex.json", "cvae_extreme": "configs/level_extreme.json"}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_each_shipped_model_is_what_its_config_builds(name):
    """A shipped checkpoint's experiment (its generating config, model and training) is what
    its configs file builds, the knobs it plans with are the file's guidance section, and its
    dataset key is the one that file's dataset would have: `train.py --config FILE` makes that
    model again."""
    from nhastar_jax import checkpoint
    meta = checkpoint.read_meta(os.path.join("checkpoints", name))
    stored = config.from_dict(meta["experiment"], name)
    exp = config.load(SHIPPED[name])
    assert schema.diff(schema.to_dict(stored), schema.to_dict(exp)) in ([], ["description"])
    assert schema.build(config.GuidanceConfig, meta["guidance"], name) == exp.guidance
    assert meta["dataset"] == dataset.dataset_key(exp)


def test_generator_is_a_pure_function_of_its_seed(level):
    a = levels.sample(np.random.default_rng([5, 1]), level)
    b = levels.sample(np.random.default_rng([5, 1]), level)
    c = levels.sample(np.random.default_rng([5, 2]), level)
    np.testing.assert_array_equal(a.start, b.start)
    assert len(a.obstacles) == len(b.obstacles)
    for p, q in zip(a.obstacles, b.obstacles):
        np.testing.assert_array_equal(p, q)
    assert not np.array_equal(a.start, c.start)


def test_samples_keep_their_promises(level):
    """Goal and start clear (the start with room around it), any start heading, the map the
    model's grid, at most n extra obstacles, and every aisle cross-section with a passage."""
    lv = level.level
    check = problem.make_pose_check(level.planner)
    headings = []
    for i in range(6):
        sc = levels.sample(np.random.default_rng([11, i]), level, pose_ok=check)
        assert sc.shape_hw == (150, 250) and sc.vehicle == level.vehicle
        parked = abs(levels._body_centre(sc.start, level.vehicle)[1] -
                     levels._body_centre(sc.goal, level.vehicle)[1]) < 0.5      # starts in a slot of the row
        room = level.motion.margin_m if parked else lv.start_clearance_m
        assert world.footprint_clear(sc, sc.goal) and world.footprint_clear(sc, sc.start, room)
        assert check(sc, sc.start)
        headings.append(sc.start[2])
        n_cars = sum(1 for p in sc.obstacles if len(p) == 4 and np.isclose(
            np.linalg.norm(p[1] - p[0]), level.vehicle.length_m, atol=1e-6))
        assert len(sc.obstacles) - n_cars - 1 <= lv.n_obstacles          # minus the lower wall
        gap = levels._body_centre(sc.start, level.vehicle) - levels._body_centre(sc.goal, level.vehicle)
        assert np.hypot(*gap) > lv.start_distance_m
    assert np.ptp(headings) > 0.5                                          # not only 0 / 180 deg


def test_parallel_slots_are_parked_in_the_direction_of_travel():
    """Starts face either way along the lane; the goal in a parallel slot always faces within
    90 deg of the start, with the slot's footprint whichever way it faces."""
    exp = config.load(config.level_config("extreme"))
    faces = []
    for i in range(8):
        sc = levels.sample(np.random.default_rng([12, i]), exp)
        assert np.cos(sc.start[2] - sc.goal[2]) >= 0
        assert world.footprint_clear(sc, sc.goal, exp.motion.margin_m)
        faces.append(np.cos(sc.start[2]) > 0)
    assert 0 < sum(faces) < len(faces)                                      # both directions occur
    goal = np.array([10.0, 13.0, 0.0])
    flipped = levels._parallel_goal_for(np.array([5.0, 10.0, np.pi]), goal, exp.vehicle)
    np.testing.assert_allclose(levels._body_centre(flipped, exp.vehicle), levels._body_centre(goal, exp.vehicle))
    assert np.cos(flipped[2]) == pytest.approx(-1.0)


def test_a_start_parked_in_another_slot_leaves_it_first():
    """start_slot_prob = 1: the car starts in a slot of the target's row (not the target or its
    neighbours), along the slot's axis either way, clear by the margin; off (the normal and
    extreme levels) it adds no random draw, so their scenarios and dataset keys are unchanged."""
    exp = config.load(config.level_config("complex"))
    assert exp.level.start_slot_prob == 0.5
    exp = dataclasses.replace(exp, level=dataclasses.replace(exp.level, start_slot_prob=1.0))
    check = problem.make_pose_check(exp.planner)
    noise = np.radians(exp.level.pose_noise_deg) + 1e-6
    for i in range(6):
        sc = levels.sample(np.random.default_rng([13, i]), exp, pose_ok=check)
        start_c = levels._body_centre(sc.start, exp.vehicle)
        goal_c = levels._body_centre(sc.goal, exp.vehicle)
        assert abs(start_c[1] - goal_c[1]) <= exp.level.pose_noise_m + 1e-6       # in the row
        assert abs(start_c[0] - goal_c[0]) > 1.5 * exp.vehicle.width_m            # not the target or beside it
        along = abs(np.sin(sc.start[2] - sc.goal[2])) if sc.name.endswith("parallel") else \
            abs(np.sin(sc.start[2] - np.pi / 2))
        assert along <= np.sin(noise), sc.start                                   # along the slot's axis
        assert world.footprint_clear(sc, sc.start, exp.motion.margin_m) and check(sc, sc.start)
    # The shipped extreme model's data is the level's config as it stands (made 2026-12-20:
    # refined-first expert paths, three per lot); the fields added for the level
    # each enter the key
    off = config.load(config.level_config("extreme"))
    assert off.level.start_slot_prob == 0.0 and off.search.refine_gears and off.search.start_refined
    key = dataset.dataset_key(off)
    with open(os.path.join(config.REPO, "checkpoints", "cvae_extreme", "meta.json")) as f:
        assert json.load(f)["dataset"] == key            # the shipped model's data keeps its key
    staged = dataclasses.replace(off, search=dataclasses.replace(off.search, start_refined=False))
    assert dataset.dataset_key(staged) != key            # it changes the expert paths
    before = dataclasses.replace(staged, search=dataclasses.replace(staged.search, refine_gears=False),
                                 escape=dataclasses.replace(off.escape, after_exhausted=False))
    assert dataset.dataset_key(before) not in (key, dataset.dataset_key(staged))
    # escape.after_exhausted (solves searches that were resampled before) enters the key alone
    gears_only = dataclasses.replace(before, escape=off.escape)
    assert dataset.dataset_key(gears_only) != dataset.dataset_key(before)
    five = dataclasses.replace(off, dataset=dataclasses.replace(off.dataset, trajectories=5))
    assert dataset.dataset_key(five) != key
    on = dataclasses.replace(off, level=dataclasses.replace(off.level, start_slot_prob=0.5))
    assert dataset.dataset_key(on) != key


def test_the_paper_level_is_the_old_lot_and_keeps_its_dataset_key():
    exp = config.load()
    assert exp.level.name == "paper"
    planner = schema.to_dict(exp.planner)
    planner["search"]["use_rs"] = True                    # deleted later; always on
    del planner["motion"]["short_when"]                   # added with the levels
    del planner["search"]["refine_gears"]                 # added for the extreme level
    del planner["search"]["start_refined"]                # added for the extreme level, later
    del planner["search"]["shortcut_m"]                   # never in the key (expert paths are unshortcut)
    del planner["escape"]                                 # added for boxed-in ends (escape.py)
    ds = schema.to_dict(dataclasses.replace(exp.dataset, num_scenarios=0))
    del ds["escape_after_exhausted"]                      # added later; acts through the escape section
    old = schema.digest(dataset.GENERATOR_VERSION, ds,
                        exp.vehicle, exp.lot, planner)
    # escaping after an exhausted search changes what generation resamples: a new key; without
    # it the key is the shipped data's (the escape of boxed-in ends alone changes no shipped data)
    assert dataset.dataset_key(exp) != old
    exp = dataclasses.replace(exp, escape=dataclasses.replace(exp.escape, after_exhausted=False))
    assert dataset.dataset_key(exp) == old
    with_short = dataclasses.replace(exp, motion=dataclasses.replace(exp.motion, short_when="any_blocked"))
    assert dataset.dataset_key(with_short) != old
    a = levels.sample(np.random.default_rng(3), exp)
    b = world.sample_scenario(np.random.default_rng(3), exp.lot, vehicle=exp.vehicle)
    np.testing.assert_array_equal(a.start, b.start)
    hard = config.load(config.level_config("normal"))
    assert dataset.dataset_key(hard) != old


def test_bad_level_fields_are_named(tmp_path):
    with pytest.raises(schema.ConfigError, match="level: field 'kinds'"):
        config.from_dict({"level": {"name": "normal", "kinds": ["diagonal"]}})
    with pytest.raises(schema.ConfigError, match="level: field 'bay_extra_m'"):
        config.from_dict({"level": {"name": "normal", "bay_extra_m": [1.0, 0.5]}})
    with pytest.raises(schema.ConfigError, match="unknown level"):
        config.level_config("impossible")


@pytest.mark.parametrize("name", HARD)
def test_conventional_planner_on_a_tiny_sample_of_each_level(name):
    """Every path found passes the independent checker; a failure names its reason and ends
    within its budget."""
    exp = config.load(config.level_config(name))
    cfg = dataclasses.replace(exp.planner, search=dataclasses.replace(exp.planner.search, time_limit_s=2.0))
    check = problem.make_pose_check(cfg)
    # one lot: nearly all of the test's time is compiling the level's steps
    sc = levels.sample(np.random.default_rng([21, 0]), exp, pose_ok=check)
    r = search.plan(problem.prepare(sc, cfg), cfg)
    if r.success:
        assert checker.check_path(sc, r.path).ok
    else:
        assert r.reason and r.time_s <= 2.0 + 0.5
        assert name == "extreme"           # the other levels must solve it
