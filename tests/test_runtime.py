"""The search's core (nhastar_jax.runtime), each in a fresh process:
pinning only works before JAX's CPU backend starts, and the pytest process has started it.
(The scripts' tests plan in pinned subprocesses: plan.py pins.)"""
import json
import os
import subprocess
import sys

import pytest

from conftest import MACHINE_CORES as CORES   # the machine's cores: an xdist worker runs on one of them

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

pytestmark = pytest.mark.skipif(len(CORES) < 2, reason="needs CPU affinity and two cores")


def _run(code: str, **env) -> dict:
    # each process starts on all the machine's cores, as a user's would
    p = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300,
                       env={**os.environ, **env}, preexec_fn=lambda: os.sched_setaffinity(0, CORES))
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


PIN_THEN_PLAN = """
import json, os
import jax
import nhastar_jax, nhastar_jax.search, nhastar_jax.guidance
imported = bool(jax.config.read("jax_cpu_enable_async_dispatch"))
from nhastar_jax import runtime
msg = runtime.pin_search()
print(json.dumps({"msg": msg, "main": sorted(os.sched_getaffinity(0)), "again": runtime.pin_search(),
                  "imported": imported, "pinned": bool(jax.config.read("jax_cpu_enable_async_dispatch"))}))
"""


def test_the_search_keeps_one_core_and_importing_the_package_changes_nothing():
    allowed = CORES
    d = _run(PIN_THEN_PLAN)
    assert d["msg"] == f"search on core {allowed[0]}"
    assert d["main"] == [allowed[0]]
    assert d["again"] == "already pinned: search on core %d" % allowed[0]
    assert d["imported"]                # importing nhastar_jax left JAX's dispatch setting alone
    assert not d["pinned"]              # pinning the search (before JAX starts) makes it synchronous


def test_pinning_is_refused_once_jax_started_and_can_be_turned_off():
    allowed = CORES
    late = _run("import json, os, jax.numpy as jnp; jnp.zeros(1).block_until_ready()\n"
                "from nhastar_jax import runtime\n"
                "print(json.dumps({'msg': runtime.pin_search(), 'cores': sorted(os.sched_getaffinity(0))}))")
    assert late == {"msg": "not pinned (JAX's CPU backend had already started)", "cores": allowed}
    off = _run("import json, os\nfrom nhastar_jax import runtime\n"
               "print(json.dumps({'msg': runtime.pin_search(), 'cores': sorted(os.sched_getaffinity(0))}))",
               NHASTAR_PIN="0")
    assert off == {"msg": "not pinned (NHASTAR_PIN=0)", "cores": allowed}
