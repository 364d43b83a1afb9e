"""The search's core and the inference's cores (nhastar_jax.runtime), each in a fresh process:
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
from nhastar_jax import runtime
msg = runtime.pin_search()
from nhastar_jax import guidance
g = guidance.load_guide()
worker = g._pool().submit(lambda: sorted(os.sched_getaffinity(0))).result()
print(json.dumps({"msg": msg, "main": sorted(os.sched_getaffinity(0)), "worker": worker,
                  "spare": runtime.spare_cores(),
                  "again": runtime.pin_search()}))
"""


def test_the_search_keeps_one_core_and_the_inference_worker_gets_the_others():
    allowed = CORES
    d = _run(PIN_THEN_PLAN)
    assert d["msg"] == f"search on core {allowed[0]}, inference on {allowed[1:]}"
    assert d["main"] == [allowed[0]] and d["spare"] == allowed[1:]
    assert d["worker"] == allowed[1:]           # Guide's inference thread moved off the search's core
    assert d["again"] == "already pinned: " + d["msg"]


def test_pinning_is_refused_once_jax_started_and_can_be_turned_off():
    allowed = CORES
    late = _run("import json, os, jax.numpy as jnp; jnp.zeros(1).block_until_ready()\n"
                "from nhastar_jax import runtime\n"
                "print(json.dumps({'msg': runtime.pin_search(), 'cores': sorted(os.sched_getaffinity(0)),"
                " 'spare': runtime.spare_cores()}))")
    assert late == {"msg": "not pinned (JAX's CPU backend had already started)", "cores": allowed, "spare": None}
    off = _run("import json, os\nfrom nhastar_jax import runtime\n"
               "print(json.dumps({'msg': runtime.pin_search(), 'cores': sorted(os.sched_getaffinity(0))}))",
               NHASTAR_PIN="0")
    assert off == {"msg": "not pinned (NHASTAR_PIN=0)", "cores": allowed}


def test_a_pool_worker_plans_on_the_core_of_its_index():
    allowed = CORES
    d = _run("import json, os\nfrom nhastar_jax import runtime\nruntime.pin_worker(%d)\n"
             "print(json.dumps(sorted(os.sched_getaffinity(0))))" % (len(allowed) + 1))
    assert d == [allowed[(len(allowed) + 1) % len(allowed)]]
