"""What scaling out costs: a train step's time on N forced host devices, measured in a fresh
process per device count (XLA fixes its device count when it starts).

`train_step_time(exp, devices, steps)` runs `python -m nhastar_jax.scaling EXPERIMENT_JSON STEPS`
with XLA_FLAGS=--xla_force_host_platform_device_count=N; that child times `steps` train steps
of the experiment's model at its batch size (split over the devices), after compilation, and
prints {"devices", "step_s"} (the median) as its last line.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time


def train_step_time(exp, devices: int, steps: int) -> dict:
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}", "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-m", "nhastar_jax.scaling", json.dumps(exp.to_dict()), str(steps)],
                         env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _child(experiment_json: str, steps: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax

    from nhastar_jax import checkpoint, config, cvae, training
    exp = config.from_dict(json.loads(experiment_json), "scaling experiment")
    mesh = training.data_mesh()
    gd, params, stats = checkpoint.split_model(cvae.make_model(exp.model))
    tx = optax.adam(exp.train.learning_rate)
    state = training.replicate(mesh, {"params": params, "stats": stats, "opt": tx.init(params),
                                      "step": jnp.zeros((), jnp.int32)})
    step = training.make_train_step(gd, exp, tx, mesh)
    rng = np.random.default_rng(0)
    b, h, w = exp.train.batch_size, exp.model.height, exp.model.width
    cond = training.shard_batch(mesh, rng.integers(0, 4, (b, h, w)).astype(np.uint8))
    targ = training.shard_batch(mesh, (rng.random((b, h, w)) < 0.02).astype(np.uint8))
    state, m = step(state, cond, targ, jax.random.key(0))
    jax.block_until_ready(m)
    ts = []
    for i in range(steps):
        t = time.perf_counter()
        state, m = step(state, cond, targ, jax.random.key(i + 1))
        jax.block_until_ready(m)
        ts.append(time.perf_counter() - t)
    return {"devices": jax.device_count(), "step_s": sorted(ts)[len(ts) // 2]}


if __name__ == "__main__":
    print(json.dumps(_child(sys.argv[1], int(sys.argv[2]))))
