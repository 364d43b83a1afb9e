"""Expert dataset: tiny runs check images, splits, determinism across workers and resume."""
import dataclasses
import math
import os

import numpy as np
import pytest

from nhastar_jax import checker, dataset, evaluate, world
from nhastar_jax.config import DatasetConfig, Experiment

CFG = DatasetConfig(num_scenarios=4, trajectories=2, seed=3, chunk_size=2)
EXP = Experiment(dataset=CFG)


def with_dataset(**kw):
    return dataclasses.replace(EXP, dataset=dataclasses.replace(CFG, **kw))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "tiny.npz"
    meta = dataset.generate(EXP, str(out), workers=1)
    return str(out), meta


def test_shapes_dtypes_and_metadata(tiny):
    out, meta = tiny
    d = dataset.load(out)
    assert d["condition"].shape == (4, 150, 250) and d["condition"].dtype == np.uint8
    assert d["target"].shape == (4, 150, 250) and d["target"].dtype == np.uint8
    assert set(np.unique(d["target"])) <= {0, 1}
    assert d["metadata"]["generator_version"] == dataset.GENERATOR_VERSION
    assert d["metadata"]["config"]["seed"] == 3 and d["metadata"]["num_scenarios"] == 4
    assert list(d["paths_per_scenario"]) == [2, 2, 2, 2]


def test_condition_marks_start_goal_and_paths_are_valid(tiny):
    d = dataset.load(tiny[0])
    for i in range(4):
        sc = dataset.scenario_at(d, i)
        cond = d["condition"][i]
        for v, pose in ((2, sc.start), (3, sc.goal)):
            assert cond[int(pose[1] / 0.1), int(pose[0] / 0.1)] == v
        np.testing.assert_array_equal(cond, world.condition_image(sc))
        for p in dataset.scenario_paths(d, i):
            assert checker.check_path(sc, p.astype(np.float64)).ok


def test_target_pixels_lie_on_stored_paths(tiny):
    d = dataset.load(tiny[0])
    for i in range(4):
        paths = dataset.scenario_paths(d, i)
        rows, cols = np.nonzero(d["target"][i])
        centres = np.c_[(cols + 0.5) * 0.1, (rows + 0.5) * 0.1]
        pts = np.concatenate([p[:, :2] for p in paths])
        near = np.min(np.hypot(centres[:, None, 0] - pts[None, :, 0], centres[:, None, 1] - pts[None, :, 1]), axis=1)
        # within the dilation radius (1 px) plus half a pixel diagonal and the 0.1 m point spacing
        assert near.max() <= 0.1 * (1 + 0.71) + 0.05 + 1e-6
        again = dataset.rasterise_paths(paths, (150, 250), (0, 0), 0.1, CFG.thickness_px)
        np.testing.assert_array_equal(again, d["target"][i])


def test_splits_of_a_generated_set_are_disjoint_scenarios(tmp_path):
    exp = with_dataset(num_scenarios=30, trajectories=1, chunk_size=10, val_fraction=0.3, test_fraction=0.3)
    d = dataset.load(dataset.generate(exp, str(tmp_path / "s.npz"), workers=1) and str(tmp_path / "s.npz"))
    idx, split = d["index"], d["split"]
    groups = [set(idx[split == k].tolist()) for k in (0, 1, 2)]
    assert all(groups) and sum(map(len, groups)) == len(set(idx.tolist())) == 30     # a partition
    # and the scenarios behind the indices differ across splits (no repeated lot in two splits)
    keys = [tuple(np.round(np.r_[d["start"][i], d["goal"][i]], 4)) for i in range(30)]
    by_split = [{keys[i] for i in range(30) if split[i] == k} for k in (0, 1, 2)]
    assert not (by_split[0] & by_split[1]) and not (by_split[0] & by_split[2]) and not (by_split[1] & by_split[2])


def test_heldout_stream_never_equals_a_dataset_stream():
    # numpy drops trailing zeros of a seed list: a dataset run with --seed EVAL_STREAM would hit
    # [EVAL_STREAM, i, 0] == [EVAL_STREAM, i] without the tag words
    ev = np.random.default_rng([evaluate.EVAL_STREAM, 3, evaluate.EVAL_TAG]).random(4)
    ds = np.random.default_rng([evaluate.EVAL_STREAM, 3, 0, dataset.SCENARIO_TAG]).random(4)
    assert not np.allclose(ev, ds)
    assert len({evaluate.EVAL_TAG, dataset.SCENARIO_TAG, dataset.SPLIT_TAG}) == 3 and 0 not in (
        evaluate.EVAL_TAG, dataset.SCENARIO_TAG, dataset.SPLIT_TAG)


def test_same_bytes_with_one_and_two_workers(tiny, tmp_path):
    out2 = tmp_path / "two.npz"
    dataset.generate(EXP, str(out2), workers=2, pin=True)      # make_dataset's way: a core per worker
    assert open(tiny[0], "rb").read() == open(out2, "rb").read()


@pytest.mark.slow
def test_ray_backend_gives_the_same_bytes_and_resumes(tiny, tmp_path):
    """A local 2-CPU Ray instance, one task per chunk; then a resume that skips finished chunks."""
    ray = pytest.importorskip("ray", reason="the cluster extra: pip install -e '.[cluster]'")
    out, work = tmp_path / "ray.npz", tmp_path / "ray.chunks"
    # one Ray instance for both runs, as on a cluster that outlives one job (generate joins an
    # initialised Ray instead of starting its own; starting one is ~10 s of the suite)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    try:
        meta = dataset.generate(EXP, str(out), workers=2, backend="ray", workdir=str(work))
        assert meta["chunks_generated_this_run"] == 2
        assert open(tiny[0], "rb").read() == open(out, "rb").read()
        os.remove(dataset.chunk_path(str(work), 1))                 # as if interrupted after chunk 0
        again = dataset.generate(EXP, str(out), workers=2, backend="ray", workdir=str(work))
        assert again["chunks_generated_this_run"] == 1
        assert open(tiny[0], "rb").read() == open(out, "rb").read()
        assert ray.is_initialized()                                  # a Ray it did not start is left running
    finally:
        ray.shutdown()


def test_ray_backend_without_ray_says_how_to_install(tmp_path, monkeypatch):
    import builtins
    real = builtins.__import__

    def no_ray(name, *a, **k):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real(name, *a, **k)
    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(dataset.DatasetError, match=r"pip install -e '\.\[cluster\]'"):
        dataset.generate(EXP, str(tmp_path / "a.npz"), backend="ray")
    assert not list(tmp_path.iterdir())                          # refused before any work
    with pytest.raises(dataset.DatasetError, match="--ray-address needs --backend ray"):
        dataset.generate(EXP, str(tmp_path / "a.npz"), ray_address="auto")


def test_resume_after_interruption_completes_the_set(tiny, tmp_path):
    out = tmp_path / "r.npz"
    work = tmp_path / "r.chunks"
    # simulate an interrupted run: only chunk 0 was finished
    os.makedirs(work)
    dataset.save_npz(dataset.chunk_path(str(work), 0), dataset.build_chunk(CFG.seed, 0, EXP, CFG.num_scenarios))
    meta = dataset.generate(EXP, str(out), workers=1, workdir=str(work))
    assert meta["chunks_generated_this_run"] == 1
    assert open(out, "rb").read() == open(tiny[0], "rb").read()


def test_bad_input_errors(tmp_path):
    with pytest.raises(dataset.DatasetError, match="field 'num_scenarios' must be at least 1"):
        dataset.generate(with_dataset(num_scenarios=0), str(tmp_path / "a.npz"))
    with pytest.raises(dataset.DatasetError, match="workers must be >= 1"):
        dataset.generate(EXP, str(tmp_path / "a.npz"), workers=-1)
    with pytest.raises(dataset.DatasetError, match="is a file, not a directory"):
        (tmp_path / "file").write_text("x")
        dataset.generate(EXP, str(tmp_path / "file" / "a.npz"))
    (tmp_path / "outdir").mkdir()
    with pytest.raises(dataset.DatasetError, match="dataset path is a directory"):
        dataset.generate(EXP, str(tmp_path / "outdir"))
    assert not list(tmp_path.glob("outdir*.chunks")) and not list(tmp_path.glob("*.tmp*"))   # before any work
    work = tmp_path / "w"
    work.mkdir()
    (work / "chunk_00000.npz").write_bytes(b"garbage")
    with pytest.raises(dataset.DatasetError, match="corrupt chunk"):
        dataset.generate(EXP, str(tmp_path / "b.npz"), workdir=str(work))
    other = with_dataset(seed=4)
    work2 = tmp_path / "w2"
    work2.mkdir()
    dataset.save_npz(dataset.chunk_path(str(work2), 0), {"chunk_key": np.array(dataset.dataset_key(other)),
                                                          "index": np.arange(2)})
    with pytest.raises(dataset.DatasetError, match="different run"):
        dataset.generate(EXP, str(tmp_path / "c.npz"), workdir=str(work2))
    (tmp_path / "rand.npz").write_bytes(np.random.default_rng(0).bytes(5000))
    with pytest.raises(dataset.DatasetError, match="not a readable .npz dataset") as e:
        dataset.load(str(tmp_path / "rand.npz"))
    assert "allow_pickle" not in str(e.value)


def test_the_key_hashes_everything_that_generated_the_data():
    from nhastar_jax.config import SearchConfig
    from nhastar_jax.motion import Costs, Vehicle
    from nhastar_jax.world import LotConfig
    base = dataset.dataset_key(EXP)
    for changed in (dataclasses.replace(EXP, lot=LotConfig(occupied_prob=0.5)),
                    dataclasses.replace(EXP, vehicle=Vehicle(width_m=1.8)),
                    dataclasses.replace(EXP, search=SearchConfig(analytic_every_m=4.0)),
                    dataclasses.replace(EXP, costs=Costs(switch_m=2.0)),
                    with_dataset(thickness_px=2)):
        assert dataset.dataset_key(changed) != base
    assert dataset.dataset_key(with_dataset(num_scenarios=99)) == base       # size is not part of it


def test_pairwise_overlap_measures_diversity():
    a = np.c_[np.linspace(2, 10, 81), np.full(81, 5.0), np.zeros(81), np.ones(81)]
    b = a.copy()
    b[:, 1] = 10.0
    assert dataset.pairwise_overlap([a, a, a], (150, 250), (0, 0), 0.1) == 1.0
    assert dataset.pairwise_overlap([a, b], (150, 250), (0, 0), 0.1) == 0.0
    assert 0.0 < dataset.pairwise_overlap([a, a, b], (150, 250), (0, 0), 0.1) < 1.0


def test_the_validation_stream_is_the_validation_indices_first_draws():
    """evaluate.validation_stream: the first n indices the dataset config puts in validation,
    each drawn from its first seed stream, the same on every call; a config without a validation
    split is refused, naming the field (the scan would never end)."""
    from nhastar_jax import config as config_lib
    from nhastar_jax.schema import ConfigError
    exp = config_lib.load("configs/default.json")
    lots = evaluate.validation_stream(3, exp)
    d = exp.dataset
    assert [i for i, _ in lots] == [i for i in range(200) if dataset.split_of(d.seed, i, d) == 1][:3]
    again = evaluate.validation_stream(3, exp)
    assert all(np.array_equal(a.start, b.start) and np.array_equal(a.goal, b.goal)
               for (_, a), (_, b) in zip(lots, again))
    no_val = dataclasses.replace(exp, dataset=dataclasses.replace(d, val_fraction=0.0))
    with pytest.raises(ConfigError, match="field 'val_fraction' is 0"):
        evaluate.validation_stream(1, no_val)


def test_the_paper_lot_s_validation_stream_mixes_headings_as_the_held_out_stream_does():
    """On the paper's lot about half the validation-stream lots get a uniformly random start
    heading (the held-out stream's mix; the dataset has 0 and 180 degrees only); the goal slot
    and the parked cars are the same draws as without them."""
    from nhastar_jax import config as config_lib
    exp = config_lib.load("configs/default.json")
    axis = lambda h: min(abs(h), abs(abs(h) - math.pi)) < 1e-9             # noqa: E731
    plain = evaluate.validation_stream(40, exp, random_heading_fraction=0.0)
    mixed = evaluate.validation_stream(40, exp)
    assert all(axis(sc.start[2]) for _, sc in plain)
    n_random = sum(not axis(sc.start[2]) for _, sc in mixed)
    assert 10 <= n_random <= 30, n_random
    for (i, a), (j, b) in zip(plain, mixed):
        assert i == j and np.array_equal(a.goal, b.goal) and len(a.obstacles) == len(b.obstacles)
        assert all(np.array_equal(p, q) for p, q in zip(a.obstacles, b.obstacles))
