"""Expert dataset: tiny runs check images, splits, determinism across workers and resume."""
import os

import numpy as np
import pytest

from nhastar_jax import checker, dataset, world

CFG = dataset.DatasetConfig(num_scenarios=4, trajectories=2, seed=3, chunk_size=2)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "tiny.npz"
    meta = dataset.generate(CFG, str(out), workers=1)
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


def test_splits_are_disjoint_by_construction():
    cfg = dataset.DatasetConfig()
    s = np.array([dataset.split_of(0, i, cfg) for i in range(2000)])
    assert set(np.unique(s)) == {0, 1, 2}
    assert 0.06 < np.mean(s == 2) < 0.14 and 0.06 < np.mean(s == 1) < 0.14
    # the split of an index never depends on anything but (seed, index)
    assert all(dataset.split_of(0, i, cfg) == s[i] for i in range(0, 2000, 97))


def test_same_bytes_with_one_and_two_workers(tiny, tmp_path):
    out2 = tmp_path / "two.npz"
    dataset.generate(CFG, str(out2), workers=2)
    assert open(tiny[0], "rb").read() == open(out2, "rb").read()


def test_resume_after_interruption_completes_the_set(tiny, tmp_path):
    out = tmp_path / "r.npz"
    work = tmp_path / "r.chunks"
    # simulate an interrupted run: only chunk 0 was finished
    os.makedirs(work)
    dataset.save_npz(dataset.chunk_path(str(work), 0), dataset.build_chunk(CFG.seed, 0, CFG, CFG.num_scenarios))
    meta = dataset.generate(CFG, str(out), workers=1, workdir=str(work))
    assert meta["chunks_generated_this_run"] == 1
    assert open(out, "rb").read() == open(tiny[0], "rb").read()


def test_bad_input_errors(tmp_path):
    with pytest.raises(dataset.DatasetError, match="num_scenarios must be >= 1"):
        dataset.generate(dataset.DatasetConfig(num_scenarios=0), str(tmp_path / "a.npz"))
    with pytest.raises(dataset.DatasetError, match="workers must be >= 1"):
        dataset.generate(CFG, str(tmp_path / "a.npz"), workers=-1)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    if not os.access(ro, os.W_OK):       # root ignores permissions; then this case cannot be made
        with pytest.raises(dataset.DatasetError, match="not writable"):
            dataset.generate(CFG, str(ro / "a.npz"))
    with pytest.raises(dataset.DatasetError, match="cannot create output directory"):
        (tmp_path / "file").write_text("x")
        dataset.generate(CFG, str(tmp_path / "file" / "a.npz"))
    work = tmp_path / "w"
    work.mkdir()
    (work / "chunk_00000.npz").write_bytes(b"garbage")
    with pytest.raises(dataset.DatasetError, match="corrupt chunk"):
        dataset.generate(CFG, str(tmp_path / "b.npz"), workdir=str(work))
    other = dataset.DatasetConfig(num_scenarios=4, trajectories=2, seed=4, chunk_size=2)
    work2 = tmp_path / "w2"
    work2.mkdir()
    dataset.save_npz(dataset.chunk_path(str(work2), 0), {"chunk_key": np.array(other.key()), "index": np.arange(2)})
    with pytest.raises(dataset.DatasetError, match="different run"):
        dataset.generate(CFG, str(tmp_path / "c.npz"), workdir=str(work2))


def test_pairwise_overlap_measures_diversity():
    a = np.c_[np.linspace(2, 10, 81), np.full(81, 5.0), np.zeros(81), np.ones(81)]
    b = a.copy()
    b[:, 1] = 10.0
    assert dataset.pairwise_overlap([a, a, a], (150, 250), (0, 0), 0.1) == 1.0
    assert dataset.pairwise_overlap([a, b], (150, 250), (0, 0), 0.1) == 0.0
    assert 0.0 < dataset.pairwise_overlap([a, a, b], (150, 250), (0, 0), 0.1) < 1.0
