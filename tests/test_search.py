"""Hybrid A*: solves the shipped scenarios with paths the independent checker accepts."""
import dataclasses
import math
import re
import os

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHARED_TPCAP
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nhastar_jax import analytic, checker, motion, problem, reeds_shepp, search, tpcap, world
from nhastar_jax.search import step
from nhastar_jax import config as config_lib


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_fixed_scenarios_solved_and_valid(n, fixed_problems, config):
    pr = fixed_problems[n]
    r = search.plan(pr, config)
    assert r.success, r.reason
    rep = checker.check_path(pr.scenario, r.path)
    assert rep.ok, rep.problems
    assert np.hypot(*(r.path[-1, :2] - pr.scenario.goal[:2])) <= 0.1
    assert r.path_length_m > np.hypot(*(pr.scenario.goal[:2] - pr.scenario.start[:2]))
    assert r.open_list_nodes >= r.expanded_nodes >= 1
    assert r.time_s >= r.search_time_s > 0 and r.inference_time_s is None


def test_deterministic(fixed_problems, config):
    a = search.plan(fixed_problems[2], config)
    b = search.plan(fixed_problems[2], config)
    np.testing.assert_array_equal(a.path, b.path)
    assert (a.expanded_nodes, a.open_list_nodes) == (b.expanded_nodes, b.open_list_nodes)


def _with(sc, **kw):
    return dataclasses.replace(sc, **kw)


@pytest.mark.parametrize("field,pose,needle", [
    ("start", [40.0, 5.0, 0.0], "start (40.00, 5.00) is off the map"),
    ("goal", [12.0, -3.0, 0.0], "goal (12.00, -3.00) is off the map"),
    ("start", [1.5, 12.0, 0.0], "start (1.50, 12.00, 0.0 deg) is in collision: the car's body overlaps"),
    ("goal", [float("nan"), 5.0, 0.0], "goal pose must be 3 finite numbers"),
])
def test_bad_queries_raise_clear_errors(field, pose, needle, config):
    sc = _with(world.load_fixed_scenario(1), **{field: np.array(pose)})
    with pytest.raises(search.PlanningError) as e:
        search.plan(search.prepare(sc, config), config)
    assert needle in str(e.value)


@pytest.mark.slow
def test_enclosed_goal_ends_with_open_list_exhausted(config):
    sc = world.load_fixed_scenario(1)
    gx, gy = sc.goal[:2]
    # box the target slot in (walls on its lines, a bar across its mouth): nothing reaches the goal
    def box(x0, y0, x1, y1):
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    walls = (box(gx - 1.45, 8.0, gx - 1.35, 15.0), box(gx + 1.35, 8.0, gx + 1.45, 15.0),
             box(gx - 1.45, 8.0, gx + 1.45, 8.2))
    sealed = _with(sc, obstacles=sc.obstacles + walls)
    pr = search.prepare(sealed, config)
    r = search.plan(pr, config)
    # the obstacle-aware heuristic already knows: every successor has infinite cost-to-go
    assert not r.success and len(r.path) == 0
    assert r.reason == ("open list exhausted; then with 1 m cells and the exact footprint test: open list "
                        "exhausted")
    assert r.expanded_nodes == 2                      # the start, once per cell size
    blind = dataclasses.replace(config, search=dataclasses.replace(config.search, use_holonomic=False))
    r = search.plan(pr, blind)
    assert not r.success and r.reason.endswith("open list exhausted") and r.expanded_nodes > 50
    once = dataclasses.replace(blind, search=dataclasses.replace(blind.search, refine_cells=False))
    r1 = search.plan(pr, once)
    assert r1.reason == "open list exhausted" and r.expanded_nodes > r1.expanded_nodes
    # guided: falls back at once by default; with refine_guided, refines the cells still guided
    from nhastar_jax.guidance import Guidance
    ones = np.ones(sealed.shape_hw, np.float32)
    g = search.plan(pr, config, guidance=Guidance(ones, 0.5, 0.8))
    assert g.fallback and g.reason == (
        "open list exhausted; then unguided: open list exhausted; then unguided with 1 m cells and the exact "
        "footprint test: open list exhausted")
    g = search.plan(pr, config, guidance=Guidance(ones, 0.5, 0.8, refine_guided=True))
    assert g.fallback and g.reason == (
        "open list exhausted; then guided with 1 m cells and the exact footprint test: open list exhausted; "
        "then unguided with 1 m cells and the exact footprint test: open list exhausted")
    assert g.expanded_nodes == 3                      # guided 2 m, guided 1 m, unguided 1 m


def test_budget_is_respected(config):
    sc = world.load_fixed_scenario(4)
    tight = dataclasses.replace(config, search=dataclasses.replace(
        config.search, max_expansions=3, analytic_every_m=1e-9))
    pr = search.prepare(sc, tight)
    r = search.plan(pr, tight)
    assert not r.success and r.reason == "expansion budget reached (3)" and r.expanded_nodes == 3
    quick = dataclasses.replace(config, search=dataclasses.replace(
        config.search, time_limit_s=1e-4, analytic_every_m=1e-9))
    r = search.plan(pr, quick)
    assert not r.success and r.reason.startswith("time limit reached")


@pytest.mark.slow      # the non-default heuristics, each its own compile
def test_heuristic_switches_still_plan(fixed_problems, config):
    for holo in (False, True):
        cfg = dataclasses.replace(config, search=dataclasses.replace(config.search, use_holonomic=holo))
        r = search.plan(fixed_problems[2], cfg)
        assert r.success and checker.check_path(fixed_problems[2].scenario, r.path).ok


@settings(max_examples=12, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10 ** 6), heading=st.sampled_from([None, None, 0.5, 2.6, -1.2]))
def test_random_scenarios_give_valid_paths(seed, heading, config):
    sc = world.sample_scenario(np.random.default_rng(seed), pose_ok=problem.make_pose_check(config),
                               start_heading=heading)
    r = search.plan(search.prepare(sc, config), config)
    assert r.success, r.reason
    rep = checker.check_path(sc, r.path)
    assert rep.ok, rep.problems


TPCAP_FILES = tpcap.case_files(SHARED_TPCAP) if os.path.isdir(SHARED_TPCAP) else []
TPCAP_CFG = config_lib.load(config_lib.TPCAP_CONFIG).planner


@pytest.mark.skipif(not TPCAP_FILES, reason="../shared/tpcap not present")
# all ten: benchmark.py; the first here, the next two with -m slow
@pytest.mark.parametrize("path", [p if i == 0 else pytest.param(p, marks=pytest.mark.slow)
                                  for i, p in enumerate(TPCAP_FILES[:3])], ids=os.path.basename)
def test_tpcap_paths_are_valid_when_found(path):
    cfg = TPCAP_CFG
    sc = tpcap.load_tpcap(path)
    r = search.plan(search.prepare(sc, cfg), cfg)
    assert r.success, r.reason
    rep = checker.check_path(sc, r.path)
    assert rep.ok, rep.problems


@pytest.mark.slow      # a map shape of its own; the ten TPCAP cases run in the default run
def test_own_small_tpcap_style_case(tmp_path, config):
    # A case written in TPCAP's format, far from the origin, with an unnormalised heading.
    off = 1.0e9
    start = (off + 2.0, off + 5.0, 2 * math.pi)
    goal = (off + 14.0, off + 2.2, -2 * math.pi)
    wall = [(off - 3, off + 0.4), (off + 22, off + 0.4), (off + 22, off - 1), (off - 3, off - 1)]
    car = [(off + 8, off + 1.0), (off + 10, off + 1.0), (off + 10, off + 3), (off + 8, off + 3)]
    vals = [*start, *goal, 2, 4, 4] + [c for xy in wall + car for c in xy]
    p = tmp_path / "Case0.csv"
    p.write_text(",".join(repr(float(v)) for v in vals) + "\r\n")
    sc = tpcap.load_tpcap(p)
    assert abs(sc.start[0]) < 50 and -math.pi <= sc.goal[2] < math.pi
    cfg = TPCAP_CFG
    r = search.plan(search.prepare(sc, cfg), cfg)
    assert r.success and checker.check_path(sc, r.path).ok


def test_malformed_tpcap_file(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("1,2,3,4,5,6,2,4,4,0,0,1,1")
    with pytest.raises(world.ScenarioError, match="bad.csv: obstacle counts"):
        tpcap.load_tpcap(p)


def test_per_node_step_compiles_once_across_plans(fixed_problems, config, caplog):
    import logging

    import jax
    search.make_step.cache_clear()
    with jax.log_compiles(True), caplog.at_level(logging.WARNING):
        for n in (1, 2, 3, 4):
            r = search.plan(fixed_problems[n], config)
            assert r.expanded_nodes > 1
    compiled = [rec.getMessage().split()[1] for rec in caplog.records if "hybrid_astar_step" in rec.getMessage()
                and "Compiling" in rec.getMessage()]
    # four scenarios, over a hundred calls, one map shape: exactly one compilation of the hot
    # step and one of the step that also tries the node's shot
    assert sorted(compiled) == ["jit(hybrid_astar_step)", "jit(hybrid_astar_step_and_shot)"], compiled


def test_start_equal_to_goal_is_a_trivial_valid_plan(config):
    sc = world.load_fixed_scenario(1)
    same = _with(sc, start=sc.goal.copy())
    r = search.plan(search.prepare(same, config), config)
    assert r.success and len(r.path) == 2 and r.path_length_m == pytest.approx(0.0, abs=1e-9)
    assert checker.check_path(same, r.path).ok


def test_fallback_has_only_the_remaining_budget(fixed_problems, config):
    from nhastar_jax.guidance import Guidance
    tight = dataclasses.replace(config, search=dataclasses.replace(config.search, max_expansions=30))
    block = Guidance(dmap=np.zeros((150, 250), np.float32), threshold=0.5, prob=1.0)
    r = search.plan(fixed_problems[4], tight, guidance=block)
    assert r.fallback and r.expanded_nodes <= 30


@pytest.mark.slow      # batched pops are an option, off by default
def test_batched_pops_give_valid_paths_and_respect_the_budget(fixed_problems, config):
    batched = dataclasses.replace(config, search=dataclasses.replace(config.search, pop_batch=4))
    for n in (1, 2, 3, 4):
        r = search.plan(fixed_problems[n], batched)
        assert r.success and checker.check_path(fixed_problems[n].scenario, r.path).ok
    tight = dataclasses.replace(batched, search=dataclasses.replace(
        batched.search, max_expansions=6, analytic_every_m=1000.0, refine_cells=False))
    r = search.plan(fixed_problems[4], tight)
    assert not r.success and r.expanded_nodes == 6 and r.reason == "expansion budget reached (6)"


@pytest.mark.slow      # a start only clear by the exact test: ~28 s, nearly all compiling
def test_start_in_the_covers_band_plans_with_the_exact_test(config):
    # 0.1 m from a parked car: the disc cover rejects it, the exact footprint clears it
    sc = _with(world.load_fixed_scenario(1), start=np.array([6.0, 6.2, math.pi / 2]))
    pr = search.prepare(sc, config)
    assert not problem.check_poses(pr.prims, pr.grid, sc.start[None])[0] and world.footprint_clear(sc, sc.start)
    r = search.plan(pr, config)
    assert r.success and checker.check_path(sc, r.path).ok
    # closer than the margin: refused, saying so
    touching = _with(sc, start=np.array([6.0, 6.29, math.pi / 2]))
    with pytest.raises(search.PlanningError, match="closer to one than the 0.02 m margin|is in collision"):
        search.plan(search.prepare(touching, config), config)


@pytest.mark.slow
def test_short_arcs_where_every_full_arc_collides(config):
    # held-out lot 105 starts at the right map edge, heading 119 deg: every 2.5 m primitive
    # leaves the map or hits a car
    from nhastar_jax import evaluate
    sc = evaluate.heldout_scenario(105, config_lib.load())
    pr = search.prepare(sc, config)
    succ = motion.expand(pr.prims, pr.grid, np.asarray(sc.start, np.float32), 0.0, 0.0, config.costs)
    assert not np.asarray(succ.valid).any()
    r = search.plan(pr, config)
    assert r.success and checker.check_path(sc, r.path).ok
    gaps = np.hypot(*np.diff(r.path[:, :2], axis=0).T)
    assert gaps.max() <= config.motion.substep_m + 1e-6
    # without short arcs (and without the escape, escape.py) the search cannot leave the start
    off = dataclasses.replace(config, motion=dataclasses.replace(config.motion, short_step_m=0.0),
                              escape=dataclasses.replace(config.escape, enabled=False))
    r0 = search.plan(search.prepare(sc, off), off)
    assert not r0.success and r0.reason.endswith("open list exhausted")
    # the escape leaves it instead: a start no primitive leaves is boxed in
    esc = dataclasses.replace(off, escape=config.escape)
    pr = search.prepare(sc, esc)
    assert search.boxed_ends(pr, esc) == (True, False)
    r1 = search.plan(pr, esc)
    assert r1.success and r1.escape_expansions > 0 and "start boxed in" in r1.reason
    assert checker.check_path(sc, r1.path).ok


@pytest.mark.slow      # every default planner test checks its paths with the independent checker
def test_a_shot_is_refused_when_only_its_cusp_comes_too_close():
    """The jitted shot checks a word's segment ends as well as its uniform samples. An obstacle
    point that only the discs of the cover at a cusp come within the margin of (the cusp lies
    half-way between two uniform samples, whose discs clear the point with room to spare) makes
    the shot take another word or none; whatever it returns keeps the margin at its segment ends."""
    cfg = config_lib.load().planner
    veh, res, sub = motion.Vehicle(), 0.01, cfg.motion.substep_m
    rho = veh.min_turn_radius_m
    disc = motion.disc_cover(veh, cfg.motion)
    start, goal = np.array([12.0, 4.65, 0.0]), np.array([12.0, 7.0, 0.0])     # sideways: a cusp

    def shoot(obstacles):
        sc = world.Scenario(25.0, 15.0, tuple(obstacles), start, goal, resolution_m=res)
        pr = problem.prepare(sc, cfg)
        fn = analytic.make_shot(rho, veh.max_steer_rad, sub, cfg.search.analytic_paths,
                                cfg.search.analytic_max_m)
        k = analytic.ShotConsts(pr.prims, pr.grid, jnp.asarray(goal, jnp.float32),
                                jax.tree_util.tree_map(jnp.float32, cfg.costs), None)
        return analytic.unpack_shot(fn(k, jnp.asarray(start, jnp.float32), jnp.float32(0.0), jnp.float32(0.0)))

    def dense(out):
        poses, dirs, _ = reeds_shepp.sample_path(start, np.asarray(out.segments, np.float64),
                                                 np.asarray(out.kinds), rho, 0.001)
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(np.vstack([start, poses])[:, :2], axis=0).T))])
        return np.vstack([start, poses]), np.concatenate([[dirs[0]], dirs]), s

    free = shoot([])
    assert bool(free.found)
    poses, dirs, s = dense(free)
    i = int(np.flatnonzero(dirs[1:] != dirs[:-1])[0])             # the first cusp
    assert 0.35 < (s[i] / sub) % 1.0 < 0.65                       # half-way between two samples
    uniform = poses[[int(np.argmin(np.abs(s - v))) for v in np.arange(1, int(s[-1] / sub) + 1) * sub]]
    rot = lambda p: np.array([[math.cos(p[2]), -math.sin(p[2])], [math.sin(p[2]), math.cos(p[2])]])  # noqa: E731
    discs_at = lambda p: (p[:2, None] + rot(p) @ disc.centers_m.T).T                              # noqa: E731
    # the obstacle: 2 mm inside the margin of one of the cusp's discs, at the point (over its
    # discs and directions) that the uniform samples' discs clear best
    best = (-np.inf, None)
    for centre in discs_at(poses[i]):
        for ang in np.linspace(-math.pi, math.pi, 361):
            q_try = centre + (disc.radius_m + cfg.motion.margin_m - 0.002) * np.array([math.cos(ang), math.sin(ang)])
            if np.min(np.linalg.norm(discs_at(poses[i]) - q_try, axis=1)) < disc.radius_m + cfg.motion.margin_m - 0.0021:
                continue                 # another disc of the cusp pose is nearer: not its extreme
            gap = min(np.min(np.linalg.norm(discs_at(p) - q_try, axis=1)) for p in uniform) - disc.radius_m
            best = max(best, (gap, tuple(q_try)))
    clear, q = best[0], np.array(best[1])
    # every uniform sample passes the cover for sure (its pixel test has res/sqrt(2) of slack)
    assert clear >= cfg.motion.margin_m + 2 * res / math.sqrt(2) + 0.002, clear
    box = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * 0.002 + q
    out = shoot([box])
    # the word with that cusp is refused (checking only the uniform samples accepted it)
    assert not (bool(out.found) and np.allclose(np.asarray(out.segments), np.asarray(free.segments)))
    if bool(out.found):                          # another word: its discs keep the cover's clearance
        poses2, _, s2 = dense(out)
        ends = [int(np.argmin(np.abs(s2 - e))) for e in np.cumsum(np.abs(np.asarray(out.segments)))]
        got = min(np.min(np.linalg.norm(discs_at(p) - q, axis=1)) for p in poses2[ends]) - disc.radius_m
        assert got >= cfg.motion.margin_m - 1e-3, got


def test_cells_split_by_gear_only_when_asked():
    layout = problem.CellLayout(1.0, 10, 10, 72)
    split = dataclasses.replace(layout, gears=2)
    pose = np.array([[3.4, 5.6, 0.3]] * 3)
    gear = np.array([1.0, -1.0, 0.0])
    np.testing.assert_array_equal(layout.cell_of(pose, (0.0, 0.0), np, gear), layout.cell_of(pose, (0.0, 0.0)))
    fwd, rev, start = split.cell_of(pose, (0.0, 0.0), np, gear)
    assert fwd == start == 2 * layout.cell_of(pose[0], (0.0, 0.0)) and rev == fwd + 1
    assert split.n_cells == 2 * layout.n_cells
    cfg = config_lib.load(config_lib.level_config("extreme"))
    assert cfg.search.refine_gears and not config_lib.load().search.refine_gears
    sc = world.load_fixed_scenario(1)
    pr = search.prepare(sc, cfg.planner)
    assert pr.cells.gears == 1 and search.refined(pr, cfg.planner).cells.gears == 2


@pytest.mark.slow
def test_refined_cells_split_by_gear_find_the_reverse_into_a_parallel_slot():
    # held-out extreme sample 29: the car must drive past the slot and come back in reverse
    # through cells its forward run closed; with one cell per (x, y, heading) the refined search
    # exhausts its open list
    from nhastar_jax import evaluate
    exp = config_lib.load(config_lib.level_config("extreme"))
    sc = evaluate.heldout_scenario(29, exp)
    shared = dataclasses.replace(exp.planner, search=dataclasses.replace(exp.planner.search, refine_gears=False))
    fine = search.refined(search.prepare(sc, exp.planner), exp.planner)
    for cfg, gears in ((shared, 1), (exp.planner, 2)):
        pr = dataclasses.replace(fine, cells=dataclasses.replace(fine.cells, gears=gears), warmed=set())
        search.warmup(pr, cfg, None, True)
        r = search.run(pr, cfg, None, 0, None, 20000, 60.0, tight=True)
        if gears == 1:
            assert not r.success and r.reason == "open list exhausted"
        else:
            assert r.success and checker.check_path(sc, r.path).ok
            assert np.any(np.diff(r.path[:, 3]) != 0)                 # it does switch gear


def test_plan_reports_the_time_of_its_step_and_shot_calls(fixed_problems, config):
    """step_time_s and shot_time_s are measured parts of the search time (both positive when the
    search expanded nodes and tried shots), and evaluate.time_split turns rows into per-node
    figures that add up to the plan time."""
    from nhastar_jax import evaluate
    cfg, pr = config, fixed_problems[2]
    search.prewarm(pr, cfg, guided=False)
    r = search.plan(pr, cfg)
    assert r.success and r.expanded_nodes > 1 and r.analytic_attempts > 1
    assert 0 < r.step_time_s and 0 < r.shot_time_s
    assert r.step_time_s + r.shot_time_s < r.search_time_s <= r.time_s
    rows = [evaluate.run(pr, cfg), evaluate.run(pr, cfg)]
    split = evaluate.time_split(rows)
    assert split["expanded"] == 2 * r.expanded_nodes
    parts = split["step_us"] + split["shot_us"] + split["heuristic_us"] + split["inference_us"] + split["rest_us"]
    assert parts == pytest.approx(split["total_us"])
    assert split["inference_us"] == 0 and split["rest_us"] > 0
    assert split["shots_per_expansion"] == pytest.approx(r.analytic_attempts / r.expanded_nodes)
    assert evaluate.time_split([]) == {}


@pytest.mark.parametrize("tight", [False, True])
def test_fused_step_carries_the_shot_and_the_same_expansion(fixed_problems, config, tight):
    """The one-node step that also tries the analytic shot (called by the search for a node
    whose shot is due) returns the plain step's expansion bit for bit and the jitted shot's
    verdict."""
    pr = fixed_problems[2]
    hmap = search.holonomic_map(pr, config)
    k = search.consts(pr, config, hmap, tight=tight)
    plain = search.step_for(pr, config, False, tight)
    fused = search.step_for(pr, config, False, tight, fused=True)
    shoot = analytic.make_shot(pr.vehicle.min_turn_radius_m, *step.shot_spec(pr, config), tight)
    sk = analytic.ShotConsts(pr.prims, pr.grid, k.goal, k.costs, k.footprint)
    path = search.plan(pr, config).path
    rows = [(path[0, :3], 0.0, 0.0)] + [(path[i, :3], path[i, 3], 0.2) for i in range(5, len(path), 25)]
    n_act = int(pr.prims.steer.shape[0])
    found = 0
    for pose, d, steer in rows:
        node = search.pack_nodes(np.empty(5 + n_act, np.float32), pose, d, steer, np.zeros(n_act, np.float32))
        want = np.asarray(plain(k, node))
        verdict = np.asarray(shoot(sk, node[:3], node[3], node[4]))
        out = np.asarray(fused(k, node))
        chex.assert_shape(out, (n_act + step.shot_rows(), len(step.FIELDS)))
        np.testing.assert_array_equal(out[:n_act], want)
        np.testing.assert_array_equal(out[n_act:].ravel()[:analytic.PACKED_SHOT], verdict)
        found += bool(verdict[0] > 0.5)
    assert 0 < found < len(rows)            # both verdicts were compared


def test_start_refined_searches_the_refined_cells_first(fixed_problems, config):
    """SearchConfig.start_refined: the plan is the refined cells' search (exact test) alone,
    with no search in the unrefined cells before it; the path is valid; a config that asks
    for it without refine_cells is refused, naming the field."""
    pr = fixed_problems[2]
    cfg = dataclasses.replace(config, search=dataclasses.replace(config.search, start_refined=True))
    r = search.plan(pr, cfg)
    fine = search.refined(pr, cfg)
    assert fine.cells.xy_cell_m == config.search.xy_cell_m / 2
    assert r.success and r.reason == f"with {fine.cells.xy_cell_m:g} m cells and the exact footprint test: reached goal"
    assert checker.check_path(pr.scenario, r.path).ok
    s = cfg.search
    alone = search.run(fine, cfg, None, 0, None, s.max_expansions, s.time_limit_s, True)
    assert alone.success and (r.expanded_nodes, r.open_list_nodes) == (alone.expanded_nodes, alone.open_list_nodes)
    staged = search.plan(pr, config)
    assert staged.reason == "reached goal" and staged.expanded_nodes != r.expanded_nodes
    with pytest.raises(config_lib.ConfigError, match="start_refined"):
        config_lib.from_dict({"search": {"start_refined": True, "refine_cells": False}})


def test_the_stages_of_each_shipped_level():
    """The fallback policy of every shipped level as the list of stages a plan runs (each after
    the one before has failed with budget left: `on` "exhausted" when its search ran dry)."""
    from nhastar_jax import guidance
    from nhastar_jax.search.planner import Stage
    S, E = Stage, lambda **kw: Stage("escape", **kw)                           # noqa: E731
    want = {
        "paper": ([S("search"), S("search", True, on="exhausted"), E(on="exhausted")],
                  [S("search", False, True), S("search", False, on="exhausted", fallback=True),
                   S("search", True, on="exhausted"), E(guided=True, on="exhausted")]),
        "complex": ([S("search"), S("search", True, on="exhausted"), E(on="exhausted")],
                    [S("search", False, True), S("search", True, True, True, on="exhausted"),
                     S("search", True, on="exhausted", fallback=True), E(guided=True, on="exhausted")]),
        "extreme": ([S("search", True), E(on="exhausted")],
                    [S("search", True, True), E(guided=True, on="exhausted"),
                     S("search", True, on="failed", fallback=True)]),
    }
    for level, (conventional, guided) in want.items():
        exp = config_lib.load(config_lib.level_config(level))
        knobs = guidance.load_guide(guidance.checkpoint_for(level), level=exp.level).cfg
        g = search.Guidance(dmap=None, **guidance.search_knobs(knobs))
        assert search.stages(exp.planner, None) == conventional, level
        assert search.stages(exp.planner, g) == guided, level
        # without the fallback: the guided stages only
        assert all(st.guided for st in search.stages(exp.planner, g, fallback=False))


def test_gear_switches_count_the_path_s_motions_only():
    """Row 0 of a path is the start pose, which no motion reached: its direction is a label, so a
    path that starts in reverse has no switch there (the count is of the motions' changes)."""
    rows = lambda dirs: np.array([[0.1 * i, 0.0, 0.0, d] for i, d in enumerate(dirs)])  # noqa: E731
    assert search.gear_switches(rows([1, -1, -1, 1])) == 1
    assert search.gear_switches(rows([-1, -1, -1, 1, 1, -1])) == 2
    assert search.gear_switches(rows([1, 1])) == 0
    sc = world.load_fixed_scenario(2)
    cfg = config_lib.load()
    r = search.plan(search.prepare(sc, cfg.planner), cfg.planner)
    assert r.success and r.gear_switches == int(np.count_nonzero(np.diff(r.path[1:, 3])))


def test_tpcap_counts_must_be_whole_and_the_ends_on_the_map(tmp_path):
    """A fractional obstacle or vertex count is refused, not truncated; start and goal too far
    apart for the clipped map are refused, not cut off."""
    cases = {"n.csv": ("0,0,0,5,0,0,1.5,4," + "2,2,3,2,3,3,2,3", "value 7 (the obstacle count) must be a whole"),
             "v.csv": ("0,0,0,5,0,0,1,4.9," + "2,2,3,2,3,3,2,3", "value 8 (the vertex count of obstacle 1)"),
             "far.csv": ("0,0,0,500,0,0,1,4," + "2,2,3,2,3,3,2,3", "which leaves the start off it")}
    for name, (text, needle) in cases.items():
        p = tmp_path / name
        p.write_text(text)
        with pytest.raises(world.ScenarioError, match=re.escape(needle)):
            tpcap.load_tpcap(p)


def test_a_lot_in_map_frame_coordinates_plans_the_same_relative_path(config):
    """Scenario 1 moved by 1e5 m and 1e7 m (origin and every coordinate, as a map-frame stack
    hands it over) plans in a frame moved to its corner: the same search, the path in the
    file's frame, the same relative path, and the checker accepts it there."""
    sc = world.load_fixed_scenario(1)
    base = search.plan(search.prepare(sc, config), config)
    for d in (1e5, 1e7):
        far = dataclasses.replace(sc, origin=(d, d), start=sc.start + [d, d, 0], goal=sc.goal + [d, d, 0],
                                  obstacles=tuple(np.asarray(p) + d for p in sc.obstacles))
        pr = search.prepare(far, config)
        assert pr.offset == (d, d) and pr.query is far
        r = search.plan(pr, config)
        assert r.success and r.expanded_nodes == base.expanded_nodes and r.cost == pytest.approx(base.cost, abs=1e-6)
        np.testing.assert_allclose(r.path[:, :2] - d, base.path[:, :2], atol=1e-6)
        np.testing.assert_allclose(r.path[:, 2:], base.path[:, 2:], atol=1e-9)
        assert checker.check_path(far, r.path).ok


def test_a_kept_arc_is_cleared_whole_by_one_test_never_a_mix():
    """Each collision test covers the motion between two checked sub-poses only where it passed
    both (search/step.py): every kept successor of the tight step, full arc or short prefix,
    has all its sub-poses cleared by the disc cover or all by the exact test, checked here
    sub-pose by sub-pose with both tests called apart, on nodes of an `extreme` lot near its
    obstacles."""
    from nhastar_jax import collision, exact, levels
    exp = config_lib.load(config_lib.level_config("extreme"))
    cfg = exp.planner
    pr = problem.prepare(levels.sample(np.random.default_rng([11, 2]), exp, pose_ok=problem.make_pose_check(cfg)), cfg)
    rng = np.random.default_rng(0)
    sc, (h, w) = pr.scenario, pr.grid.free.shape
    cand = np.c_[rng.uniform(sc.origin[0], sc.origin[0] + w * sc.resolution_m, 3000),
                 rng.uniform(sc.origin[1], sc.origin[1] + h * sc.resolution_m, 3000),
                 rng.uniform(-np.pi, np.pi, 3000)].astype(np.float32)
    ok = np.asarray(exact.poses_clear(pr.footprint, jnp.asarray(cand)))
    nodes = cand[ok][:60]
    n_act, n_sub = pr.prims.local_poses.shape[:2]
    mixed_would_pass = kept = 0
    for pose in nodes:
        e = step.expand(pr, cfg, step.NodeInput(pose, 1.0, 0.0, np.zeros(n_act, np.float32)), tight=True)
        sub = np.asarray(collision.poses_to_world(jnp.asarray(pose), pr.prims.local_poses))      # (A, K, 3)
        cover = np.asarray(collision.poses_free(pr.prims, pr.grid, jnp.asarray(sub.reshape(-1, 3)))).reshape(n_act, n_sub)
        ex = np.asarray(exact.poses_clear(pr.footprint, jnp.asarray(sub))).reshape(n_act, n_sub)
        for a in np.flatnonzero(e.keep):
            n = int(round(float(e.length[a]) / (float(pr.prims.step_m) / n_sub)))
            kept += 1
            assert cover[a, :n].all() or ex[a, :n].all(), (pose, a, n)
        # what a per-sub-pose mix of the two would have kept on top (the property is not empty)
        mix = np.cumprod(cover | ex, axis=1).sum(1)
        one = np.maximum(np.cumprod(cover, axis=1).sum(1), np.cumprod(ex, axis=1).sum(1))
        mixed_would_pass += int(np.sum(mix > one))
    assert kept > 100
    print(f"kept {kept}; arcs a mix of the tests would have lengthened: {mixed_would_pass}")
