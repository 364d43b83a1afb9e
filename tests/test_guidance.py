"""Algorithm 2's pruning rule, the fallback, determinism, and the shipped model's guidance."""
import dataclasses
import os

import jax.numpy as jnp
import numpy as np
import pytest

from nhastar_jax import checker, guidance, search, training, world

SHIPPED = guidance.DEFAULT_CHECKPOINT


def test_prune_mask_in_isolation():
    dmap = np.zeros((150, 250), np.float32)
    dmap[:, 125:] = 0.9                                  # right half of the lot is "on the map"
    xy = jnp.array([[5.0, 5.0], [20.0, 5.0], [12.45, 7.0], [12.55, 7.0]])
    u = jnp.array([0.1, 0.1, 0.99, 0.5])
    p1 = search.prune_mask(jnp.asarray(dmap), jnp.zeros(2), 0.1, xy, 0.5, 1.0, u)
    np.testing.assert_array_equal(np.asarray(p1), [True, False, True, False])
    p0 = search.prune_mask(jnp.asarray(dmap), jnp.zeros(2), 0.1, xy, 0.5, 0.0, u)
    assert not np.asarray(p0).any()
    # p = 0.8: only draws below p prune, as in Algorithm 2's Rand() > 0.2
    p8 = search.prune_mask(jnp.asarray(dmap), jnp.zeros(2), 0.1, xy, 0.5, 0.8, u)
    np.testing.assert_array_equal(np.asarray(p8), [True, False, False, False])


def test_guided_search_prunes_exactly_the_low_successors(fixed_problems, config):
    pr = fixed_problems[4]
    ones = search.Guidance(dmap=np.ones((150, 250), np.float32), threshold=0.5, prob=1.0)
    r_ones = search.plan(pr, config, guidance=ones)
    base = search.plan(pr, config)
    assert r_ones.pruned_successors == 0
    np.testing.assert_array_equal(r_ones.path, base.path)   # a map above tau everywhere changes nothing
    assert r_ones.open_list_nodes == base.open_list_nodes
    zeros = search.Guidance(dmap=np.zeros((150, 250), np.float32), threshold=0.5, prob=0.0)
    r0 = search.plan(pr, config, guidance=zeros)
    assert r0.pruned_successors == 0 and r0.open_list_nodes == base.open_list_nodes


def test_fallback_when_guidance_blocks_everything(fixed_problems, config):
    pr = fixed_problems[4]
    block = search.Guidance(dmap=np.zeros((150, 250), np.float32), threshold=0.5, prob=1.0,
                            inference_time_s=0.01)
    no_fb = search.plan(pr, config, guidance=block, fallback=False)
    assert not no_fb.success and no_fb.reason == "open list exhausted"
    assert no_fb.pruned_successors > 0
    r = search.plan(pr, config, guidance=block)
    assert r.success and r.fallback and "guided search failed" in r.reason
    base = search.plan(pr, config)
    assert r.expanded_nodes == base.expanded_nodes + no_fb.expanded_nodes
    assert r.time_s >= r.inference_time_s == pytest.approx(0.01)
    assert checker.check_path(pr.scenario, r.path).ok


def test_random_pruning_is_deterministic_per_seed(fixed_problems, config):
    pr = fixed_problems[2]
    half = np.zeros((150, 250), np.float32)
    g = search.Guidance(dmap=half, threshold=0.5, prob=0.5)
    a = search.plan(pr, config, guidance=g, seed=3)
    b = search.plan(pr, config, guidance=g, seed=3)
    np.testing.assert_array_equal(a.path, b.path)
    assert a.pruned_successors == b.pruned_successors


needs_model = pytest.mark.skipif(not os.path.isdir(SHIPPED), reason="no shipped checkpoint")


@needs_model
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_neural_planner_paths_pass_the_checker(n, fixed_problems, config):
    guide = guidance.load_guide()
    pr = fixed_problems[n]
    g = guide.guidance_for(pr.scenario, seed=0)
    assert g is not None and g.dmap.shape == (150, 250) and g.inference_time_s > 0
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


def test_missing_and_mismatched_checkpoint(tmp_path):
    with pytest.raises(training.CheckpointError, match="no checkpoint there"):
        guidance.load_guide(str(tmp_path / "nope"))
    from nhastar_jax import cvae
    small = cvae.ModelConfig(height=30, width=50)
    gd, p, s = training.split_model(cvae.make_model(small))
    training.save_inference_model(str(tmp_path / "small"), p, s, small, {})
    guide = guidance.load_guide(str(tmp_path / "small"))
    # a model for another image size cannot guide the 150 x 250 lot: it says so by returning None
    assert guide.guidance_for(world.load_fixed_scenario(1)) is None


@needs_model
def test_table1_and_figures_run(tmp_path, config):
    from nhastar_jax import evaluate
    guide = guidance.load_guide()
    t1 = evaluate.table1(guide, config, runs=1)
    assert set(t1) == {1, 2, 3, 4}
    for row in t1.values():
        assert row["all_valid"]
        assert row["neural_time_s"] >= row["neural_inference_s"] > 0
        assert row["node_reduction_pct"] == pytest.approx(100 * (1 - row["neural_open_list"] / row["hybrid_open_list"]))
    paths = evaluate.figures(guide, config, str(tmp_path), runs=2)
    assert len(paths) == 9 and all(os.path.getsize(p) > 10_000 for p in paths)
