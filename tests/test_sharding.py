"""Data-parallel training over two forced host devices matches one device; its checkpoints
restore on one device. The two-device part runs in a subprocess (XLA_FLAGS must be set before
JAX starts)."""
import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest
from flax import nnx

from nhastar_jax import checkpoint, training
from nhastar_jax.config import Experiment, ModelConfig, TrainConfig

CHILD = textwrap.dedent("""
    import json, sys
    import jax, jax.numpy as jnp, numpy as np, optax
    from flax import nnx
    from nhastar_jax import checkpoint, cvae, training
    from nhastar_jax.config import Experiment, ModelConfig, TrainConfig
    assert jax.device_count() == 2, jax.devices()
    exp = Experiment(model=ModelConfig(height=30, width=50),
                     train=TrainConfig(batch_size=8, target="union", target_sigma_m=0.2))
    rng = np.random.default_rng(0)
    cond = rng.integers(0, 4, (2, 8, 30, 50)).astype(np.uint8)
    targ = (rng.random((2, 8, 30, 50)) < 0.05).astype(np.uint8)
    out = {}
    for n in (1, 2):
        mesh = training.data_mesh(jax.devices()[:n])
        gd, params, stats = checkpoint.split_model(cvae.make_model(exp.model))
        # SGD: Adam's first steps move every weight by ~lr * sign(g), so a weight whose
        # gradient is float noise flips by 2 lr between summation orders; SGD shows the
        # step itself (loss, gradients, BatchNorm over the whole batch) is the same
        tx = optax.sgd(0.05)
        state = training.replicate(mesh, {"params": params, "stats": stats, "opt": tx.init(params),
                                          "step": jnp.zeros((), jnp.int32)})
        step = training.make_train_step(gd, exp, tx, mesh)
        losses = []
        for i in range(2):
            c, t = training.shard_batch(mesh, cond[i]), training.shard_batch(mesh, targ[i])
            if n == 2:
                assert len(c.sharding.device_set) == 2 and c.addressable_shards[0].data.shape[0] == 4
            state, m = step(state, c, t, jax.random.key(i))
            losses.append(float(m["loss"]))
        out[n] = {"losses": losses,
                  "params": jax.tree_util.tree_map(lambda a: np.asarray(a).tolist(),
                                                   nnx.to_pure_dict(state["params"]))}
        if n == 2:
            checkpoint.save_inference_model(sys.argv[1], state["params"], state["stats"], exp, {})
    json.dump(out, open(sys.argv[2], "w"))
""")


@pytest.mark.slow
def test_two_device_steps_match_one_device_and_restore_on_one(tmp_path):
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
           "JAX_PLATFORMS": "cpu"}
    ckpt, res = tmp_path / "ckpt", tmp_path / "out.json"
    proc = subprocess.run([sys.executable, "-c", CHILD, str(ckpt), str(res)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(res.read_text())
    one, two = out["1"], out["2"]
    np.testing.assert_allclose(two["losses"], one["losses"], rtol=1e-4)
    assert one["losses"][0] != one["losses"][1]                       # the steps did something
    flat1 = jax.tree_util.tree_leaves(one["params"])
    flat2 = jax.tree_util.tree_leaves(two["params"])
    np.testing.assert_allclose(np.concatenate([np.ravel(a) for a in flat2]),
                               np.concatenate([np.ravel(a) for a in flat1]), rtol=1e-3, atol=1e-5)
    # written on two devices, restored here on one (float16 export: a loose tolerance)
    assert jax.device_count() == 1
    loaded = checkpoint.load_model(str(ckpt))
    got = jax.tree_util.tree_leaves(nnx.to_pure_dict(loaded.params))
    np.testing.assert_allclose(np.concatenate([np.ravel(a) for a in got]),
                               np.concatenate([np.ravel(a) for a in flat2]), atol=2e-3, rtol=2e-3)


def test_batch_that_does_not_split_is_refused(tmp_path):
    exp = Experiment(model=ModelConfig(height=30, width=50), train=TrainConfig(batch_size=3, target="union"))
    data = {"condition": np.zeros((6, 30, 50), np.uint8), "target": np.zeros((6, 30, 50), np.uint8),
            "split": np.array([0, 0, 0, 0, 0, 1], np.int8), "metadata": {"config_key": "k"}}
    fake = [jax.devices()[0]] * 2                       # a 2-device mesh shape is all that is checked
    try:
        training.train_and_evaluate(exp, data, str(tmp_path / "w"), progress=False, log=lambda *_: None,
                                    devices=fake)
    except training.TrainingError as e:
        assert "does not split evenly over 2 devices" in str(e)
    else:
        raise AssertionError("a batch of 3 over 2 devices was accepted")
    assert not (tmp_path / "w").exists()
