"""Reeds-Shepp words reach their goal; NumPy, scalar, JAX and table forms agree."""
import math

import jax
import jax.numpy as jnp
import numpy as np

from nhastar_jax import heuristics
from nhastar_jax import reeds_shepp as rs


def test_every_valid_word_ends_at_the_goal():
    rng = np.random.default_rng(0)
    seen = np.zeros(rs.N_WORDS, bool)
    for _ in range(1500):
        g = np.array([rng.uniform(-8, 8), rng.uniform(-8, 8), rng.uniform(-math.pi, math.pi)])
        with np.errstate(all="ignore"):
            valid, seg = rs.candidates(g[0], g[1], g[2])
        for i in np.flatnonzero(valid):
            seen[i] = True
            p, _, _ = rs.sample_path(np.zeros(3), seg[i], rs.WORDS[i], 1.0, 0.05)
            assert np.hypot(*(p[-1, :2] - g[:2])) < 1e-6
            assert abs(math.remainder(p[-1, 2] - g[2], 2 * math.pi)) < 1e-6
    assert seen.all(), "every one of the 44 words should be exercised"


def test_length_is_symmetric_and_at_least_euclidean():
    rng = np.random.default_rng(1)
    a = np.c_[rng.uniform(-10, 10, (200, 2)), rng.uniform(-3, 3, 200)]
    b = np.c_[rng.uniform(-10, 10, (200, 2)), rng.uniform(-3, 3, 200)]
    with np.errstate(all="ignore"):
        ab, ba = rs.length_m(a, b, 3.0), rs.length_m(b, a, 3.0)
    np.testing.assert_allclose(ab, ba, rtol=1e-9)
    assert np.all(ab >= np.hypot(*(a[:, :2] - b[:, :2]).T) - 1e-9)
    np.testing.assert_allclose(rs.length_m(np.zeros(3), np.array([7.0, 0, 0]), 3.0), 7.0)


def test_scalar_numpy_and_jax_agree():
    rng = np.random.default_rng(2)
    a = np.c_[rng.uniform(-10, 10, (100, 2)), rng.uniform(-3, 3, 100)]
    b = np.c_[rng.uniform(-10, 10, (100, 2)), rng.uniform(-3, 3, 100)]
    with np.errstate(all="ignore"):
        ref = rs.length_m(a, b, 3.2)
    scalar = [np.abs(rs.shortest_paths(p, q, 3.2, 1)[0][0]).sum() for p, q in zip(a, b)]
    np.testing.assert_allclose(scalar, ref, rtol=1e-9)
    j = jax.jit(lambda p, q: rs.length_m(p, q, 3.2, xp=jnp, eps=1e-4))(a.astype(np.float32), b.astype(np.float32))
    np.testing.assert_allclose(np.asarray(j), ref, rtol=1e-3, atol=1e-3)


def test_table_lookup_is_close_to_exact():
    table = heuristics.make_rs_table()
    rng = np.random.default_rng(3)
    p = np.c_[rng.uniform(-15, 15, (2000, 2)), rng.uniform(-math.pi, math.pi, 2000)]
    g = np.array([2.0, -1.0, 0.4])
    with np.errstate(all="ignore"):
        exact = rs.length_m(p, g[None], 3.2)
    approx = np.asarray(heuristics.rs_lookup(table, jnp.asarray(p, jnp.float32),
                                             jnp.asarray(g, jnp.float32), 3.2))
    err = approx - exact
    assert np.abs(err).mean() < 0.02 and np.percentile(np.abs(err), 99) < 0.1


def test_table_matches_direct_computation_and_cache_keyed_by_code(tmp_path, monkeypatch):
    from nhastar_jax import schema
    monkeypatch.setenv("NHASTAR_CACHE", str(tmp_path))
    heuristics._rs_table_np.cache_clear()
    small = heuristics._rs_table_np(2.0, 0.5, 8)
    np.testing.assert_allclose(small, heuristics._compute_rs_table(2.0, 0.5, 8))
    code = schema.file_digest(heuristics.__file__, rs.__file__)
    cached = tmp_path / f"rs_table_{code}_2_0.5_8.npy"
    assert cached.exists()
    np.save(cached, np.full_like(small, 7.0))          # a planted table is read back from disk...
    heuristics._rs_table_np.cache_clear()
    np.testing.assert_array_equal(heuristics._rs_table_np(2.0, 0.5, 8), 7.0)
    # ...but once the code changes (another digest), the stale file is never used
    monkeypatch.setattr(schema, "file_digest", lambda *paths: "changedcode00000")
    heuristics._rs_table_np.cache_clear()
    np.testing.assert_allclose(heuristics._rs_table_np(2.0, 0.5, 8), small)
    assert (tmp_path / "rs_table_changedcode00000_2_0.5_8.npy").exists()
    heuristics._rs_table_np.cache_clear()
