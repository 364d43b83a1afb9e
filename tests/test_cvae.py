"""CVAE: shapes, the crop, the vmapped loss, training, checkpoints and their errors."""
import dataclasses
import json
import shutil

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from nhastar_jax import checkpoint, cvae, export, guidance, training
from nhastar_jax.config import Experiment, ModelConfig, TrainConfig
from random_models import random_module

FULL = ModelConfig()
SMALL = ModelConfig(height=30, width=50)


def small_exp(**train):
    return Experiment(model=SMALL, train=TrainConfig(**{"batch_size": 8, "target": "union", **train}))


@pytest.mark.slow      # Flax's own initializer compiles for ~12 s
def test_kernel_initializer_is_flax_s_default_bit_for_bit(monkeypatch):
    """`cvae.lecun_normal` draws flat (it compiles faster) but gives Flax's default initializer's
    values exactly (its draw is the only difference, and the layers take their keys the same
    way whatever the initializer), so a model trained from scratch starts where it always did;
    every kernel of a model is made by it."""
    flax_default = nnx.initializers.lecun_normal()
    for shape in [(64, 32), (4, 4, 2, 8), (3, 3, 5, 7)]:           # Linear, Conv / ConvTranspose, odd
        key = jax.random.key(sum(shape))
        np.testing.assert_array_equal(cvae.lecun_normal(key, shape), flax_default(key, shape))
    made = []
    ours = cvae.lecun_normal
    monkeypatch.setattr(cvae, "lecun_normal", lambda key, shape, dtype: made.append(tuple(shape)) or
                        ours(key, shape, dtype))
    cfg = ModelConfig(height=16, width=16, channels=(8, 8, 8))
    params = nnx.to_pure_dict(nnx.state(cvae.make_model(cfg, seed=3), nnx.Param))
    kernels = [tuple(a.shape) for path, a in jax.tree_util.tree_flatten_with_path(params)[0]
               if "kernel" in jax.tree_util.keystr(path)]
    assert len(kernels) == 13 and sorted(made) == sorted(kernels)


def test_full_size_shapes_single_and_batch():
    model = random_module(FULL, seed=0)
    model.eval()
    c = cvae.encode_condition_image(np.zeros((150, 250), np.uint8))
    chex.assert_shape(c, (150, 250, 1))
    assert FULL.bottleneck_hw == (19, 32)
    gd, params, stats = checkpoint.split_model(model)
    sample = guidance.make_sampler(gd, FULL, num_samples=3)
    m = sample(params, stats, np.zeros((150, 250), np.uint8), jax.random.key(0))
    chex.assert_shape(m, (150, 250))
    assert float(m.min()) >= 0.0 and float(m.max()) <= 1.0
    logits, mu, logvar = jax.vmap(lambda cc, xx, e: model(cc, xx, e))(
        jnp.stack([c] * 2), jnp.zeros((2, 150, 250)), jnp.zeros((2, 32)))
    chex.assert_shape([logits, mu, logvar], [(2, 150, 250), (2, 32), (2, 32)])


def test_stride_two_decoder_makes_a_half_resolution_map_repeated_onto_the_grid():
    cfg = ModelConfig(output_stride=2, loss="bce", rec_reduction="sum")
    assert cfg.output_hw == (75, 125)
    model = random_module(cfg, seed=0)
    model.eval()
    c = cvae.encode_condition_image(np.zeros((150, 250), np.uint8))
    chex.assert_shape(model.generate(c, jnp.zeros(32)), (75, 125))
    gd, params, stats = checkpoint.split_model(model)
    m = np.asarray(guidance.make_sampler(gd, cfg, 2)(params, stats, np.zeros((150, 250), np.uint8),
                                                      jax.random.key(0)))
    chex.assert_shape(m, (150, 250))
    np.testing.assert_array_equal(m[0::2, 0::2], m[1::2, 1::2])      # 2 x 2 blocks


def test_target_on_output_is_the_block_maximum():
    cfg = ModelConfig(height=5, width=7, output_stride=2)
    x = np.zeros((5, 7), np.float32)
    x[4, 6], x[1, 2] = 1.0, 0.5
    y = np.asarray(cvae.target_on_output(jnp.asarray(x), cfg))
    ref = np.zeros((3, 4), np.float32)
    ref[2, 3], ref[0, 1] = 1.0, 0.5
    np.testing.assert_array_equal(y, ref)


@pytest.mark.parametrize("sigma", [0.0, 1.5, 4.0])
def test_soft_target_matches_brute_force_distance_decay(sigma):
    rng = np.random.default_rng(3)
    trace = (rng.random((20, 31)) < 0.02).astype(np.uint8)
    trace[0, 0] = 1
    got = np.asarray(cvae.soft_target(trace, sigma))
    if sigma == 0:
        np.testing.assert_array_equal(got, trace)
        return
    r, c = np.nonzero(trace)
    yy, xx = np.mgrid[:20, :31]
    d2 = (yy[..., None] - r) ** 2 + (xx[..., None] - c) ** 2
    ref = np.exp(-d2 / (2 * sigma ** 2)).max(axis=-1)
    # exact within the 3-sigma box; beyond it the target is cut to 0 (ref below exp(-4.5))
    inside = (np.abs(yy[..., None] - r) <= np.ceil(3 * sigma)) & (np.abs(xx[..., None] - c) <= np.ceil(3 * sigma))
    ref_box = np.where(inside, np.exp(-d2 / (2 * sigma ** 2)), 0).max(axis=-1)
    np.testing.assert_allclose(got, ref_box, atol=1e-6)
    assert np.all(got <= ref + 1e-6)


@pytest.mark.parametrize("loss,reduction", [("l2", "mean"), ("bce", "sum")])
def test_example_loss_against_independent_references(loss, reduction):
    """The reconstruction term against optax's BCE and a plain mean squared error, the KL
    against a Monte-Carlo estimate of E_q[log q(z) - log N(z; 0, I)], and free bits counting
    each latent dimension's KL only above the floor."""
    cfg = ModelConfig(loss=loss, rec_reduction=reduction, beta=0.5)
    rng = np.random.default_rng(0)
    logits = jnp.asarray(rng.normal(0, 2, (4, 5)), jnp.float32)
    target = jnp.asarray(rng.random((4, 5)), jnp.float32)
    mu, logvar = (jnp.asarray(rng.normal(0, 0.7, 3), jnp.float32) for _ in range(2))
    total, rec, kl = cvae.example_loss(logits, target, mu, logvar, cfg)
    if loss == "bce":
        want = float(optax.sigmoid_binary_cross_entropy(logits, target).sum())
    else:
        want = float(np.mean((1 / (1 + np.exp(-np.asarray(logits, np.float64))) - np.asarray(target)) ** 2))
    np.testing.assert_allclose(float(rec), want, rtol=1e-5)
    z = np.asarray(mu) + np.exp(0.5 * np.asarray(logvar)) * rng.normal(size=(400_000, 3))
    log_q = (-0.5 * (np.asarray(logvar) + np.log(2 * np.pi) + (z - np.asarray(mu)) ** 2 / np.exp(np.asarray(logvar)))).sum(-1)
    log_p = (-0.5 * (np.log(2 * np.pi) + z ** 2)).sum(-1)
    np.testing.assert_allclose(float(kl), np.mean(log_q - log_p), rtol=0.02, atol=0.01)
    np.testing.assert_allclose(float(total), float(rec) + 0.5 * float(kl), rtol=1e-5)
    floor = dataclasses.replace(cfg, free_bits=10.0)            # every dimension below the floor
    np.testing.assert_allclose(float(cvae.example_loss(logits, target, mu, logvar, floor)[0]),
                               float(rec) + 0.5 * 3 * 10.0, rtol=1e-5)


def test_logvar_is_capped_above_and_linear_below():
    cfg = ModelConfig(height=30, width=50, logvar_max=3.0)
    model = random_module(cfg, seed=0)
    model.eval()
    _, hi = nnx.jit(lambda m, c, x: m.posterior(c, x))(model, jnp.full((30, 50, 1), 1e4), jnp.full((30, 50), 1e4))
    assert float(jnp.max(hi)) <= 3.0
    # below the cap the KL's gradient does not vanish: d logvar / d raw -> 1
    g = jax.grad(lambda r: cvae.cap_logvar(r, 3.0))(-20.0)
    assert float(g) > 0.999
    assert float(cvae.cap_logvar(jnp.float32(1e4), 3.0)) <= 3.0


def test_batch_targets_draw_each_scenarios_own_paths():
    traces = np.zeros((3, 4, 2, 2), np.uint8)
    for i in range(3):
        for j in range(4):
            traces[i, j] = 10 * i + j
    counts = np.array([1, 4, 2])
    rng = np.random.default_rng(0)
    seen = {i: set() for i in range(3)}
    for _ in range(50):
        got = training.batch_targets(traces, counts, np.arange(3), rng)
        for i in range(3):
            seen[i].add(int(got[i, 0, 0]) - 10 * i)
    assert seen == {0: {0}, 1: {0, 1, 2, 3}, 2: {0, 1}}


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
    exp = small_exp(batch_size=batch_size)
    gd, params, stats = checkpoint.split_model(cvae.make_model(SMALL))
    tx = optax.adam(1e-3)
    state = {"params": params, "stats": stats, "opt": tx.init(params), "step": jnp.zeros((), jnp.int32)}
    return training.make_train_step(gd, exp, tx), state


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


def test_train_step_compiles_once(caplog):
    import logging
    step, state = _step_and_state(4)
    cond, targ = _tiny_data(4)
    with jax.log_compiles(True), caplog.at_level(logging.WARNING):
        for i in range(3):
            state, _ = step(state, cond, targ, jax.random.key(i))
    compiled = [r.getMessage() for r in caplog.records
                if "Compiling" in r.getMessage() and "train_step" in r.getMessage()]
    assert len(compiled) == 1, compiled


def _data_dict(n=24, key="test"):
    cond, targ = _tiny_data(n)
    split = np.array([0] * (n - 8) + [1] * 8, np.int8)
    return {"condition": cond, "target": targ, "split": split, "metadata": {"config_key": key}}


QUIET = dict(log=lambda *_: None, progress=False)


def _sample(m, cond, k=2):
    return np.asarray(guidance.make_sampler(m.graphdef, m.config, k)(m.params, m.stats, cond, jax.random.key(5)))


@pytest.fixture(scope="module")
def one_epoch_run(tmp_path_factory):
    """A finished 1-epoch run (seed 1), trained once for the resume tests, which copy it."""
    d = tmp_path_factory.mktemp("one_epoch") / "run"
    training.train_and_evaluate(small_exp(epochs=1, seed=1), _data_dict(), str(d), **QUIET)
    return d


def test_resume_extends_a_finished_run_and_equals_a_straight_run(tmp_path, one_epoch_run):
    data = _data_dict()
    straight = training.train_and_evaluate(small_exp(epochs=2, seed=1), data, str(tmp_path / "a"), **QUIET)
    shutil.copytree(one_epoch_run, tmp_path / "b")
    # a finished 1-epoch run continues to 2 epochs: the most common reason to resume
    resumed = training.train_and_evaluate(small_exp(epochs=2, seed=1), data, str(tmp_path / "b"),
                                          resume=True, **QUIET)
    chex.assert_trees_all_close(nnx.to_pure_dict(resumed["params"]), nnx.to_pure_dict(straight["params"]),
                                atol=1e-6)
    assert [h["val_loss"] for h in resumed["history"]] == pytest.approx([h["val_loss"] for h in straight["history"]])
    # save -> restore gives identical outputs
    loaded = checkpoint.load_model(str(tmp_path / "a" / "latest"))
    cond = data["condition"][0]
    s1 = np.asarray(guidance.make_sampler(straight["graphdef"], SMALL, 2)(
        straight["params"], straight["stats"], cond, jax.random.key(5)))
    np.testing.assert_array_equal(s1, _sample(loaded, cond))
    # the float16 inference export stays close
    checkpoint.save_inference_model(str(tmp_path / "inf"), loaded.params, loaded.stats, loaded.experiment, {})
    np.testing.assert_allclose(_sample(checkpoint.load_model(str(tmp_path / "inf")), cond), s1, atol=2e-2)


@pytest.mark.parametrize("change,field", [
    (dict(seed=2), "train.seed"), (dict(batch_size=4), "train.batch_size"),
    (dict(learning_rate=1e-2), "train.learning_rate")])
def test_resume_refuses_changes_to_what_was_trained(tmp_path, one_epoch_run, change, field):
    run = tmp_path / "r"
    shutil.copytree(one_epoch_run, run)
    before = {p.relative_to(run): p.read_bytes() for p in run.rglob("*") if p.is_file()}
    with pytest.raises(checkpoint.CheckpointError, match=f"cannot resume: {field} differ"):
        training.train_and_evaluate(small_exp(epochs=2, **{"seed": 1, **change}), _data_dict(), str(run),
                                    resume=True, **QUIET)
    with pytest.raises(checkpoint.CheckpointError, match="trained on dataset test, --data is other"):
        training.train_and_evaluate(small_exp(epochs=2, seed=1), _data_dict(key="other"), str(run),
                                    resume=True, **QUIET)
    assert json.loads((run / "best" / "meta.json").read_text())["dataset"] == "test"
    after = {p.relative_to(run): p.read_bytes() for p in run.rglob("*") if p.is_file()}
    assert after == before                                          # nothing was overwritten


def _saved(tmp_path, name="m"):
    gd, params, stats = checkpoint.split_model(cvae.make_model(SMALL))
    checkpoint.save_inference_model(str(tmp_path / name), params, stats, Experiment(model=SMALL), {})
    return tmp_path / name


def test_checkpoint_errors(tmp_path):
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint there"):
        checkpoint.load_model(str(tmp_path / "missing"))
    (tmp_path / "junk").mkdir()
    with pytest.raises(checkpoint.CheckpointError, match="not an nhastar_jax checkpoint"):
        checkpoint.load_model(str(tmp_path / "junk"))
    m = _saved(tmp_path)
    with pytest.raises(checkpoint.CheckpointError, match="differs from the expected one in"):
        checkpoint.load_model(str(m), expect=FULL)
    # metadata claims another architecture than the arrays hold
    meta = json.loads((m / "meta.json").read_text())
    meta["experiment"]["model"]["code_dim"] = 16
    (m / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="do not fit this architecture|do not match"):
        checkpoint.load_model(str(m))
    (m / "meta.json").write_text("{broken")
    with pytest.raises(checkpoint.CheckpointError, match="not valid JSON"):
        checkpoint.load_model(str(m))


def test_tuned_knobs_are_stored_where_the_model_plans_and_where_its_config_is_read(tmp_path):
    from nhastar_jax import config
    m = tmp_path / "cvae_complex"
    shutil.copytree(f"{config.REPO}/checkpoints/cvae_complex", m)
    knobs = {**checkpoint.read_meta(str(m))["guidance"], "area": 0.06, "threshold": 0.35}
    checkpoint.store_guidance(str(m), knobs)
    meta = checkpoint.read_meta(str(m))                      # the checksums still hold
    assert meta["guidance"] == knobs and meta["experiment"]["guidance"] == knobs
    assert checkpoint.load_model(str(m)).guidance.area == 0.06


def _largest_data_file(ckpt):
    files = [p for p in (ckpt / "state").rglob("*") if p.is_file()]
    return max(files, key=lambda p: p.stat().st_size)


@pytest.mark.parametrize("damage", ["overwrite", "truncate", "delete"])
def test_damaged_checkpoints_are_refused_by_checksum(tmp_path, damage):
    m = _saved(tmp_path)
    f = _largest_data_file(m)
    raw = f.read_bytes()
    if damage == "overwrite":
        f.write_bytes(raw[:100] + bytes(len(raw) - 100))      # same size, data bytes zeroed
    elif damage == "truncate":
        f.write_bytes(raw[: len(raw) // 2])
    else:
        f.unlink()
    with pytest.raises(checkpoint.CheckpointError, match="corrupt checkpoint: state/") as e:
        checkpoint.load_model(str(m))
    assert "\n" not in str(e.value) and len(str(e.value)) < 300      # one line, no TensorStore dump


def test_non_finite_weights_are_refused(tmp_path):
    gd, params, stats = checkpoint.split_model(cvae.make_model(SMALL))
    pure = nnx.to_pure_dict(params)
    leaf = jax.tree_util.tree_leaves(pure)[0]
    bad = jax.tree_util.tree_map(lambda a: a.at[(0,) * a.ndim].set(jnp.inf) if a is leaf else a, pure)
    nnx.replace_by_pure_dict(params, bad)
    checkpoint.save_inference_model(str(tmp_path / "inf"), params, stats, Experiment(model=SMALL), {})
    with pytest.raises(checkpoint.CheckpointError, match="non-finite values"):
        checkpoint.load_model(str(tmp_path / "inf"))


def test_non_finite_loss_stops_with_clear_message(tmp_path):
    data = _data_dict()
    data["target"] = data["target"].astype(np.float32)
    data["target"][0, 0, 0] = np.nan
    data["split"][:] = 0
    data["split"][-1] = 1              # one validation scenario (a dataset without any is refused)
    with pytest.raises(training.TrainingError, match="non-finite loss"):
        training.train_and_evaluate(small_exp(batch_size=24, epochs=1), data, str(tmp_path / "nan"), **QUIET)


def test_export_from_refuses_an_inference_checkpoint(tmp_path):
    m = _saved(tmp_path)
    with pytest.raises(checkpoint.CheckpointError, match="--export-from needs a training checkpoint"):
        export.export_model(str(m), str(tmp_path / "out"), _data_dict(), "d.npz")
