"""Expert dataset: Hybrid A* demonstrations rasterised as (condition, target) image pairs.

Every scenario is a pure function of (seed, index, config) (`make_example`), so chunks can be
computed in any order, by any number of processes (or cluster workers), and the merged file
is byte-identical for a seed whatever the parallelism.
"""
from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import time
import zipfile

import numpy as np

from nhastar_jax import backends, checker, files, levels, problem, schema, search, world
from nhastar_jax import config as config_lib
from nhastar_jax.config import DatasetConfig, Experiment, PlannerConfig
from nhastar_jax.data import (DatasetError, diversity, experiment_of, load, pairwise_overlap,  # noqa: F401
                              rasterise_paths, scenario_at, scenario_paths, trajectory_images)

GENERATOR_VERSION = "2"
SPLITS = ("train", "val", "test")
#: Last entropy word of every dataset stream: scenario i, attempt a draws from
#: [seed, i, a, SCENARIO_TAG] and its split from [seed, i, SPLIT_TAG]. NumPy drops trailing
#: zeros of a seed list, so without a nonzero tag [seed, i, 0] would equal [seed, i]; with
#: distinct tags no dataset stream can equal another kind's (evaluate.EVAL_TAG).
SCENARIO_TAG = 0x44415441             # "DATA"
SPLIT_TAG = 0x53504C54                # "SPLT"
#: [seed, i, a, SCENARIO_TAG, HEADING_TAG]: whether (and at what heading) scenario i, attempt a
#: of the validation stream starts at a random heading (evaluate.validation_stream)
HEADING_TAG = 0x48454144              # "HEAD"


def dataset_key(exp: Experiment) -> str:
    """The key of every chunk and merged file generated with `exp` (all but the size)."""
    return config_lib.dataset_key(exp, GENERATOR_VERSION)


def split_of(seed: int, index: int, cfg: DatasetConfig) -> int:
    """0 train, 1 val, 2 test: fixed per (seed, index), so splits are disjoint by construction."""
    u = np.random.default_rng([seed, index, SPLIT_TAG]).random()
    if u < cfg.test_fraction:
        return 2
    if u < cfg.test_fraction + cfg.val_fraction:
        return 1
    return 0


def jittered(cfg: PlannerConfig, rng: np.random.Generator, jitter: float) -> PlannerConfig:
    """The expert's planner with log-uniformly jittered cost and heuristic weights."""
    c = cfg.costs
    f = lambda: float(np.exp(rng.uniform(-jitter, jitter)))  # noqa: E731
    costs = dataclasses.replace(c, reverse_factor=c.reverse_factor * f(), switch_m=c.switch_m * f(),
                                steer_w=c.steer_w * f(), steer_change_w=c.steer_change_w * f())
    # Delaying the first Reeds-Shepp shot and varying the heuristic weight lets the search
    # commit to different manoeuvres before the analytic expansion closes the gap.
    s = cfg.search
    search_cfg = dataclasses.replace(s, heuristic_weight=s.heuristic_weight * f(),
                                     analytic_every_m=s.analytic_every_m * float(rng.uniform(0.25, 1.0)))
    return dataclasses.replace(cfg, costs=costs, search=search_cfg)


def expert_paths(prob: problem.Problem, planner: PlannerConfig, rng: np.random.Generator,
                 trajectories: int, jitter: float) -> list[np.ndarray]:
    """Up to `trajectories` checked expert paths: the default search, then shuffled action
    orders with jittered weights (the list stops at the first failure). The paths are the
    search's own, without the shortcut pass: the lattice paths a guided search must find."""
    planner = dataclasses.replace(planner, search=dataclasses.replace(planner.search, shortcut_m=0.0))
    n_act = 2 * planner.motion.n_steer
    paths = []
    for k in range(trajectories):
        order = None if k == 0 else rng.permutation(n_act)
        pc = planner if k == 0 else jittered(planner, rng, jitter)
        r = search.plan(prob, pc, action_order=order)
        if not r.success or not checker.check_path(prob.query, r.path).ok:
            break
        paths.append(r.path)
    return paths


def random_heading(rng: np.random.Generator, fraction: float) -> float | None:
    """With probability `fraction` a uniformly random start heading, else None (the lot's own)."""
    return float(rng.uniform(-math.pi, math.pi)) if rng.random() < fraction else None


def start_heading(seed: int, index: int, attempt: int, exp: Experiment, fraction: float) -> float | None:
    """Scenario (index, attempt)'s start heading on the paper's lot for the validation stream
    (`evaluate.validation_stream`): random with probability `fraction`, from a stream of its own
    so that the lot's draws do not depend on it; None (the lot's 0 or 180 degrees) otherwise, and
    always None on the hard levels, which draw any heading that fits. Datasets use None."""
    if exp.level.name != "paper" or fraction <= 0:
        return None
    return random_heading(np.random.default_rng([seed, index, attempt, SCENARIO_TAG, HEADING_TAG]), fraction)


def make_example(seed: int, index: int, exp: Experiment) -> dict:
    """One dataset entry: a solvable scenario and its expert trajectories. Pure in its arguments.

    Trajectory 1 uses the default costs and action order; trajectories 2..k shuffle the action
    order (the paper's diversification) and draw jittered cost weights. A scenario any of whose
    trajectories fails or is rejected by the independent checker is resampled (counted).
    """
    cfg, planner = exp.dataset, exp.expert_planner
    pose_ok = problem.make_pose_check(planner)
    failures = 0
    for attempt in range(cfg.max_attempts):
        rng = np.random.default_rng([seed, index, attempt, SCENARIO_TAG])
        sc = levels.sample(rng, exp, pose_ok=pose_ok, name=f"s{seed}-{index}")
        paths = expert_paths(problem.prepare(sc, planner), planner, rng, cfg.trajectories,
                             cfg.cost_jitter)
        if len(paths) == cfg.trajectories:
            return {"scenario": sc, "paths": [p.astype(np.float32) for p in paths],
                    "failures": failures, "split": split_of(seed, index, cfg)}
        failures += 1
    raise DatasetError(f"scenario {index}: no solvable scenario in {cfg.max_attempts} attempts")


def example_arrays(ex: dict, cfg: DatasetConfig) -> dict:
    sc = ex["scenario"]
    return {"condition": world.condition_image(sc),
            "target": rasterise_paths(ex["paths"], sc.shape_hw, sc.origin, sc.resolution_m,
                                      cfg.thickness_px)}


# ----------------------------------------------------------------------------- chunks & files

def save_npz(path: str, arrays: dict) -> None:
    """Compressed .npz with fixed zip timestamps (same content -> same bytes), written atomically."""
    with files.atomic_path(path, "dataset file") as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name in sorted(arrays):
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asanyarray(arrays[name]), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(info, buf.getvalue())


def _ragged(items):
    """List of (n_i, ...) arrays -> (flat, offsets (len+1,))."""
    offsets = np.cumsum([0] + [len(a) for a in items]).astype(np.int64)
    flat = np.concatenate(items) if items else np.zeros((0,))
    return flat, offsets


def build_chunk(seed: int, chunk: int, exp: Experiment, n_total: int) -> dict:
    """Arrays for scenarios [chunk * chunk_size, ...) of the run."""
    cfg = exp.dataset
    lo = chunk * cfg.chunk_size
    hi = min(n_total, lo + cfg.chunk_size)
    cond, targ, starts, goals, split, obs, obs_count, paths, path_count, fails = \
        [], [], [], [], [], [], [], [], [], []
    for i in range(lo, hi):
        ex = make_example(seed, i, exp)
        arr = example_arrays(ex, cfg)
        sc = ex["scenario"]
        cond.append(arr["condition"])
        targ.append(arr["target"])
        starts.append(sc.start)
        goals.append(sc.goal)
        split.append(ex["split"])
        obs.extend(np.asarray(p, np.float32) for p in sc.obstacles)
        obs_count.append(len(sc.obstacles))
        paths.extend(ex["paths"])
        path_count.append(len(ex["paths"]))
        fails.append(ex["failures"])
    obs_flat, obs_off = _ragged(obs)
    path_flat, path_off = _ragged(paths)
    return {"index": np.arange(lo, hi), "condition": np.stack(cond), "target": np.stack(targ),
            "start": np.asarray(starts, np.float32), "goal": np.asarray(goals, np.float32),
            "split": np.asarray(split, np.int8), "obstacle_vertices": obs_flat.astype(np.float32),
            "obstacle_offsets": obs_off, "obstacles_per_scenario": np.asarray(obs_count, np.int64),
            "path_points": path_flat.astype(np.float32), "path_offsets": path_off,
            "paths_per_scenario": np.asarray(path_count, np.int64),
            "resamples": np.asarray(fails, np.int64),
            "chunk_key": np.array(dataset_key(exp))}


def chunk_path(workdir: str, chunk: int) -> str:
    return os.path.join(workdir, f"chunk_{chunk:05d}.npz")


def check_chunk(path: str, exp: Experiment, chunk: int, n_total: int) -> bool:
    """True if a finished chunk for this run exists; raise if it is corrupt or mismatched."""
    if not os.path.exists(path):
        return False
    try:
        with np.load(path) as z:
            key, index = str(z["chunk_key"]), z["index"]
    except Exception as e:  # zipfile/npy errors of all kinds
        raise DatasetError(f"{path}: corrupt chunk ({type(e).__name__}: {e}); delete it to "
                           f"regenerate") from e
    lo = chunk * exp.dataset.chunk_size
    want = np.arange(lo, min(n_total, lo + exp.dataset.chunk_size))
    if key != dataset_key(exp) or not np.array_equal(index, want):
        raise DatasetError(f"{path}: chunk from a different run (config key {key} vs "
                           f"{dataset_key(exp)}, or other indices); use another --workdir or delete it")
    return True


def write_chunk(seed: int, chunk: int, exp: Experiment, n_total: int, workdir: str) -> int:
    """Build one chunk and write it atomically; returns its number of scenarios. This is the
    unit of work of every backend (local processes, or a task on a cluster)."""
    arrays = build_chunk(seed, chunk, exp, n_total)
    save_npz(chunk_path(workdir, chunk), arrays)
    return len(arrays["index"])


def check_output_path(out: str) -> None:
    """Refuse an output path before any work (a directory, under a file, not writable)."""
    try:
        files.check_output(out, "dataset")
    except files.OutputError as e:
        raise DatasetError(str(e)) from e


BACKENDS = ("local", "ray")


def generate(exp: Experiment, out: str, workers: int | None = None, workdir: str | None = None,
             progress: bool = False, backend: str = "local", ray_address: str | None = None,
             pin: bool = False) -> dict:
    """Generate (or resume) the dataset `exp.dataset` describes and merge it into `out` (.npz).

    `backend` "local" runs chunks in `workers` processes; "ray" runs each chunk as a Ray task
    (`write_chunk`, which writes its file atomically), on the cluster at `ray_address` or on
    a local Ray instance of `workers` CPUs. On a cluster of several machines the chunk folder
    must be storage every node sees. Either way the merged file is the same, byte for byte.

    With `pin` (make_dataset.py) each local worker process plans on a core of its own, and a
    single worker on one core (`nhastar_jax.runtime`: XLA's thread pool then does not split the
    search's tiny computations across cores).

    Returns the metadata.

    Raises:
      DatasetError: bad sizes, unwritable output, corrupt or mismatched chunks, Ray missing;
        before work.
    """
    from tqdm.auto import tqdm
    cfg = exp.dataset
    schema.check(cfg, "dataset", DatasetError)
    if backend not in BACKENDS:
        raise DatasetError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "ray":
        backends.import_ray()
    elif ray_address:
        raise DatasetError("--ray-address needs --backend ray")
    workers = (os.cpu_count() or 1) if workers is None else workers
    if workers < 1:
        raise DatasetError(f"workers must be >= 1, got {workers}")
    check_output_path(out)
    workdir = workdir or f"{os.path.splitext(os.path.abspath(out))[0]}.chunks"
    if os.path.exists(workdir) and not os.path.isdir(workdir):
        raise DatasetError(f"{workdir}: chunk folder path is a file")
    os.makedirs(workdir, exist_ok=True)
    n_chunks = math.ceil(cfg.num_scenarios / cfg.chunk_size)
    todo = [c for c in range(n_chunks)
            if not check_chunk(chunk_path(workdir, c), exp, c, cfg.num_scenarios)]
    t0 = time.perf_counter()
    jobs = [(cfg.seed, c, exp, cfg.num_scenarios, workdir) for c in todo]
    done = cfg.num_scenarios - sum(min(cfg.chunk_size, cfg.num_scenarios - c * cfg.chunk_size) for c in todo)
    with tqdm(total=cfg.num_scenarios, initial=done, desc="scenarios", disable=not progress) as bar:
        if backend == "ray":
            backends.run_ray(write_chunk, jobs, workers, ray_address, bar.update)
        else:
            backends.run_local(write_chunk, jobs, workers, pin, bar.update)
    gen_time = time.perf_counter() - t0
    meta = merge(exp, workdir, out, n_chunks)
    meta["generation_time_s_this_run"] = gen_time
    meta["chunks_generated_this_run"] = len(todo)
    return meta


def merge(exp: Experiment, workdir: str, out: str, n_chunks: int) -> dict:
    parts = []
    for c in range(n_chunks):
        with np.load(chunk_path(workdir, c)) as z:
            parts.append({k: z[k] for k in z.files})
    cat = lambda k: np.concatenate([p[k] for p in parts])  # noqa: E731

    def ragged_cat(flat_key, off_key):
        flats, offs, base = [], [np.zeros(1, np.int64)], 0
        for p in parts:
            flats.append(p[flat_key])
            offs.append(p[off_key][1:] + base)
            base += int(p[off_key][-1])
        return np.concatenate(flats), np.concatenate(offs)
    obs_v, obs_o = ragged_cat("obstacle_vertices", "obstacle_offsets")
    path_p, path_o = ragged_cat("path_points", "path_offsets")
    split = cat("split")
    cfg = exp.dataset
    gen = dataclasses.replace(exp, model=config_lib.ModelConfig(), train=config_lib.TrainConfig(),
                              guidance=config_lib.GuidanceConfig(), description="")
    meta = {"generator_version": GENERATOR_VERSION, "config": schema.to_dict(cfg),
            "experiment": gen.to_dict(), "config_key": dataset_key(exp), "seed": cfg.seed,
            "num_scenarios": int(len(split)),
            "counts": {s: int(np.sum(split == i)) for i, s in enumerate(SPLITS)},
            "resampled_unsolvable": int(cat("resamples").sum()),
            "image_shape": list(parts[0]["condition"].shape[1:]),
            "layout": "rows are y upwards (origin='lower'), 0.1 m pixels"}
    arrays = {"index": cat("index"), "condition": cat("condition"), "target": cat("target"),
              "start": cat("start"), "goal": cat("goal"), "split": split,
              "obstacle_vertices": obs_v, "obstacle_offsets": obs_o,
              "obstacles_per_scenario": cat("obstacles_per_scenario"),
              "path_points": path_p, "path_offsets": path_o,
              "paths_per_scenario": cat("paths_per_scenario"),
              "metadata": np.array(json.dumps(meta, sort_keys=True))}
    save_npz(out, arrays)
    return meta
