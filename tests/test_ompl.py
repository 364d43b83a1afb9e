"""The OMPL peer (nhastar_jax/ompl_peer.py): its paths are sampled exactly along OMPL's
Reeds-Shepp curves, labelled by gear, and accepted by our independent checker."""
import numpy as np
import pytest

from nhastar_jax import checker, geometry, ompl_peer, reeds_shepp, world


def test_sampled_waypoints_follow_the_reeds_shepp_word_with_its_gears():
    """Between two waypoints the samples are the shortest word's (cusps exact), the gears those
    of its segments, and the path ends at the second waypoint."""
    a, b = np.array([0.0, 0.0, 0.0]), np.array([-1.0, 3.0, np.pi / 2])
    rho = 5.0
    path = ompl_peer.sampled(np.stack([a, b]), rho)
    seg, kinds = reeds_shepp.shortest_paths(a, b, rho, 1)[0]
    used = seg[np.abs(seg) >= 1e-4]
    assert np.allclose(path[-1, :3], b, atol=1e-6) and np.allclose(path[0, :3], a)
    assert geometry.gear_switches(path) == int(np.count_nonzero(np.diff(np.sign(used))))
    steps = np.hypot(*np.diff(path[:, :2], axis=0).T)
    assert steps.max() <= ompl_peer.SPACING_M + 1e-9
    np.testing.assert_allclose(steps.sum(), np.abs(used).sum(), rtol=0.02)


@pytest.mark.skipif(not ompl_peer.available(), reason="OMPL not installed (pip install ompl)")
def test_ompl_plans_a_shipped_scenario_and_its_path_passes_our_checker():
    sc = world.load_fixed_scenario(3)
    r = ompl_peer.plan(sc, "rrtconnect", 20.0, seed=1)
    assert r["success"] and r["valid"], r.get("problems")
    assert checker.check_path(sc, r["path"]).ok
    assert np.allclose(r["path"][0, :3], sc.start) and np.allclose(r["path"][-1, :3], sc.goal)


def test_the_fast_footprint_check_gives_the_exact_test_s_verdicts():
    """On random poses over two shipped lots and a lot of segments and points, the OMPL peer's
    vectorised check agrees with world.footprint_clear, both ways."""
    lots = [world.load_fixed_scenario(2), world.load_fixed_scenario(4),
            world.Scenario(width_m=20.0, height_m=12.0, resolution_m=0.1, obstacles=(),
                           start=np.zeros(3), goal=np.zeros(3),
                           polylines=(np.array([[5.0, 2.0], [9.0, 2.0], [9.0, 8.0]]), np.array([[14.0, 6.0], [14.0, 6.0]])))]
    rng = np.random.default_rng(0)
    for sc in lots:
        check = ompl_peer.FootprintCheck(sc)
        ox, oy = sc.origin
        agree = clear = 0
        for _ in range(400):
            pose = np.array([ox + rng.uniform(0, sc.width_m), oy + rng.uniform(0, sc.height_m), rng.uniform(-np.pi, np.pi)])
            want = world.footprint_clear(sc, pose)
            assert check(*pose) == want, (sc.name, pose)
            clear += want
        assert 20 < clear < 380            # both verdicts occur



def test_the_comparison_scores_paths_by_length_and_by_length_plus_the_switch_cost(monkeypatch):
    """ompl_peer.compare's arithmetic, OMPL's plans stood in by fixed results: the time ratio
    against RRTConnect, and length and drive cost (length + switch_m per gear switch) against
    BIT*; a case a planner did not solve has no ratio, and an invalid path is not a success."""
    made = {"rrtconnect": dict(success=True, valid=True, time_s=2.0, length_m=30.0, gear_switches=4),
            "bitstar": dict(success=True, valid=False, time_s=10.0, length_m=20.0, gear_switches=3)}
    monkeypatch.setattr(ompl_peer, "plan", lambda sc, planner, t, seed: made[planner])
    sc = world.load_fixed_scenario(1)
    ours = {"g": {"rows": [dict(success=True, valid=True, time_s=0.1, length_m=22.0, gear_switches=1),
                           dict(success=False, valid=False, time_s=0.5, length_m=np.nan, gear_switches=0)]}}
    out = ompl_peer.compare({"g": [(sc, None), (sc, None)]}, ours, progress=False, switch_m=3.0)
    a, b = out["rows"]
    np.testing.assert_allclose(a["time_ratio_vs_rrtconnect"], 0.05)
    np.testing.assert_allclose(a["length_ratio_vs_bitstar"], 1.1)
    np.testing.assert_allclose(a["cost_ratio_vs_bitstar"], (22.0 + 3.0) / (20.0 + 9.0))
    assert np.isnan(b["cost_ratio_vs_bitstar"]) and np.isnan(b["time_ratio_vs_rrtconnect"])
    assert out["success"] == {"ours": 1, "rrtconnect": 2, "bitstar": 0}
    np.testing.assert_allclose(out["median_cost_ratio_vs_bitstar"], 25.0 / 29.0)
