import dataclasses

import chex
import numpy as np
import pytest

from nhastar_jax import checker, config, dataset, problem, pythonrobotics, search, shortcut, world


def _detour(y=5.0):
    # 4 m forward, 2 m back, 6 m forward along one line: 8 m forward is the cheapest way there
    x = np.concatenate([np.arange(0.0, 4.001, 0.1), np.arange(3.9, 1.999, -0.1), np.arange(2.1, 8.001, 0.1)])
    return pythonrobotics.with_directions(np.column_stack([4.0 + x, np.full_like(x, y), np.zeros_like(x)]))


def test_a_needless_gear_switch_is_cut_and_the_price_is_the_search_s():
    exp = config.load("configs/default.json")
    cfg = exp.planner
    path = _detour()
    sc = world.Scenario(width_m=20.0, height_m=10.0, obstacles=(), start=path[0, :3], goal=path[-1, :3])
    pr = problem.prepare(sc, cfg)
    assert checker.check_path(sc, path).ok and search.gear_switches(path) == 2

    new, info = shortcut.shorten(pr, cfg, path)
    chex.assert_shape(new, (None, 4))
    assert checker.check_path(sc, new).ok
    np.testing.assert_allclose(new[0, :3], path[0, :3], atol=1e-6)
    np.testing.assert_allclose(new[-1, :3], path[-1, :3], atol=1e-2)
    assert search.gear_switches(new) == 0 and info["splices"] >= 1
    assert info["cost_after"] < info["cost_before"] - 2 * cfg.costs.switch_m + 1e-6
    steers = shortcut._steer_set(pr)
    v = pr.vehicle
    assert np.isclose(info["cost_after"], shortcut.path_cost(new, cfg.costs, v.wheelbase_m, v.max_steer_rad, steers))
    # 8 m straight ahead, nothing more
    assert abs(info["cost_after"] - 8.0) < 0.05

    # the price of a planned path is the cost the search reports for it, and the pass never
    # makes a path dearer
    r = search.plan(pr, cfg)
    assert r.success
    assert np.isclose(shortcut.path_cost(r.path, cfg.costs, v.wheelbase_m, v.max_steer_rad, steers), r.cost,
                      rtol=1e-3)
    s = shortcut.apply(pr, cfg, r)
    assert s.cost <= r.cost + 1e-9 and checker.check_path(sc, s.path).ok and s.time_s >= r.time_s
    assert s.search_cost == r.cost and s.search_path is r.path and s.shortcut_time_s > 0


@pytest.mark.slow      # the pass itself stays in the default run (the test above)
def test_the_planner_s_switch_shortcuts_its_path_and_datasets_ignore_it():
    exp = config.load("configs/default.json")
    cfg = exp.planner
    on = dataclasses.replace(cfg, search=dataclasses.replace(cfg.search, shortcut_m=2.0))
    sc = world.load_fixed_scenario(2)      # its searched path drives a needless detour
    pr = problem.prepare(sc, cfg)
    plain = search.plan(pr, cfg)
    cut = search.plan(pr, on)
    assert plain.success and cut.success and plain.search_path is None and plain.shortcut_time_s == 0.0
    # the same search, then the pass: its path checked, cheaper, from the same start to the same goal
    assert cut.search_cost == plain.cost and np.array_equal(cut.search_path, plain.path)
    assert checker.check_path(sc, cut.path).ok
    assert cut.cost < plain.cost - 1.0 and cut.gear_switches <= plain.gear_switches
    np.testing.assert_allclose(cut.path[[0, -1], :3], plain.path[[0, -1], :3], atol=1e-2)
    v = pr.vehicle
    assert np.isclose(cut.cost, shortcut.path_cost(cut.path, cfg.costs, v.wheelbase_m, v.max_steer_rad,
                                                   shortcut._steer_set(pr)), rtol=1e-3)
    assert cut.shortcut_time_s > 0 and cut.time_s >= cut.search_time_s + cut.shortcut_time_s
    # expert data records the search's own paths, so the switch leaves a dataset's key alone
    exp_on = dataclasses.replace(exp, search=on.search)
    assert dataset.dataset_key(exp_on) == dataset.dataset_key(exp)
    paths = dataset.expert_paths(pr, on, np.random.default_rng(0), 1, 0.0)
    assert len(paths) == 1 and np.array_equal(paths[0], plain.path)
    with pytest.raises(config.ConfigError, match="shortcut_m"):
        config.from_dict({"search": {"shortcut_m": -1.0}})


@pytest.mark.slow      # compiles the shot with the exact footprint test (~15 s); off by default
def test_the_exact_retry_gives_a_valid_path_never_dearer():
    """The exact test behind the cover, for the pairs the cover refused: a valid path again,
    never dearer than the search's."""
    cfg = config.load("configs/default.json").planner
    sc = world.load_fixed_scenario(2)
    pr = problem.prepare(sc, cfg)
    plain = search.plan(pr, cfg)
    assert plain.success
    shortcut.warmup(pr, cfg, exact=True)
    new_x, info_x = shortcut.shorten(pr, cfg, plain.path, exact=True)
    assert info_x["exact_pairs"] > 0 and checker.check_path(sc, new_x).ok
    assert info_x["cost_after"] <= plain.cost + 1e-3
