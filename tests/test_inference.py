"""The fast test-time pass (`inference`) against the Flax module it rewrites (`guidance.make_sampler`)."""
import chex
import jax
import numpy as np
import pytest
from flax import nnx

from nhastar_jax import checkpoint, cvae, guidance, inference
from nhastar_jax.config import ModelConfig
from random_models import random_model


def _condition(h, w, seed):
    rng = np.random.default_rng(seed)
    c = (rng.random((h, w)) < 0.2).astype(np.uint8)
    c[h // 4:h // 4 + 3, w // 5:w // 5 + 4] = 2
    c[h // 2:h // 2 + 3, w // 2:w // 2 + 4] = 3
    return c


# the three variants of the default run cover the odd-size pads, the generic kernel path and
# every optional block together; the shipped models' own configs are checked against the
# reference below; the single-feature variants run with `-m slow`
_SLOW = pytest.mark.slow


@pytest.mark.parametrize("cfg", [
    pytest.param(ModelConfig(height=30, width=50), id="stride1", marks=_SLOW),          # stride 1, even sizes
    pytest.param(ModelConfig(height=37, width=61, output_stride=2), id="odd-stride2"),  # odd sizes, SAME pads 1 / 2
    pytest.param(ModelConfig(height=29, width=45, kernel=3), id="kernel3"),             # kernel 3: the generic paths
    pytest.param(ModelConfig(height=37, width=61, channels=(4, 8, 16, 32), output_stride=4),
                 id="four-levels-stride4"),                                             # deeper, a 0.4 m map
])
def test_fast_pass_equals_the_flax_module(cfg):
    gd, params, stats = random_model(cfg, seed=3)
    cond = _condition(cfg.height, cfg.width, 0)
    key = jax.random.key(7)
    ref = np.asarray(guidance.make_sampler(gd, cfg, 3)(params, stats, cond, key))
    w = inference.prepare(nnx.to_pure_dict(params), nnx.to_pure_dict(stats), cfg)
    got = np.asarray(inference.make_sampler(cfg, 3)(w, cond, key))
    chex.assert_shape(got, (cfg.height, cfg.width))
    assert ref.std() > 1e-3                 # a map with structure, not a constant
    np.testing.assert_allclose(got, ref, atol=2e-5)
    # the per-sample logits too (not only their mean): one z per row, decoded together
    z = np.random.default_rng(1).normal(size=(2, cfg.latent_dim)).astype(np.float32)

    @jax.jit
    def reference(params, stats, cond, z):
        m = nnx.merge(gd, params, stats)
        m.eval()
        code = m.condition_code(cvae.encode_condition_image(cond))
        return code, jax.vmap(lambda zi: m.decoder(code, zi))(z)

    code_ref, ref_logits = (np.asarray(a) for a in reference(params, stats, cond, z))
    code = inference.condition_code(w, cond, cfg)
    np.testing.assert_allclose(np.asarray(code), code_ref, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.asarray(inference.decode(w, code, z, cfg)), ref_logits, rtol=1e-4, atol=1e-4)
    assert np.abs(ref_logits[0] - ref_logits[1]).max() > 1e-3    # the two z decode differently


@pytest.mark.parametrize("name", ["cvae", "cvae_paper"])        # stride 2 and stride 1 decoders
def test_guide_uses_the_fast_pass_and_it_equals_the_reference_on_the_shipped_models(name):
    m = checkpoint.load_model(f"checkpoints/{name}")
    g = guidance.Guide(m, m.guidance)
    cond = _condition(m.config.height, m.config.width, 1)
    key = jax.random.key(3)
    ref = np.asarray(guidance.make_sampler(m.graphdef, m.config, m.guidance.num_samples,
                                           m.guidance.temperature)(m.params, m.stats, cond, key))
    got = np.asarray(g._sample(cond, key))
    assert ref.max() > 0.1
    np.testing.assert_allclose(got, ref, atol=1e-4)


def test_the_arrows_drawn_on_the_device_are_world_s_pixel_for_pixel():
    """inference.condition_image (the query's arrows in JAX, on the raster map building put on
    the device) against world.condition_image (NumPy): the same image on a paper lot and on
    random poses, map borders and overlapping arrows included; the Guide's query uses it and
    decodes the same map as from the NumPy image."""
    from nhastar_jax import config, levels, problem, world
    exp = config.load()
    draw = inference.make_arrows(0.1)
    rng = np.random.default_rng(5)
    sc = levels.sample(rng, exp, name="t")
    pr = problem.prepare(sc, exp.planner)
    f32 = lambda a: np.asarray(a, np.float32)                                 # noqa: E731
    ref = world.condition_image(sc, pr.occupancy)
    assert set(np.unique(ref)) == {0, 1, 2, 3}
    np.testing.assert_array_equal(np.asarray(draw(pr.occupancy_device, f32(sc.start), f32(sc.goal), f32(sc.origin))), ref)
    empty = np.zeros((150, 250), bool)
    for _ in range(60):                               # anywhere, off the map's edges too
        s = np.array([rng.uniform(-1, 26), rng.uniform(-1, 16), rng.uniform(-4, 4)])
        g = s + np.r_[rng.normal(0, 1.0, 2), rng.uniform(-4, 4)] if rng.random() < 0.3 else \
            np.array([rng.uniform(-1, 26), rng.uniform(-1, 16), rng.uniform(-4, 4)])
        other = world.Scenario(width_m=25.0, height_m=15.0, resolution_m=0.1, obstacles=(), start=s, goal=g)
        want = world.condition_image(other, empty)
        got = np.asarray(draw(empty.astype(np.uint8), f32(s), f32(g), np.zeros(2, np.float32)))
        np.testing.assert_array_equal(got, want)
    m = checkpoint.load_model("checkpoints/cvae")
    guide = guidance.Guide(m, m.guidance)
    key = jax.random.key(0)
    np.testing.assert_allclose(np.asarray(guide._dispatch(sc, pr, 0)),
                               np.asarray(guide._sample(ref, key)), atol=1e-6)


def test_query_key_is_made_once_per_seed_and_is_the_seed_key():
    """The sampler's key is cached per seed (a fresh `jax.random.key` cost ~0.5 ms a query) and
    is the key `jax.random.key(seed)` makes, so the maps are the same."""
    assert inference.query_key(5) is inference.query_key(5)
    np.testing.assert_array_equal(jax.random.key_data(inference.query_key(5)), jax.random.key_data(jax.random.key(5)))
    assert not np.array_equal(jax.random.key_data(inference.query_key(5)), jax.random.key_data(inference.query_key(6)))


def test_the_fast_pass_takes_the_network_s_topology_from_cvae(monkeypatch):
    """One definition of the network: with another activation in `cvae.activation` (the one
    place an activation option would go), the fast pass still equals the Flax module."""
    cfg = ModelConfig(height=37, width=61, output_stride=2)
    gd, params, stats = random_model(cfg, seed=4)
    cond = _condition(cfg.height, cfg.width, 2)
    key = jax.random.key(1)
    w = inference.prepare(nnx.to_pure_dict(params), nnx.to_pure_dict(stats), cfg)
    relu = np.asarray(inference.make_sampler(cfg, 2)(w, cond, key))
    monkeypatch.setattr(cvae, "activation", lambda cfg: jax.nn.elu)
    ref = np.asarray(guidance.make_sampler(gd, cfg, 2)(params, stats, cond, key))
    got = np.asarray(inference.make_sampler(cfg, 2)(w, cond, key))
    assert np.abs(ref - relu).max() > 1e-3          # the activation does change the map
    np.testing.assert_allclose(got, ref, atol=2e-5)
