"""CVAE: shapes, the crop, the vmapped loss, training, checkpoints and their errors."""
import json
import shutil

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from nhastar_jax import cvae, training

FULL = cvae.ModelConfig()
SMALL = cvae.ModelConfig(height=30, width=50)


def test_full_size_shapes_single_and_batch():
    model = cvae.make_model(FULL)
    model.eval()
    c = cvae.encode_condition_image(np.zeros((150, 250), np.uint8))
    chex.assert_shape(c, (150, 250, 1))
    out = model.generate(c, jnp.zeros(32))
    chex.assert_shape(out, (150, 250))
    assert FULL.bottleneck_hw == (19, 32)
    gd, params, stats = training.split_model(model)
    sample = training.make_sampler(gd, FULL, num_samples=3)
    m = sample(params, stats, np.zeros((150, 250), np.uint8), jax.random.key(0))
    chex.assert_shape(m, (150, 250))
    assert float(m.min()) >= 0.0 and float(m.max()) <= 1.0
    recon, mu, logvar = jax.vmap(lambda cc, xx, e: model(cc, xx, e))(
        jnp.stack([c] * 2), jnp.zeros((2, 150, 250)), jnp.zeros((2, 32)))
    chex.assert_shape([recon, mu, logvar], [(2, 150, 250), (2, 32), (2, 32)])


def test_crop_keeps_top_left_corner():
    x = jnp.arange(152 * 256, dtype=jnp.float32).reshape(152, 256)
    y = cvae.crop(x, 150, 250)
    chex.assert_shape(y, (150, 250))
    assert float(y[0, 0]) == 0.0 and float(y[-1, -1]) == float(x[149, 249])


def _tiny_data(n=8, seed=0):
    rng = np.random.default_rng(seed)
    cond = rng.integers(0, 4, (n, 30, 50)).astype(np.uint8)
    targ = np.zeros((n, 30, 50), np.uint8)
    for i in range(n):
        r = rng.integers(5, 25)
        targ[i, r - 1:r + 2, 5:45] = 1
    return cond, targ


def _step_and_state(batch_size):
    cfg = training.TrainConfig(model=SMALL, batch_size=batch_size)
    gd, params, stats = training.split_model(cvae.make_model(SMALL))
    tx = optax.adam(1e-3)
    state = {"params": params, "stats": stats, "opt": tx.init(params), "step": jnp.zeros((), jnp.int32)}
    return training.make_train_step(gd, cfg, tx), state


def test_loss_is_finite_and_decreases_when_overfitting():
    step, state = _step_and_state(8)
    cond, targ = _tiny_data()
    losses = []
    for i in range(40):
        state, m = step(state, cond, targ, jax.random.key(i))
        losses.append(float(m["loss"]))
    assert all(np.isfinite(losses))
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])
    assert int(state["step"]) == 40


def test_train_step_compiles_once():
    step, state = _step_and_state(4)
    cond, targ = _tiny_data(4)
    for i in range(3):
        state, _ = step(state, cond, targ, jax.random.key(i))
    assert step._cache_size() == 1


def _data_dict(n=24):
    cond, targ = _tiny_data(n)
    split = np.array([0] * (n - 8) + [1] * 8, np.int8)
    return {"condition": cond, "target": targ, "split": split, "metadata": {"config_key": "test"}}


def test_checkpoint_roundtrip_and_resume_equivalence(tmp_path):
    data = _data_dict()
    cfg2 = training.TrainConfig(model=SMALL, batch_size=8, epochs=2, seed=1)
    straight = training.train_and_evaluate(cfg2, data, str(tmp_path / "a"), log=lambda *_: None)
    cfg1 = training.TrainConfig(model=SMALL, batch_size=8, epochs=1, seed=1)
    training.train_and_evaluate(cfg1, data, str(tmp_path / "b"), log=lambda *_: None)
    # pretend the 2-epoch run was interrupted after epoch 1: same config, resume
    meta_path = tmp_path / "b" / "latest" / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["train_config"] = cfg2.to_dict()
    meta_path.write_text(json.dumps(meta))
    resumed = training.train_and_evaluate(cfg2, data, str(tmp_path / "b"), resume=True, log=lambda *_: None)
    chex.assert_trees_all_close(nnx.to_pure_dict(resumed["params"]), nnx.to_pure_dict(straight["params"]),
                                atol=1e-6)
    assert [h["val_loss"] for h in resumed["history"]] == pytest.approx([h["val_loss"] for h in straight["history"]])
    # save -> restore gives identical outputs
    loaded = training.load_model(str(tmp_path / "a" / "latest"))
    cond = data["condition"][0]
    s1 = training.make_sampler(straight["graphdef"], SMALL, 2)(straight["params"], straight["stats"], cond, jax.random.key(5))
    s2 = loaded.sampler(2)(loaded.params, loaded.stats, cond, jax.random.key(5))
    np.testing.assert_array_equal(np.asarray(s1), np.asarray(s2))
    # the float16 inference export stays close
    training.save_inference_model(str(tmp_path / "inf"), loaded.params, loaded.stats, SMALL, {})
    small = training.load_model(str(tmp_path / "inf"))
    s3 = small.sampler(2)(small.params, small.stats, cond, jax.random.key(5))
    np.testing.assert_allclose(np.asarray(s3), np.asarray(s2), atol=2e-2)


def test_checkpoint_errors(tmp_path):
    with pytest.raises(training.CheckpointError, match="no checkpoint there"):
        training.load_model(str(tmp_path / "missing"))
    (tmp_path / "junk").mkdir()
    with pytest.raises(training.CheckpointError, match="not an nhastar_jax checkpoint"):
        training.load_model(str(tmp_path / "junk"))
    gd, params, stats = training.split_model(cvae.make_model(SMALL))
    training.save_inference_model(str(tmp_path / "m"), params, stats, SMALL, {})
    with pytest.raises(training.CheckpointError, match="does not match the expected"):
        training.load_model(str(tmp_path / "m"), expect=FULL)
    # metadata claims another architecture than the arrays hold
    meta = json.loads((tmp_path / "m" / "meta.json").read_text())
    meta["model"]["code_dim"] = 16
    (tmp_path / "m" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(training.CheckpointError, match="cannot restore|do not match"):
        training.load_model(str(tmp_path / "m"))
    (tmp_path / "m" / "meta.json").write_text("{broken")
    with pytest.raises(training.CheckpointError, match="corrupt checkpoint metadata"):
        training.load_model(str(tmp_path / "m"))
    training.save_inference_model(str(tmp_path / "n"), params, stats, SMALL, {})
    shutil.rmtree(tmp_path / "n" / "state")
    (tmp_path / "n" / "state").mkdir()
    with pytest.raises(training.CheckpointError, match="cannot restore"):
        training.load_model(str(tmp_path / "n"))


def test_non_finite_loss_stops_with_clear_message(tmp_path):
    data = _data_dict()
    data["target"] = data["target"].astype(np.float32)
    data["target"][0, 0, 0] = np.nan
    data["split"][:] = 0
    cfg = training.TrainConfig(model=SMALL, batch_size=24, epochs=1)
    with pytest.raises(training.TrainingError, match="non-finite loss"):
        training.train_and_evaluate(cfg, data, str(tmp_path / "nan"), log=lambda *_: None)
