"""Boxed-in starts and goals (escape.py): TPCAP Case 7, both ways, checked independently."""
import dataclasses
import math
import os
import time

import chex
import numpy as np
import pytest

from nhastar_jax import checker, config as config_lib, escape, geometry, search, tpcap, world
from nhastar_jax.config import TPCAP_CONFIG
from conftest import SHARED_TPCAP

CASE7 = os.path.join(SHARED_TPCAP, "Case7.csv")


@pytest.fixture(scope="module")
def case7():
    if not os.path.exists(CASE7):
        pytest.skip("the TPCAP cases are not here (../shared/tpcap)")
    exp = config_lib.load(TPCAP_CONFIG)
    return tpcap.load_tpcap(CASE7), exp.planner


def test_case7_goal_is_boxed_in_and_the_escape_reaches_it(case7):
    sc, cfg = case7
    pr = search.prepare(sc, cfg)
    assert search.boxed_ends(pr, cfg) == (False, True)
    r = search.plan(pr, cfg)
    assert r.success, r.reason
    assert "goal boxed in" in r.reason and 0 < r.escape_expansions <= cfg.escape.max_expansions
    rep = checker.check_path(sc, r.path)
    assert rep.ok, rep.problems
    chex.assert_trees_all_close(r.path[-1, :3], np.asarray(sc.goal), atol=1e-9)
    assert r.gear_switches == int(np.count_nonzero(np.diff(r.path[:, 3]) != 0))
    # the escape's moves are driven towards the goal: the last stretch ends in the slot with
    # moves no longer than escape.arc_m, spaced as the checker demands
    assert np.hypot(*np.diff(r.path[:, :2], axis=0).T).max() <= cfg.motion.substep_m + 1e-6
    # priced as the search prices motion: at least its length, more for reverse and switches
    assert r.cost >= r.path_length_m + cfg.costs.switch_m * r.gear_switches * 0.5


@pytest.mark.slow      # the goal's twin above stays in the default run
def test_case7_swapped_start_is_boxed_in(case7):
    sc, cfg = case7
    rev = dataclasses.replace(sc, start=sc.goal, goal=sc.start)
    pr = search.prepare(rev, cfg)
    assert search.boxed_ends(pr, cfg) == (True, False)
    r = search.plan(pr, cfg)
    assert r.success and "start boxed in" in r.reason, r.reason
    rep = checker.check_path(rev, r.path)
    assert rep.ok, rep.problems


def test_case7_without_the_escape_is_not_boxed_and_the_escape_respects_its_budget(case7):
    sc, cfg = case7
    off = dataclasses.replace(cfg, escape=dataclasses.replace(cfg.escape, enabled=False))
    assert search.boxed_ends(search.prepare(sc, off), off) == (False, False)
    tiny = dataclasses.replace(cfg, escape=dataclasses.replace(cfg.escape, max_expansions=50))
    r = search.plan(search.prepare(sc, tiny), tiny)
    assert not r.success and r.reason == ("the goal is boxed in (no primitive leaves it) and escaping "
                                          "it failed: escape budget reached (50 expansions)")
    assert r.expanded_nodes == 50 and len(r.path) == 0


def test_queries_with_room_plan_exactly_as_without_the_escape():
    exp = config_lib.load()
    sc = world.load_fixed_scenario(2)
    on = exp.planner
    off = dataclasses.replace(on, escape=dataclasses.replace(on.escape, enabled=False))
    a, b = search.plan(search.prepare(sc, on), on), search.plan(search.prepare(sc, off), off)
    assert a.success and b.success and a.escape_expansions == 0
    np.testing.assert_array_equal(a.path, b.path)
    assert (a.expanded_nodes, a.cost, a.reason) == (b.expanded_nodes, b.cost, b.reason)


def test_reversed_moves_are_the_same_motion_driven_backwards():
    rng = np.random.default_rng(0)
    wheelbase, max_steer = 2.8, 0.75
    n = 6
    direction = rng.choice([-1.0, 1.0], n)
    steer = rng.uniform(-max_steer, max_steer, n)
    length = rng.uniform(0.05, 0.5, n)
    poses = [np.array([1.0, -2.0, 0.3])]
    for d, st, ln in zip(direction, steer, length):
        rows = escape.move_rows(np.stack([poses[-1], poses[-1]]), [d], [st], [ln], 1.0, wheelbase)
        poses.append(rows[-1, :3])
    rows = escape.move_rows(np.stack(poses), direction, steer, length, 0.02, wheelbase)
    back = escape.reverse_rows(rows)
    chex.assert_trees_all_close(back[:, :3], rows[::-1, :3])
    # each step of the reversed rows moves along its heading in the sense its flag says
    for r in (rows, back):
        step = np.diff(r[:, :2], axis=0)
        mid = r[:-1, 2] + 0.5 * geometry.wrap_angle(np.diff(r[:, 2]))
        along = step[:, 0] * np.cos(mid) + step[:, 1] * np.sin(mid)
        np.testing.assert_array_equal(np.sign(along), r[1:, 3])
    # ... and is priced with the gears it is driven in
    esc = escape.Escape(np.stack(poses), direction, steer, length, 0, 0)
    costs = config_lib.PlannerConfig().costs
    fwd, rev = (escape.cost_of(esc, costs, max_steer, reverse=k) for k in (False, True))
    extra = costs.reverse_factor * (np.sum(length[direction > 0]) - np.sum(length[direction < 0]))
    assert math.isclose(rev - fwd, extra, rel_tol=1e-9, abs_tol=1e-9)


def test_the_config_refuses_bad_escape_values():
    with pytest.raises(config_lib.ConfigError, match="escape.*step_m"):
        config_lib.from_dict({"escape": {"step_m": 0.001}})
    with pytest.raises(config_lib.ConfigError, match="escape.*n_steer"):
        config_lib.from_dict({"escape": {"n_steer": 0}})
    assert config_lib.from_dict({"escape": {"enabled": False}}).planner.escape.enabled is False


@pytest.mark.slow
def test_an_exhausted_extreme_search_escapes_its_goal_and_solves_the_lot():
    # held-out extreme lot 6: a parallel slot whose in-slot manoeuvre the 0.5 m cells (the
    # level's first search, search.start_refined) cannot express; the search exhausts its open list
    from nhastar_jax import evaluate
    exp = config_lib.load(config_lib.level_config("extreme"))
    cfg = exp.planner
    sc = evaluate.heldout_scenario(6, exp)
    pr = search.prepare(sc, cfg)
    assert search.boxed_ends(pr, cfg) == (False, False) and not escape.has_room(pr, sc.goal)
    r = search.plan(pr, cfg)
    # the search (refined cells included) ran dry first, then the escape and the search to its end
    assert r.success and r.reason.startswith("with 0.5 m cells and the exact footprint test: open list "
                                             "exhausted; escaping: "), r.reason
    assert "reached goal; goal without room: left by" in r.reason, r.reason
    assert r.escape_expansions > 0 and r.time_s <= cfg.search.time_limit_s
    rep = checker.check_path(sc, r.path)
    assert rep.ok, rep.problems
    # an escape that fails reports once the time it and the search before it took
    tiny = dataclasses.replace(cfg, escape=dataclasses.replace(cfg.escape, max_expansions=3))
    t0 = time.perf_counter()
    r2 = search.plan(pr, tiny)
    wall = time.perf_counter() - t0
    assert not r2.success and r2.reason.endswith(
        "escaping: the goal is without room after the search exhausted and escaping it failed: "
        "escape budget reached (3 expansions)"), r2.reason
    assert r2.escape_expansions == 3 and 0.5 * wall < r2.time_s <= wall


@pytest.mark.slow
def test_escape_first_leaves_an_end_without_room_before_the_unguided_search():
    # held-out extreme lot 6 (above): its goal has no room and the search exhausts its open
    # list. A map that blocks every successor (p 1) makes each guided stage run dry at its
    # first expansion, so what follows is the fallback order alone.
    from nhastar_jax import evaluate
    from nhastar_jax.guidance import Guidance
    exp = config_lib.load(config_lib.level_config("extreme"))
    cfg = exp.planner
    cfg = dataclasses.replace(cfg, search=dataclasses.replace(cfg.search, shortcut_m=0.0))
    pr = search.prepare(evaluate.heldout_scenario(6, exp), cfg)
    block = Guidance(dmap=np.zeros((150, 250), np.float32), threshold=0.5, prob=1.0,
                     inference_time_s=0.0, refine_guided=True, escape_first=True)
    r = search.plan(pr, cfg, guidance=block)
    # (the level searches the refined cells first: search.start_refined) guided 0.5 m ->
    # escape -> the plan between the poses with room (whose own guided search runs dry and
    # falls back there), and no unguided search of the whole lot
    assert cfg.search.start_refined
    assert r.success and r.reason.startswith(
        "guided with 0.5 m cells and the exact footprint test: open list exhausted; escaping: "
        "guided with 0.5 m cells and the exact footprint test: open list exhausted; then unguided"), r.reason
    assert "goal without room: left by" in r.reason and r.escape_expansions > 0
    assert r.fallback and r.time_s <= cfg.search.time_limit_s
    rep = checker.check_path(pr.scenario, r.path)
    assert rep.ok, rep.problems
    # a failed escape (its budget of 3 expansions) is followed by the unguided search of the
    # lot, which runs dry, and there is no second escape
    tiny = dataclasses.replace(cfg, escape=dataclasses.replace(cfg.escape, max_expansions=3))
    r2 = search.plan(pr, tiny, guidance=block)
    assert not r2.success and r2.fallback and r2.escape_expansions == 3
    assert r2.reason.count("; escaping: ") == 1 and "escape budget reached (3 expansions)" in r2.reason
    assert r2.reason.endswith("then unguided with 0.5 m cells and the exact footprint test: open list exhausted"), r2.reason
    assert r2.expanded_nodes <= cfg.search.max_expansions and r2.time_s <= cfg.search.time_limit_s
