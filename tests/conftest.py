"""Shared fixtures: the default primitives and the shipped scenarios, built once per session.

The suite compiles the same planner and model functions many times (a fresh `jax.jit` per
planner configuration, per training run, per script run in a subprocess). A compilation cache
private to that day (a new empty directory, inherited by the subprocesses) lets XLA reuse
them; it changes no result, only the time.
"""
import os
import tempfile

# Under pytest-xdist, each worker runs on a core of its own, set before JAX starts (XLA sizes
# its thread pool from the affinity then). Unpinned, both workers' XLA pools spread every tiny
# per-node call over both cores while the other worker keeps them busy (nhastar_jax.runtime:
# the hand-offs cost more than the work). The machine's cores are kept in NHASTAR_TEST_CORES
# (MACHINE_CORES) for the tests that need all of them in a subprocess (tests/test_runtime.py).
MACHINE_CORES: list[int] = []
if hasattr(os, "sched_setaffinity"):
    os.environ.setdefault("NHASTAR_TEST_CORES", ",".join(map(str, sorted(os.sched_getaffinity(0)))))
    MACHINE_CORES = [int(c) for c in os.environ["NHASTAR_TEST_CORES"].split(",")]
    _worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if _worker.startswith("gw") and len(MACHINE_CORES) >= int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
        os.sched_setaffinity(0, {MACHINE_CORES[int(_worker[2:]) % len(MACHINE_CORES)]})

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="nhastar-jax-cache-"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import pytest  # noqa: E402

from nhastar_jax import runtime, search, world  # noqa: E402

runtime.use_sync_dispatch()       # as the scripts do, before any JAX work (runtime.py)

SHARED_TPCAP = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "tpcap")


@pytest.fixture(scope="session")
def config():
    return search.PlannerConfig()


@pytest.fixture(scope="session")
def fixed_problems(config):
    return {n: search.prepare(world.load_fixed_scenario(n), config) for n in (1, 2, 3, 4)}


#: test files by their measured share of the suite's time, heaviest first (most of it is XLA
#: compiling); with `-n 2 --dist loadfile` a file runs on one worker, so starting the longest
#: files first keeps one worker from starting a long file just as the other runs out of work
HEAVIEST_FIRST = ("test_cvae.py", "test_guidance.py", "test_search.py", "test_levels.py",
                  "test_dataset.py", "test_inference.py", "test_shortcut.py",
                  "test_motion.py", "test_escape.py", "test_scripts.py", "test_runtime.py",
                  "test_reeds_shepp.py", "test_pythonrobotics.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(HEAVIEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))    # stable: order within a file kept
