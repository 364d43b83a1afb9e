"""Shared fixtures: the default primitives and the shipped scenarios, built once per session.

The suite compiles the same planner and model functions many times (a fresh `jax.jit` per
planner configuration, per training run, per script run in a subprocess). A compilation cache
private to this session (a new empty directory, inherited by the subprocesses) lets XLA reuse
them; it changes no result, only the time.
"""
import os
import tempfile

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="nhastar-jax-cache-"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import pytest  # noqa: E402

from nhastar_jax import search, world  # noqa: E402

SHARED_TPCAP = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "tpcap")


@pytest.fixture(scope="session")
def config():
    return search.PlannerConfig()


@pytest.fixture(scope="session")
def fixed_problems(config):
    return {n: search.prepare(world.load_fixed_scenario(n), config) for n in (1, 2, 3, 4)}
