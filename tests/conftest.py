"""Shared fixtures: the default primitives and the shipped scenarios, built once per session."""
import os

import pytest

from nhastar_jax import search, world

SHARED_TPCAP = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "tpcap")


@pytest.fixture(scope="session")
def config():
    return search.PlannerConfig()


@pytest.fixture(scope="session")
def fixed_problems(config):
    return {n: search.prepare(world.load_fixed_scenario(n), config) for n in (1, 2, 3, 4)}
