"""Algorithm 2's pruning rule, the fallback, determinism, and the shipped model's guidance."""
import dataclasses
import math
import os
import time

import jax.numpy as jnp
import numpy as np
import pytest

from nhastar_jax import checker, checkpoint, guidance, levels, search, world
from nhastar_jax.search import escaping, frontier, pruning
from nhastar_jax.search import planner as stages_mod
from nhastar_jax import config as config_lib

SHIPPED = guidance.DEFAULT_CHECKPOINT


def test_prune_mask_in_isolation():
    dmap = np.zeros((150, 250), np.float32)
    dmap[:, 125:] = 0.9                                  # right half of the lot is "on the map"
    xy = jnp.array([[5.0, 5.0], [20.0, 5.0], [12.45, 7.0], [12.55, 7.0]])
    u = jnp.array([0.1, 0.1, 0.99, 0.5])
    p1 = pruning.prune_mask(jnp.asarray(dmap), jnp.zeros(2), 0.1, xy, 0.5, 1.0, u)
    np.testing.assert_array_equal(np.asarray(p1), [True, False, True, False])
    p0 = pruning.prune_mask(jnp.asarray(dmap), jnp.zeros(2), 0.1, xy, 0.5, 0.0, u)
    assert not np.asarray(p0).any()
    # p = 0.8: only draws below p prune, as in Algorithm 2's Rand() > 0.2
    p8 = pruning.prune_mask(jnp.asarray(dmap), jnp.zeros(2), 0.1, xy, 0.5, 0.8, u)
    np.testing.assert_array_equal(np.asarray(p8), [True, False, False, False])


def _half_map(x_m=12.5):
    dmap = np.zeros((150, 250), np.float32)
    dmap[:, int(round(x_m / 0.1)):] = 1.0                # high for x >= x_m, low below
    return dmap


def test_step_prunes_exactly_the_low_successors(fixed_problems, config):
    pr = fixed_problems[1]
    node = search.NodeInput(np.array([12.4, 5.5, 0.3]), 1.0, 0.0, np.full(18, 0.5, np.float32))
    for prob, expect_pruning in ((1.0, True), (0.4, False)):   # a draw of 0.5 prunes iff 0.5 < p
        g = guidance.Guidance(dmap=_half_map(), threshold=0.5, prob=prob)
        e = search.expand(pr, config, node, g)
        low = e.pose[:, 0] < 12.5
        valid = e.keep | e.pruned
        assert (valid & low).any() and (valid & ~low).any()        # free successors on both sides
        np.testing.assert_array_equal(e.pruned, valid & low if expect_pruning else np.zeros(18, bool))
        np.testing.assert_array_equal(e.keep, valid & ~low if expect_pruning else valid)


def test_the_heuristic_boost_defers_only_the_low_successors_pruning_kept(fixed_problems, config):
    pr = fixed_problems[1]
    node = search.NodeInput(np.array([12.4, 5.5, 0.3]), 1.0, 0.0, np.full(18, 0.5, np.float32))
    plain = guidance.Guidance(dmap=_half_map(), threshold=0.5, prob=0.4)       # a draw of 0.5 keeps all
    boosted = dataclasses.replace(plain, heuristic_boost=2.0)
    e0, e2, e4 = (search.expand(pr, config, node, g)
                  for g in (plain, boosted, dataclasses.replace(plain, heuristic_boost=4.0)))
    low = e0.pose[:, 0] < 12.5
    kept_low, kept_high = e0.keep & low, e0.keep & ~low
    assert kept_low.any() and kept_high.any()
    np.testing.assert_array_equal(e2.keep, e0.keep)                      # kept, not pruned
    np.testing.assert_array_equal(e2.f_h[kept_high], e0.f_h[kept_high])   # the high ones untouched
    # the low ones are searched later, the more so the larger the boost
    assert np.all(e0.f_h[kept_low] < e2.f_h[kept_low]) and np.all(e2.f_h[kept_low] < e4.f_h[kept_low])
    fp = search.plan(pr, config, guidance=boosted)
    assert fp.success and checker.check_path(pr.scenario, fp.path).ok
    with pytest.raises(config_lib.ConfigError, match="x.json: guidance: field 'heuristic_boost' must be >= 0"):
        config_lib.from_dict({"guidance": {"heuristic_boost": -1.0}}, "x.json")


def test_the_ridge_boost_defers_the_kept_high_successors_by_their_distance_below_one(fixed_problems, config):
    """GuidanceConfig.ridge_boost r: a successor at or above tau gets w h (1 + r (1 - v)), v its
    map value; the low ones keep the heuristic boost alone, and an unguided stage (tau 0)
    ignores the map."""
    pr = fixed_problems[1]
    node = search.NodeInput(np.array([12.4, 5.5, 0.3]), 1.0, 0.0, np.full(18, 0.5, np.float32))
    ramp = _half_map()
    ramp[:, 125:] = np.random.default_rng(0).uniform(0.5, 1.0, ramp[:, 125:].shape)   # above tau, varied
    plain = guidance.Guidance(dmap=ramp, threshold=0.5, prob=0.4, heuristic_boost=2.0)
    ridged = dataclasses.replace(plain, ridge_boost=3.0)
    run = lambda g, **kw: search.expand(pr, config, node, g, **kw)   # noqa: E731
    e0, e3 = (run(g) for g in (plain, ridged))
    v = np.asarray(pruning.map_values(jnp.asarray(ramp), pr.grid.origin_xy, pr.grid.resolution_m,
                                     jnp.asarray(e0.pose[:, :2], jnp.float32)))
    low = v < 0.5
    high = e0.keep & ~low
    assert (e0.keep & low).any() and high.any() and np.ptp(v[high]) > 0.2   # values vary above tau
    np.testing.assert_array_equal(e3.keep, e0.keep)
    np.testing.assert_array_equal(e3.f_h[low], e0.f_h[low])              # below tau: the heuristic boost alone
    # above tau the lower the map value, the later: the factor falls as v rises, and is ~1 on the ridge
    factor = e3.f_h[high] / e0.f_h[high]
    by_value = np.argsort(v[high])
    assert np.all(factor >= 1.0) and np.all(np.diff(factor[by_value]) <= 1e-6)
    assert factor[by_value][0] > factor[by_value][-1] + 0.3
    unguided = run(dataclasses.replace(plain, threshold=0.0))
    resumed = run(ridged, rule=pruning.unguided(pruning.rule_for(ridged, ridged.dmap)))
    np.testing.assert_array_equal(resumed.keep, unguided.keep)
    np.testing.assert_allclose(resumed.f_h, unguided.f_h, rtol=1e-6)
    assert not np.allclose(e3.f_h[high], unguided.f_h[high])
    fp = search.plan(pr, config, guidance=ridged)
    assert fp.success and checker.check_path(pr.scenario, fp.path).ok
    with pytest.raises(config_lib.ConfigError, match="x.json: guidance: field 'ridge_boost' must be >= 0"):
        config_lib.from_dict({"guidance": {"ridge_boost": -1.0}}, "x.json")


def test_keep_best_keeps_the_highest_rated_successor_only_where_pruning_would_take_them_all(fixed_problems, config):
    """GuidanceConfig.keep_best: with every successor below tau and p = 1, Algorithm 2 prunes
    all of a node's successors; keep_best keeps the one of highest map value (and only it),
    and changes nothing at a node that keeps some successor anyway."""
    pr = fixed_problems[1]
    node = search.NodeInput(np.array([12.4, 5.5, 0.3]), 1.0, 0.0, np.zeros(18, np.float32))
    ramp = np.tile(np.linspace(0.0, 0.4, 250, dtype=np.float32), (150, 1))     # all below 0.5, rising with x
    run = lambda g: search.expand(pr, config, node, g)   # noqa: E731
    plain = guidance.Guidance(dmap=ramp, threshold=0.5, prob=1.0)
    e0, e1 = run(plain), run(dataclasses.replace(plain, keep_best=True))
    assert not e0.keep.any() and e0.pruned.sum() >= 2
    assert e1.keep.sum() == 1 and e1.pruned.sum() == e0.pruned.sum() - 1
    kept = int(np.flatnonzero(e1.keep)[0])
    values = np.asarray(pruning.map_values(jnp.asarray(ramp), jnp.zeros(2), 0.1, jnp.asarray(e0.pose[:, :2])))
    assert e0.pruned[kept] and values[kept] == values[e0.pruned].max() > values[e0.pruned].min()
    half = guidance.Guidance(dmap=_half_map(), threshold=0.5, prob=1.0)        # some kept: no change
    h0, h1 = run(half), run(dataclasses.replace(half, keep_best=True))
    assert h0.keep.any() and h0.pruned.any()
    np.testing.assert_array_equal(h1.keep, h0.keep)
    np.testing.assert_array_equal(h1.pruned, h0.pruned)
    # a map that prunes everything: Algorithm 2 runs dry at the start's expansion; keep_best
    # goes on from every node it expands (one successor each, where the map is highest)
    zero = guidance.Guidance(dmap=np.zeros((150, 250), np.float32), threshold=0.5, prob=1.0)
    r0 = search.plan(pr, config, guidance=zero, fallback=False)
    r1 = search.plan(pr, config, guidance=dataclasses.replace(plain, keep_best=True), fallback=False)
    assert not r0.success and r0.expanded_nodes <= 2              # the start (once per cell size)
    assert r1.expanded_nodes > 2 * r0.expanded_nodes
    r = search.plan(pr, config, guidance=dataclasses.replace(plain, keep_best=True))
    assert r.success and checker.check_path(pr.scenario, r.path).ok


def test_area_sets_tau_per_map_from_its_own_quantile(fixed_problems, config):
    ramp = np.tile(np.linspace(0.0, 1.0, 250, dtype=np.float32), (150, 1))   # value = x / 24.9 m
    tau = pruning.area_threshold(ramp, 0.3)
    assert abs(np.mean(ramp > tau) - 0.3) < 0.01 and 0.69 < tau < 0.71
    assert pruning.area_threshold(np.ones((150, 250), np.float32), 0.3) == 1.0     # prunes nothing
    pr = fixed_problems[2]
    by_area = search.plan(pr, config, guidance=guidance.Guidance(dmap=ramp, threshold=0.05, prob=1.0, area=0.3))
    by_tau = search.plan(pr, config, guidance=guidance.Guidance(dmap=ramp, threshold=tau, prob=1.0))
    assert by_area.pruned_successors > 0 and by_area.pruned_successors == by_tau.pruned_successors
    np.testing.assert_array_equal(by_area.path, by_tau.path)
    with pytest.raises(config_lib.ConfigError, match="guidance: field 'area' must lie in"):
        config_lib.from_dict({"guidance": {"area": 1.0}}, "x.json")


def test_guided_search_expands_only_high_cells_at_p1(fixed_problems, config):
    pr = fixed_problems[2]                               # starts at x = 20 m heading 170 deg
    g = guidance.Guidance(dmap=_half_map(18.5), threshold=0.5, prob=1.0)
    r = search.plan(pr, config, guidance=g, fallback=False)
    assert r.pruned_successors > 0 and r.expanded_nodes > 1
    assert np.all(r.expanded_xy[1:, 0] >= 18.5)       # every node after the start is on the high side
    ones = guidance.Guidance(dmap=np.ones((150, 250), np.float32), threshold=0.5, prob=1.0)
    r1, base = search.plan(pr, config, guidance=ones), search.plan(pr, config)
    assert r1.pruned_successors == 0 and r1.open_list_nodes == base.open_list_nodes
    np.testing.assert_array_equal(r1.path, base.path)


def test_fallback_when_guidance_blocks_everything(fixed_problems, config):
    pr = fixed_problems[4]
    block = guidance.Guidance(dmap=np.zeros((150, 250), np.float32), threshold=0.5, prob=1.0,
                            inference_time_s=0.01)
    once = dataclasses.replace(config, search=dataclasses.replace(config.search, refine_cells=False))
    no_fb = search.plan(pr, once, guidance=block, fallback=False)
    assert not no_fb.success and no_fb.reason == "open list exhausted"
    assert no_fb.pruned_successors > 0
    r = search.plan(pr, config, guidance=block)
    assert r.success and r.fallback and "open list exhausted; then unguided: reached goal" in r.reason
    base = search.plan(pr, config)
    assert r.expanded_nodes == base.expanded_nodes + no_fb.expanded_nodes
    assert r.time_s >= r.inference_time_s == pytest.approx(0.01)
    assert checker.check_path(pr.scenario, r.path).ok


def test_a_resumed_fallback_goes_on_in_the_guided_tree(fixed_problems, config):
    """resume_fallback: where the guided search exhausts its open list, the successors it pruned
    are pushed back and the search goes on unguided. With every successor pruned at the start,
    that is the unguided search minus its first expansion (the start's, already made): the same
    path, one expansion fewer than restarting, which repeats it."""
    pr = fixed_problems[4]
    block = guidance.Guidance(dmap=np.zeros((150, 250), np.float32), threshold=0.5, prob=1.0,
                              inference_time_s=0.01)
    restart = search.plan(pr, config, guidance=block)
    resumed = search.plan(pr, config, guidance=dataclasses.replace(block, resume_fallback=True))
    base = search.plan(pr, config)
    assert resumed.success and resumed.fallback and "pruned successors restored" in resumed.reason
    np.testing.assert_array_equal(resumed.path, base.path)
    assert resumed.expanded_nodes == base.expanded_nodes == restart.expanded_nodes - 1
    assert resumed.pruned_successors == restart.pruned_successors > 0
    assert checker.check_path(pr.scenario, resumed.path).ok
    # without fallback nothing is restored
    off = search.plan(pr, config, guidance=dataclasses.replace(block, resume_fallback=True), fallback=False)
    assert not off.success and not off.fallback


def test_a_resumed_search_that_exhausts_is_followed_by_a_fresh_unguided_one(fixed_problems, config, monkeypatch):
    """A resumed search keeps the cells its guided part closed, so it can run dry where a fresh
    unguided search would not (7 of 200 held-out extreme samples did): plan then runs that
    search too, with what is left of the budget; a resumed search that ran out of budget does not."""
    pr = fixed_problems[4]
    g = guidance.Guidance(dmap=np.zeros((150, 250), np.float32), threshold=0.5, prob=1.0,
                          inference_time_s=0.0, resume_fallback=True)
    once = dataclasses.replace(config, search=dataclasses.replace(config.search, refine_cells=False))
    real, calls = stages_mod.search, []

    def fake_first(problem, cfg, guide, *args):
        calls.append(guide is not None)
        r = real(problem, cfg, guide, *args)
        if guide is not None:              # as if the resumed search had run dry (or out of budget)
            r.success, r.fallback, r.reason = False, True, why
        return r
    monkeypatch.setattr(stages_mod, "search", fake_first)
    for why, restarts in (("guided search failed (open list exhausted); unguided from its tree "
                           "(3 pruned successors restored): open list exhausted", True),
                          ("guided search failed (open list exhausted); unguided from its tree "
                           "(3 pruned successors restored): time limit reached (20 s)", False)):
        calls.clear()
        r = search.plan(pr, once, guidance=g)
        assert calls == ([True, False] if restarts else [True])
        assert r.fallback and r.success == restarts
        if restarts:
            assert r.reason.endswith("unguided: reached goal") and checker.check_path(pr.scenario, r.path).ok


@pytest.mark.parametrize("start_refined", [False, True])
def test_escape_first_orders_the_stages_after_the_last_guided_search(fixed_problems, config, monkeypatch,
                                                                      start_refined):
    """GuidanceConfig.escape_first, the order of the stages alone, with stand-in searches
    (tests/test_escape.py plans it for real on an extreme lot, -m slow): where the guided
    0.5 m search runs dry and an end has no room, the escape comes before the unguided search;
    a successful escape ends the plan there, a failed one is followed by the unguided search
    and not tried again. Without it, the unguided search comes first (and, where it solves
    the lot, there is no escape). With SearchConfig.start_refined the guided search in the
    unrefined cells is left out and nothing else changes; the escape still starts from the
    unrefined problem (its inner plan refines the cells itself)."""
    pr = fixed_problems[4]
    block = guidance.Guidance(dmap=np.zeros((150, 250), np.float32), threshold=0.5, prob=1.0,
                              inference_time_s=0.0, refine_guided=True)
    cfg = dataclasses.replace(config, escape=dataclasses.replace(config.escape, enabled=True,
                                                                  after_exhausted=True),
                              search=dataclasses.replace(config.search, start_refined=start_refined))
    calls = []

    def result(ok, reason):
        return search.PlanResult(success=ok, reason=reason, path=np.zeros((0, 4)), path_length_m=0.0,
                                 gear_switches=0, cost=1.0 if ok else math.inf, expanded_nodes=5,
                                 open_list_nodes=9, analytic_attempts=1, time_s=0.01,
                                 heuristic_time_s=0.0, search_time_s=0.01, inference_time_s=None)

    def stand_in_search(problem, c, guide, *args):
        # the guided searches run dry; the unguided one solves the lot
        calls.append(("guided" if guide is not None else "unguided", problem.cells.xy_cell_m))
        return result(guide is None, "reached goal" if guide is None else "open list exhausted")

    def stand_in_escaping(plan_fn, problem, c, guide, seed, fallback, order, ends=None, first=None):
        calls.append(("escape", ends))
        assert problem.cells.xy_cell_m == coarse
        return escaping._joined(first, result(escaped, "reached goal" if escaped else "escaping it failed"))
    monkeypatch.setattr(stages_mod, "warmup", lambda *a, **k: None)
    monkeypatch.setattr(stages_mod, "search", stand_in_search)
    monkeypatch.setattr(escaping, "plan_escaping", stand_in_escaping)
    monkeypatch.setattr(stages_mod.escape, "has_room", lambda problem, pose: pose is not problem.scenario.goal)
    coarse, fine = cfg.search.xy_cell_m, search.refined(pr, cfg).cells.xy_cell_m
    guided = [("guided", fine)] if start_refined else [("guided", coarse), ("guided", fine)]
    for first, escaped, stages in (
            (True, True, guided + [("escape", (False, True))]),
            (True, False, guided + [("escape", (False, True)), ("unguided", fine)]),
            (False, None, guided + [("unguided", fine)]),
            (None, None, [("unguided", fine if start_refined else coarse)])):
        calls.clear()
        g = None if first is None else dataclasses.replace(block, escape_first=first)
        r = search.plan(pr, cfg, guidance=g)
        assert calls == stages, (first, escaped, calls)
        assert r.success and r.fallback == (g is not None and stages[-1][0] == "unguided")
        # every stage's expansions and time are the plan's (5 and 0.01 s each)
        assert r.expanded_nodes == 5 * len(stages) and r.time_s == pytest.approx(0.01 * len(stages))
        if escaped is False:
            assert r.reason.endswith("escaping: escaping it failed; then unguided with 1 m cells and the exact "
                                     "footprint test: reached goal"), r.reason


def test_fallback_gets_no_budget_beyond_the_conventional_planners(fixed_problems, config):
    """An inference that took most of the time limit leaves the fallback only the rest."""
    pr = fixed_problems[4]
    base = search.plan(pr, config)
    limit = 0.5
    tight = dataclasses.replace(config, search=dataclasses.replace(
        config.search, time_limit_s=limit, refine_cells=False))
    slow = guidance.Guidance(dmap=np.zeros((150, 250), np.float32), threshold=0.5, prob=1.0,
                             inference_time_s=limit - 1e-4)
    r = search.plan(pr, tight, guidance=slow)
    assert base.success and not r.success and r.fallback
    assert "time limit reached" in r.reason
    assert r.time_s <= limit + 0.05                      # inference + both searches within budget


def test_overlapped_inference_is_timed_from_the_query(fixed_problems, config):
    """A pending map when the search starts (t_query set): the plan reports the wall time from
    the query, makes the map at its first pruning expansion, and prunes exactly as with a ready map."""
    pr = fixed_problems[2]
    search.prewarm(pr, config, guided=True)
    ready = guidance.Guidance(dmap=_half_map(18.5), threshold=0.5, prob=1.0)
    ref = search.plan(pr, config, guidance=ready, fallback=False)
    assert ref.expanded_nodes > 1

    def slow_inference():
        time.sleep(0.08)
        return _half_map(18.5)
    t_query = time.perf_counter()
    pending = guidance.Guidance(dmap=search.PendingMap(slow_inference), threshold=0.5, prob=1.0,
                                inference_time_s=None, t_query=t_query)
    r = search.plan(pr, config, guidance=pending, fallback=False)
    wall = time.perf_counter() - t_query
    assert r.time_s == pytest.approx(wall, abs=0.01) and r.time_s >= 0.08
    assert r.inference_wait_s > 0 and r.inference_time_s >= 0.08 - 0.01
    assert r.open_list_nodes == ref.open_list_nodes and r.pruned_successors == ref.pruned_successors
    np.testing.assert_array_equal(r.path, ref.path)


def test_a_query_the_start_shot_solves_never_waits_for_the_map(config):
    sc = world.load_fixed_scenario(1)
    near = dataclasses.replace(sc, start=sc.goal + np.array([0.0, -6.0, 0.0]))   # straight below the slot
    pr = search.prepare(near, config)
    search.prewarm(pr, config, guided=True)
    assert search.plan(pr, config).expanded_nodes == 1
    fut = search.PendingMap(lambda: (time.sleep(0.3), _half_map())[1])
    r = search.plan(pr, config, guidance=guidance.Guidance(dmap=fut, threshold=0.5, prob=1.0, inference_time_s=None,
                                                           t_query=time.perf_counter()))
    assert not fut.done()
    assert r.success and r.expanded_nodes == 1 and r.inference_wait_s == 0.0 and r.time_s < 0.3


def test_inline_map_searches_as_a_ready_map_with_every_knob(fixed_problems, config):
    """An inline map reuses the constants its start's shot ran with (the map of ones') with
    the map swapped in: with p < 1, the heuristic and ridge boosts and a fixed tau the search
    is the one a ready map gives (same draws, nodes, pruning and path)."""
    pr = fixed_problems[2]
    search.prewarm(pr, config, guided=True)
    knobs = dict(threshold=0.5, prob=0.8, heuristic_boost=1.0, ridge_boost=0.5)
    ref = search.plan(pr, config, guidance=guidance.Guidance(dmap=_half_map(18.5), **knobs), seed=3,
                      fallback=False)
    r = search.plan(pr, config, guidance=guidance.Guidance(dmap=search.PendingMap(lambda: _half_map(18.5)),
                                                           inference_time_s=None, t_query=time.perf_counter(),
                                                           **knobs), seed=3, fallback=False)
    assert r.pruned_successors > 0 and r.success and checker.check_path(pr.scenario, r.path).ok
    assert (r.expanded_nodes, r.open_list_nodes, r.pruned_successors) == \
        (ref.expanded_nodes, ref.open_list_nodes, ref.pruned_successors)
    np.testing.assert_array_equal(r.path, ref.path)


def test_inline_inference_runs_once_when_the_search_first_prunes(fixed_problems, config):
    """A pending map is made on the search's thread at its first pruning expansion, once; the plan is timed from the query and prunes as with a ready map;
    a query the start's shot solves never makes it."""
    pr = fixed_problems[2]
    search.prewarm(pr, config, guided=True)
    ref = search.plan(pr, config, guidance=guidance.Guidance(dmap=_half_map(18.5), threshold=0.5, prob=1.0),
                      fallback=False)
    calls = []

    def make():
        calls.append(1)
        time.sleep(0.05)
        return _half_map(18.5)
    t_query = time.perf_counter()
    r = search.plan(pr, config, guidance=guidance.Guidance(dmap=search.PendingMap(make), threshold=0.5,
                                                           prob=1.0, inference_time_s=None, t_query=t_query),
                    fallback=False)
    wall = time.perf_counter() - t_query
    assert calls == [1] and r.time_s == pytest.approx(wall, abs=0.01) and r.inference_time_s >= 0.05
    assert r.open_list_nodes == ref.open_list_nodes and r.pruned_successors == ref.pruned_successors
    np.testing.assert_array_equal(r.path, ref.path)
    sc = world.load_fixed_scenario(1)
    near = search.prepare(dataclasses.replace(sc, start=sc.goal + np.array([0.0, -6.0, 0.0])), config)
    search.prewarm(near, config, guided=True)
    calls.clear()
    r = search.plan(near, config, guidance=guidance.Guidance(dmap=search.PendingMap(make), threshold=0.5,
                                                             prob=1.0, inference_time_s=None,
                                                             t_query=time.perf_counter()))
    assert r.success and r.expanded_nodes == 1 and calls == []


def test_the_search_s_block_draws_are_the_per_node_draws():
    """frontier.Draws hands out the rows of blocks it draws; they are the values one
    rng.random(n) per node gives, in order, across block boundaries (64, then 128 rows)."""
    b = np.random.default_rng(11)
    draws = frontier.Draws(11, 18)
    got = np.stack([draws().copy() for _ in range(300)])
    want = np.stack([b.random(18, dtype=np.float32) for _ in range(300)])
    np.testing.assert_array_equal(got, want)


def test_random_pruning_is_deterministic_per_seed(fixed_problems, config):
    pr = fixed_problems[2]
    half = np.zeros((150, 250), np.float32)
    g = guidance.Guidance(dmap=half, threshold=0.5, prob=0.5)
    a = search.plan(pr, config, guidance=g, seed=3)
    b = search.plan(pr, config, guidance=g, seed=3)
    np.testing.assert_array_equal(a.path, b.path)
    assert a.pruned_successors == b.pruned_successors
    others = [search.plan(pr, config, guidance=g, seed=s) for s in (4, 5)]     # the seed is used
    assert any((o.pruned_successors, o.expanded_nodes) != (a.pruned_successors, a.expanded_nodes) for o in others)


needs_model = pytest.mark.skipif(not os.path.isdir(SHIPPED), reason="no shipped checkpoint")


@needs_model
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_neural_planner_paths_pass_the_checker(n, fixed_problems, config):
    guide = guidance.load_guide()
    pr = fixed_problems[n]
    g = guide.guidance_for(pr.scenario, seed=0, problem=pr)
    assert g is not None and g.dmap.shape == (150, 250) and g.inference_time_s > 0
    # the condition image from map building's raster is the one rasterised from scratch
    np.testing.assert_array_equal(world.condition_image(pr.scenario, pr.occupancy),
                                  world.condition_image(pr.scenario))
    assert 0.0 <= g.dmap.min() and g.dmap.max() <= 1.0
    r = search.plan(pr, config, guidance=g, seed=0)
    assert r.success
    assert checker.check_path(pr.scenario, r.path).ok
    assert r.time_s >= r.inference_time_s > 0


@needs_model
def test_guidance_unavailable_for_other_map_sizes():
    guide = guidance.load_guide()
    sc = world.load_fixed_scenario(1)
    big = dataclasses.replace(sc, width_m=30.0)
    assert guide.guidance_for(big) is None


@needs_model
def test_a_model_refuses_a_level_it_was_not_trained_for():
    """The paper-lot model on the paper level guides; told the caller plans on another level
    (or another config of its own), it says which and the query plans unguided."""
    sc = world.load_fixed_scenario(1)
    paper = config_lib.load()
    assert guidance.load_guide(level=paper.level).why_unsupported(sc) is None
    extreme = config_lib.load(config_lib.level_config("extreme")).level
    guide = guidance.load_guide(level=extreme)
    assert guide.why_unsupported(sc) == "the model was trained for the paper level, not extreme"
    assert guide.guidance_for(sc) is None
    other = dataclasses.replace(paper.level, width_m=30.0)
    assert "another config of it" in guidance.load_guide(level=other).why_unsupported(sc)
    assert guidance.checkpoint_for("paper") == guidance.DEFAULT_CHECKPOINT


LEVEL_MODEL = os.path.join(os.path.dirname(SHIPPED), "cvae_extreme")
COMPLEX_MODEL = os.path.join(os.path.dirname(SHIPPED), "cvae_complex")


@pytest.mark.skipif(not os.path.isdir(COMPLEX_MODEL), reason="no shipped complex-level checkpoint")
def test_the_complex_level_model_is_picked_for_its_level_and_refuses_the_others():
    exp = config_lib.load(config_lib.level_config("complex"))
    assert guidance.checkpoint_for("complex") == COMPLEX_MODEL
    guide = guidance.load_guide(COMPLEX_MODEL, level=exp.level)
    assert guide.experiment.level == exp.level and guide.experiment.train.target_sigma_m == 0.25
    assert guide.experiment.train.target == exp.train.target == "union"     # the shipped recipe
    sc = levels.sample(np.random.default_rng([21, 0]), exp)
    assert guide.why_unsupported(sc) is None
    extreme = config_lib.load(config_lib.level_config("extreme"))
    assert "trained for the complex level, not extreme" in guidance.load_guide(
        COMPLEX_MODEL, level=extreme.level).why_unsupported(sc)
    assert "trained for the extreme level, not complex" in guidance.load_guide(
        LEVEL_MODEL, level=exp.level).why_unsupported(sc)


@pytest.mark.skipif(not os.path.isdir(LEVEL_MODEL), reason="no shipped extreme-level checkpoint")
@pytest.mark.slow
def test_the_extreme_level_model_guides_its_level_and_refuses_the_paper_lot(tmp_path):
    from nhastar_jax import evaluate, problem
    exp = config_lib.load(config_lib.level_config("extreme"))
    assert guidance.checkpoint_for("extreme") == LEVEL_MODEL
    guide = guidance.load_guide(LEVEL_MODEL, level=exp.level)
    assert guide.experiment.level == exp.level and guide.experiment.vehicle == exp.vehicle
    # held-out sample 1: guided without a fallback (sample 0 falls back, 7460 expansions, ~6 s)
    sc = evaluate.heldout_scenario(1, exp, problem.make_pose_check(exp.planner))
    pr = problem.prepare(sc, exp.planner)
    g = guide.guidance_for(sc, seed=0, problem=pr)
    assert g is not None and g.dmap.shape == (150, 250)
    assert g.refine_guided and guide.cfg.refine_guided     # the level's knob, stored with the tuned ones
    r = search.plan(pr, exp.planner, guidance=g, seed=0)
    assert r.success and checker.check_path(sc, r.path).ok
    paper = config_lib.load()
    assert "trained for the extreme level, not paper" in guidance.load_guide(
        LEVEL_MODEL, level=paper.level).why_unsupported(world.load_fixed_scenario(1))


def test_missing_and_mismatched_checkpoint(tmp_path):
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint there"):
        guidance.load_guide(str(tmp_path / "nope"))
    from nhastar_jax import cvae
    small = config_lib.Experiment(model=config_lib.ModelConfig(height=30, width=50))
    gd, p, s = checkpoint.split_model(cvae.make_model(small.model))
    checkpoint.save_inference_model(str(tmp_path / "small"), p, s, small, {})
    guide = guidance.load_guide(str(tmp_path / "small"))
    # a model for another image size cannot guide the 150 x 250 lot: it says so by returning None
    assert guide.guidance_for(world.load_fixed_scenario(1)) is None


@needs_model
def test_table1_aggregates_real_runs_and_figures_run(tmp_path, config):
    from nhastar_jax import evaluate, figures
    guide = guidance.load_guide()
    t1 = evaluate.table1(guide, config, runs=2)
    assert set(t1) == {1, 2, 3, 4}
    for n, row in t1.items():
        assert row["all_valid"] and row["runs"] == 2
        assert row["neural_time_s"] >= row["neural_inference_s"] > 0
        # the conventional planner is deterministic: the table's mean is one direct plan's count
        direct = search.plan(search.prepare(world.load_fixed_scenario(n), config), config)
        assert row["hybrid_open_list"] == direct.open_list_nodes
        assert row["hybrid_expanded"] == direct.expanded_nodes
    paths = figures.figures(guide, config_lib.load(), str(tmp_path), runs=2)
    assert len(paths) == 9 and all(os.path.getsize(p) > 10_000 for p in paths)



@needs_model
def test_ablation_subsets_are_named_and_the_weak_pair_goes_together():
    from nhastar_jax import evaluate
    assert evaluate._ablations(True) == evaluate.ABLATIONS and evaluate._ablations(False) == ()
    assert evaluate._ablations(["oracle", "constant"]) == ("oracle", "constant")
    assert set(evaluate._ablations(["neural_weak"])) == {"neural_weak", "hybrid_weak"}
    with pytest.raises(ValueError, match="unknown ablations"):
        evaluate._ablations(["magic"])


def test_heldout_study_with_ablations_runs_and_reports(tmp_path):
    from nhastar_jax import evaluate, report, tuning
    guide = guidance.load_guide()
    h = evaluate.heldout(guide, config_lib.load(), n=2, ablations=True, progress=False, weights=(3.0, 1.5))
    s = h["summary"]
    # weight 1.5 is the planner's own: not run twice
    assert s["n"] == 2 and set(s["planners"]) == {"hybrid", "neural", *evaluate.ABLATIONS, "hybrid_w3"}
    assert set(s["weighted_baselines"]) == {"hybrid_w3"} and set(s["cost_matched"]) == {"neural", "oracle"}
    assert s["cost_matched"]["neural"]["baseline"] in ("hybrid", "hybrid_w3")
    for row in h["rows"]:
        assert row["hybrid"]["valid"] and row["neural"]["valid"] and row["oracle"]["valid"]
        assert row["hybrid_w3"]["valid"]
        assert row["neural"]["inference_time_s"] > 0 and row["oracle"]["inference_time_s"] == 0.0
    q = {0.1: {"recall": 0.95, "free_above": 0.3}, 0.2: {"recall": 0.9, "free_above": 0.12},
         0.4: {"recall": 0.5, "free_above": 0.05}}
    bounded = tuning.area_bounded_recall(q)
    assert bounded == {"tau": 0.2, "recall": 0.9, "free_above": 0.12}
    t1 = {n: {"runs": 1, "hybrid_time_s": 0.01, "neural_time_s": 0.008, "neural_inference_s": 0.002,
              "hybrid_open_list": 100.0, "neural_open_list": 40.0, "time_reduction_pct": 20.0,
              "node_reduction_pct": 60.0} for n in (1, 2, 3, 4)}
    text = report.results_block({"default": {"guidance": guide.cfg, "about": "the model", "summary": s,
                                             "quality": q, "bounded": bounded, "quality_n": 3}},
                                {"default": t1, "paper": t1})
    assert "Held-out scenarios, `default`" in text and "| oracle |" in text
    assert "carry no inference" in text and "paper (its own Hybrid A*)" in text and "50.9%" in text
    assert "covers 0.900 of the conventional path's poses over 12.0% of free space" in text


def test_the_neural_planner_is_also_compared_with_the_fastest_conventional_planner_as_cheap_as_it(tmp_path):
    """Weighted A* buys speed with path cost: the cost-matched baseline is the fastest weight whose
    mean cost ratio is no higher than the neural planner's, and the neural ratios are against it."""
    from nhastar_jax import evaluate, report

    def r(t, c, ol=100):
        return {"success": True, "valid": True, "time_s": t, "search_time_s": t, "cost": c,
                "open_list": ol, "expanded": ol // 2, "length_m": c, "gear_switches": 1, "fallback": False}
    # per lot: conventional (w 1.5), neural, w 2 (a bit faster, cheap), w 4 (fast, dear)
    lots = [(1.0, 10.0, 0.8, 11.0, 0.9, 10.0, 0.5, 13.0), (2.0, 20.0, 1.0, 22.0, 1.6, 20.5, 1.0, 25.0),
            (1.0, 10.0, 0.7, 10.5, 0.8, 10.2, 0.6, 11.0)]
    rows = [{"hybrid": r(a, b), "neural": r(c, d, 50), "hybrid_w2": r(e, f), "hybrid_w4": r(g, h),
             "start_heading_deg": 0.0, "recall_of_hybrid_path": 0.5} for a, b, c, d, e, f, g, h in lots]
    s = evaluate.summarise(rows, ablations=False)
    nm = np.mean([11 / 10, 22 / 20, 10.5 / 10])
    np.testing.assert_allclose(s["paired_vs_hybrid"]["neural"]["mean_cost_ratio"], nm)
    np.testing.assert_allclose(s["paired_vs_hybrid"]["neural"]["p90_cost_ratio"],
                               np.percentile([1.1, 1.1, 1.05], 90))
    assert [b["weight"] for b in s["weighted_baselines"].values()] == [2.0, 4.0]
    m = s["cost_matched"]["neural"]
    assert m["baseline"] == "hybrid_w2" and m["weight"] == 2.0      # w 4 is faster but dearer
    np.testing.assert_allclose(m["vs_baseline"]["median_time_ratio"], np.median([0.8 / 0.9, 1.0 / 1.6, 0.7 / 0.8]))
    text = report.results_block({"m": {"guidance": config_lib.GuidanceConfig(), "about": "x", "summary": s}}, {})
    assert "| hybrid_w4 |" in text and "the fastest conventional planner whose paths are no dearer on average is weight 2" in text
    assert f"**{m['vs_baseline']['median_time_ratio']:.3f}**" in text and "oracle map" not in text
    # the report leads with the cost-matched figure, before the held-out table
    head = text.index("against the cost-matched conventional planner** (weight 2")
    assert head < text.index("**Held-out scenarios") and f"takes **{m['vs_baseline']['median_time_ratio']:.3f}**" in text[head:]
    from nhastar_jax import plot
    fig = plot.tradeoff_figure({"m": s}, str(tmp_path / "tradeoff.png"))
    assert os.path.getsize(fig) > 1000
    # a neural planner cheaper than every weight run is compared with the configured planner
    for row in rows:
        row["neural"]["cost"] = row["hybrid"]["cost"]
    assert evaluate.summarise(rows, ablations=False)["cost_matched"]["neural"]["baseline"] == "hybrid"
    with pytest.raises(ValueError, match="finite and > 0"):
        evaluate.extra_weights([0.0], config_lib.load().planner)


def test_choose_guidance_keeps_success_and_cost_then_fewest_nodes_then_fastest():
    from nhastar_jax import tuning

    def row(k, t, tau, ok=1.0, ol=0.5, time=1.0, cost=1.0):
        return {"K": k, "temperature": t, "tau": tau, "success_rate": ok, "baseline_success_rate": 1.0,
                "median_open_list_ratio": ol, "median_time_ratio": time, "median_cost_ratio": cost}
    sweep = [row(1, 1.0, 0.1, ol=0.40, time=1.3),
             row(2, 1.0, 0.2, ol=0.41, time=0.9),          # within 0.02 of the fewest, faster: chosen
             row(4, 0.5, 0.3, ol=0.30, ok=0.95),           # fewer nodes but loses a success
             row(4, 1.0, 0.5, ol=0.20, cost=1.08),         # fewer nodes but a dearer path
             row(1, 0.5, 0.05, ol=0.45, time=0.5)]         # fastest, but prunes too little
    best = tuning.choose_guidance(sweep)
    assert (best["K"], best["temperature"], best["tau"]) == (2, 1.0, 0.2)
    # the fallback bound: the fewest-nodes rows fall back too often, so the next is chosen ...
    fb = [dict(sweep[0], fallback_rate=0.08), dict(sweep[1], fallback_rate=0.06),
          dict(sweep[4], fallback_rate=0.03), dict(sweep[2], fallback_rate=0.0)]
    assert tuning.choose_guidance(fb)["tau"] == 0.05
    # ... and where none keeps it, the bound is dropped, not the sweep
    none_ok = [dict(r, fallback_rate=0.2) for r in sweep]
    assert tuning.choose_guidance(none_ok)["tau"] == 0.2


def test_the_matched_rule_takes_the_setting_fastest_against_the_conventional_planner_of_its_cost():
    from nhastar_jax import tuning

    def run(t, c):
        return {"success": True, "time_s": t, "cost": c}
    # two lots; the ladder (weights 1.5, 3) is measured in one go, the setting's pair in another
    ladder = [{1.5: run(1.0, 10.0), 3.0: run(0.5, 10.5)}, {1.5: run(2.0, 20.0), 3.0: run(1.0, 21.0)}]
    greedy = [{"hybrid": run(2.0, 10.0), "neural": run(1.2, 11.0)}, {"hybrid": run(4.0, 20.0), "neural": run(2.0, 22.0)}]
    cheap = [{"hybrid": run(1.0, 10.0), "neural": run(0.8, 10.0)}, {"hybrid": run(2.0, 20.0), "neural": run(1.8, 20.0)}]
    g = tuning.matched_time(greedy, ladder, 1.5)        # mean cost 1.1 >= weight 3's 1.05
    assert g["matched_weight"] == 3.0
    np.testing.assert_allclose(g["matched_time_ratio"], np.median([0.6 * 2.0, 0.5 * 2.0]))
    c = tuning.matched_time(cheap, ladder, 1.5)         # as cheap as the configured planner
    assert c["matched_weight"] == 1.5
    np.testing.assert_allclose(c["matched_time_ratio"], np.median([0.8, 0.9]))

    def row(ol, matched, cost=1.0):
        return {"success_rate": 1.0, "baseline_success_rate": 1.0, "median_open_list_ratio": ol,
                "median_time_ratio": 0.7, "median_cost_ratio": cost, "matched_time_ratio": matched}
    sweep = [row(0.3, 1.1), row(0.6, 0.85), row(0.5, 0.7, cost=1.08)]
    assert tuning.choose_guidance(sweep)["median_open_list_ratio"] == 0.3             # nodes
    assert tuning.choose_guidance(sweep, "matched")["matched_time_ratio"] == 0.85     # cost kept
    with pytest.raises(ValueError, match="unknown rule"):
        tuning.choose_guidance(sweep, "fastest")
    with pytest.raises(ValueError, match="baseline weights"):
        tuning.choose_guidance([{k: v for k, v in sweep[0].items() if k != "matched_time_ratio"}], "matched")


def test_the_learning_curve_reads_each_model_s_recall_at_the_area_and_its_plans_at_the_threshold():
    from nhastar_jax import schema, tuning
    quality = [{"tau": 0.5, "recall": 0.6, "free_above": 0.05}, {"tau": 0.1, "recall": 0.9, "free_above": 0.2},
               {"tau": 0.3, "recall": 0.8, "free_above": 0.1}]
    np.testing.assert_allclose(tuning.recall_at_area(quality, 0.15), 0.85)   # halfway between τ 0.3 and 0.1
    np.testing.assert_allclose(tuning.recall_at_area(quality, 0.05), 0.6)
    assert math.isnan(tuning.recall_at_area(quality, 0.3))                   # beyond the rows: not extrapolated

    def sweep(name, ratio):
        rows = [{"threshold": t, "median_open_list_ratio": 0.5, "median_time_ratio": ratio * t,
                 "mean_cost_ratio": 1.1, "fallback_rate": 0.0, "matched_weight": 4.0, "matched_time_ratio": ratio}
                for t in (0.3, 0.54)]
        rows = [dict(r, num_samples=2, temperature=0.5) for r in rows]
        other = [dict(q, K=4, recall=0.0) for q in quality]                  # another K's maps: not read
        return {"checkpoint": name, "quality": [dict(q, K=2, temperature=0.5) for q in quality] + other,
                "sweep": rows, "validation_scenarios": 9}
    metas = [{"dataset_counts": {"train": 800}, "dataset": "a"}, {"dataset_counts": {"train": 200}, "dataset": "b"}]
    rows = tuning.learning_curve([sweep("big", 1.2), sweep("small", 1.5)], metas, 0.54)
    assert [r["checkpoint"] for r in rows] == ["small", "big"]                 # smallest dataset first
    assert [r["train_scenarios"] for r in rows] == [200, 800]
    np.testing.assert_allclose([r["median_time_ratio"] for r in rows], [1.5 * 0.54, 1.2 * 0.54])
    np.testing.assert_allclose(rows[0]["recall_at_area"], 0.85)
    chosen = tuning.learning_curve([dict(sweep("big", 1.2), chosen={"threshold": 0.3})], metas[:1])
    assert chosen[0]["threshold"] == 0.3 and np.isclose(chosen[0]["median_time_ratio"], 1.2 * 0.3)  # its own τ
    with pytest.raises(schema.ConfigError, match="threshold 0.4"):
        tuning.learning_curve([sweep("big", 1.2)], metas[:1], 0.4)
    # a results file that is not a sweep is refused with its name and the field
    with pytest.raises(schema.ConfigError, match="s.json: field 'quality'"):
        tuning.check_sweep(dict(sweep("big", 1.2), quality=[{"recall": 0.5}]), "s.json", False)
    with pytest.raises(schema.ConfigError, match="s.json: field 'chosen'"):
        tuning.check_sweep(sweep("big", 1.2), "s.json", True)
    assert tuning.check_sweep(sweep("big", 1.2), "s.json", False)["checkpoint"] == "big"


def test_a_variant_s_summary_gives_its_time_against_the_conventional_weight_of_its_cost():
    """compare.summary on rows of `compare(weights=)`: the variant's pair is timed against the
    configured planner of the same lot and weight 3's against it, so the matched ratio is the
    variant's time over weight 3's where weight 3 is no dearer, else over the configured's."""
    from nhastar_jax import compare

    def run(t, c):
        return {"success": True, "valid": True, "fallback": False, "time_s": t, "cost": c, "open_list": 10,
                "expanded": 10}
    rows = [{"hybrid": run(1.0, 10.0), "hybrid_w3": run(0.5, 10.5), "greedy": run(0.4, 11.0), "cheap": run(0.8, 10.0)},
            {"hybrid": run(2.0, 20.0), "hybrid_w3": run(0.8, 21.0), "greedy": run(0.6, 22.0), "cheap": run(1.2, 20.0)}]
    g = compare.summary(rows, "greedy", weights=(3.0,), w0=1.5)
    assert g["matched_weight"] == 3.0
    np.testing.assert_allclose(g["matched_time_ratio"], np.median([0.4 / 0.5, 0.6 / 0.8]))
    c = compare.summary(rows, "cheap", weights=(3.0,), w0=1.5)     # no weight is as cheap
    assert c["matched_weight"] == 1.5
    np.testing.assert_allclose(c["matched_time_ratio"], np.median([0.8, 0.6]))
    assert "matched_time_ratio" not in compare.summary(rows, "cheap")
    # a planner variant's twin does not enter the matched ratio: the weights ran the configured planner
    twin = [dict(r, hybrid_t=run(10.0, 10.0)) for r in rows]
    assert compare.summary(twin, "greedy", "hybrid_t", (3.0,), 1.5)["matched_time_ratio"] == g["matched_time_ratio"]


def test_with_the_shortcut_pass_the_neural_planner_is_also_compared_with_the_unshortcut_baseline():
    from nhastar_jax import evaluate, report
    def h(t, sc_t, c, c0, ok=True):
        return {"success": ok, "valid": ok, "time_s": t, "search_time_s": t, "shortcut_time_s": sc_t,
                "cost": c, "search_cost": c0, "open_list": 100, "expanded": 50, "length_m": c,
                "gear_switches": 1, "fallback": False}
    rows = [{"hybrid": h(0.10, 0.01, 9.0, 10.0), "neural": h(0.05, 0.01, 9.45, 9.9)},
            {"hybrid": h(0.20, 0.02, 18.0, 20.0), "neural": h(0.12, 0.02, 18.0, 19.0)},
            {"hybrid": h(0.30, 0.0, 30.0, 30.0), "neural": h(0.1, 0.0, 30.0, 30.0, ok=False)}]
    for r in rows:
        r.update(start_heading_deg=0.0, recall_of_hybrid_path=0.5)
    u = evaluate.unshortcut_paired(rows, "neural")
    assert u["pairs"] == 2
    np.testing.assert_allclose(u["median_time_ratio"], np.median([0.05 / 0.09, 0.12 / 0.18]))
    np.testing.assert_allclose(u["median_cost_ratio"], np.median([9.45 / 10.0, 18.0 / 20.0]))
    np.testing.assert_allclose(u["median_hybrid_shortcut_ms"], 15.0)
    np.testing.assert_allclose(u["median_hybrid_cost_saved"], 0.1)
    # against the baseline with the pass the same rows give other ratios
    p = evaluate.paired(rows, "neural")
    np.testing.assert_allclose(p["median_time_ratio"], np.median([0.5, 0.6]))
    s = evaluate.summarise(rows, ablations=False)
    assert s["neural_vs_unshortcut_hybrid"] == u
    text = report.results_block({"m": {"guidance": config_lib.GuidanceConfig(), "about": "x", "summary": s}}, {})
    assert "saved 10.0% of their cost" in text and f"time ratio is {u['median_time_ratio']:.3f}" in text
    # without the pass no such comparison is made
    for r in rows:
        r["hybrid"]["search_cost"] = None
    assert "neural_vs_unshortcut_hybrid" not in evaluate.summarise(rows, ablations=False)


def test_guidance_sweep_plans_each_setting_of_its_grid_and_ships_the_rule_s_choice(tmp_path, monkeypatch):
    """tune_guidance's sweep over any GuidanceConfig fields (here keep_best and the ridge boost):
    each setting reaches the Guide that plans its rows, the rows say which, settings that
    cannot differ are made once, and the chosen config is the rule's row's."""
    from nhastar_jax import dataset, evaluate, problem, tuning
    exp = config_lib.Experiment(dataset=config_lib.DatasetConfig(num_scenarios=10, trajectories=2, seed=5,
                                                                 chunk_size=5))
    out = tmp_path / "d.npz"
    dataset.generate(exp, str(out), workers=1)
    data = dataset.load(str(out))
    assert (data["split"] == 1).any()
    model = checkpoint.load_model("checkpoints/cvae")
    planned = []
    real = tuning.neural_run

    def recording(pr, cfg, guide, seed=0, **kw):
        planned.append((guide.cfg.keep_best, guide.cfg.ridge_boost))
        return real(pr, cfg, guide, seed, **kw)
    monkeypatch.setattr(tuning, "neural_run", recording)
    lots = [problem.prepare(sc, exp.planner) for _, sc in evaluate.validation_stream(2, exp)]
    grid = {"num_samples": (1,), "temperature": (0.5,), "threshold": (0.5,), "keep_best": (False, True),
            "ridge_boost": (0.0, 1.0)}
    res = tuning.guidance_sweep(model, data, exp, grid, progress=False, plan_problems=lots)
    want = [(False, 0.0), (False, 1.0), (True, 0.0), (True, 1.0)]
    assert [(r["keep_best"], r["ridge_boost"]) for r in res["sweep"]] == want
    assert planned == [w for w in want for _ in lots]
    assert all(r["success_rate"] == 1.0 for r in res["sweep"])
    best = tuning.choose_guidance(res["sweep"])
    assert (res["chosen"].keep_best, res["chosen"].ridge_boost) == (best["keep_best"], best["ridge_boost"])
    # at temperature 0 every K decodes the same map; with a per-map tau the threshold is unused
    base = config_lib.GuidanceConfig()
    assert len(tuning.settings({"num_samples": (1, 2, 4), "temperature": (0.0,)}, base)) == 1
    assert len(tuning.settings({"threshold": (0.2, 0.4), "area": (0.0, 0.1)}, base)) == 3
    with pytest.raises(ValueError, match="unknown guidance fields"):
        tuning.settings({"mirror": (True,)}, base)
