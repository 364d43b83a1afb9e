"""Expert dataset: Hybrid A* demonstrations rasterised as (condition, target) image pairs.

Every scenario is a pure function of (seed, index, config) (`make_example`), so chunks can be
computed in any order, by any number of processes (or cluster workers), and the merged file
is byte-identical for a seed whatever the parallelism.
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import time
import zipfile

import numpy as np

from nhastar_jax import checker, search, world

GENERATOR_VERSION = "1"
SPLITS = ("train", "val", "test")


class DatasetError(ValueError):
    """Bad dataset arguments, or an existing chunk that is corrupt or from another run."""


@dataclasses.dataclass(frozen=True)
class DatasetConfig:
    """What a dataset contains.

    Attributes:
      num_scenarios, trajectories: the paper's 1,000 x 5.
      seed: base seed; scenario i uses the stream (seed, i, attempt).
      chunk_size: scenarios per resumable chunk file.
      thickness_px: target lines are dilated by this radius in pixels (1 -> 3 px wide).
      cost_jitter: log-spread of the random cost weights and heuristic weight of trajectories
        2..k, which also shoot Reeds-Shepp curves on a random, denser schedule (README: with a
        deterministic search, shuffling the action order alone gave identical paths).
      val_fraction, test_fraction: split by scenario, decided by a hash of (seed, index).
      max_attempts: resamples of an index whose scenario the planner cannot solve.
    """
    num_scenarios: int = 1000
    trajectories: int = 5
    seed: int = 0
    chunk_size: int = 25
    thickness_px: int = 1
    cost_jitter: float = 0.5
    val_fraction: float = 0.1
    test_fraction: float = 0.1
    max_attempts: int = 20

    def validate(self) -> None:
        if self.num_scenarios < 1:
            raise DatasetError(f"num_scenarios must be >= 1, got {self.num_scenarios}")
        if self.trajectories < 1:
            raise DatasetError(f"trajectories must be >= 1, got {self.trajectories}")
        if self.chunk_size < 1 or self.thickness_px < 0 or self.max_attempts < 1:
            raise DatasetError("chunk_size and max_attempts must be >= 1, thickness_px >= 0")
        if not (0 <= self.val_fraction and 0 <= self.test_fraction
                and self.val_fraction + self.test_fraction < 1):
            raise DatasetError("val_fraction + test_fraction must lie in [0, 1)")

    def key(self) -> str:
        """Hash of everything that determines the bytes of a chunk."""
        d = dataclasses.asdict(self)
        d.pop("num_scenarios")
        return hashlib.sha256(json.dumps([GENERATOR_VERSION, d], sort_keys=True).encode()).hexdigest()[:16]


def split_of(seed: int, index: int, cfg: DatasetConfig) -> int:
    """0 train, 1 val, 2 test: fixed per (seed, index), so splits are disjoint by construction."""
    u = np.random.default_rng([seed, index, 7919]).random()
    if u < cfg.test_fraction:
        return 2
    if u < cfg.test_fraction + cfg.val_fraction:
        return 1
    return 0


def rasterise_paths(paths, shape_hw, origin, resolution_m, thickness_px: int) -> np.ndarray:
    """(H, W) uint8: 1 on pixels the rear-axle traces of `paths` pass over, dilated."""
    h, w = shape_hw
    img = np.zeros((h, w), dtype=bool)
    for p in paths:
        xy = np.asarray(p)[:, :2]
        # densify to a fraction of a pixel so the trace is continuous
        seg = np.hypot(*np.diff(xy, axis=0).T)
        n = np.maximum(1, np.ceil(seg / (0.5 * resolution_m))).astype(int)
        pts = [xy[:1]] + [a + (b - a) * (np.arange(1, k + 1) / k)[:, None]
                          for a, b, k in zip(xy[:-1], xy[1:], n)]
        pts = np.concatenate(pts)
        col = np.floor((pts[:, 0] - origin[0]) / resolution_m).astype(int)
        row = np.floor((pts[:, 1] - origin[1]) / resolution_m).astype(int)
        ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        img[row[ok], col[ok]] = True
    if thickness_px > 0:
        r = thickness_px
        out = img.copy()
        for dr in range(-r, r + 1):
            for dc in range(-r, r + 1):
                if dr * dr + dc * dc <= r * r:
                    out |= np.roll(np.roll(img, dr, axis=0), dc, axis=1) & _roll_valid(h, w, dr, dc)
        img = out
    return img.astype(np.uint8)


def _roll_valid(h, w, dr, dc):
    m = np.ones((h, w), dtype=bool)
    if dr > 0:
        m[:dr] = False
    elif dr < 0:
        m[dr:] = False
    if dc > 0:
        m[:, :dc] = False
    elif dc < 0:
        m[:, dc:] = False
    return m


def _jittered(cfg: search.PlannerConfig, rng: np.random.Generator, jitter: float) -> search.PlannerConfig:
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


def make_example(seed: int, index: int, cfg: DatasetConfig,
                 planner: search.PlannerConfig = search.PlannerConfig(),
                 lot: world.LotConfig = world.LotConfig()) -> dict:
    """One dataset entry: a solvable scenario and its expert trajectories. Pure in its arguments.

    Trajectory 1 uses the default costs and action order; trajectories 2..k shuffle the action
    order (the paper's diversification) and draw jittered cost weights. A scenario any of whose
    trajectories fails or is rejected by the independent checker is resampled (counted).
    """
    pose_ok = search.make_pose_check(planner)
    n_act = 2 * planner.motion.n_steer
    failures = 0
    for attempt in range(cfg.max_attempts):
        rng = np.random.default_rng([seed, index, attempt])
        sc = world.sample_scenario(rng, lot, pose_ok=pose_ok, name=f"s{seed}-{index}")
        problem = search.prepare(sc, planner)
        paths, times = [], []
        for k in range(cfg.trajectories):
            order = None if k == 0 else rng.permutation(n_act)
            pc = planner if k == 0 else _jittered(planner, rng, cfg.cost_jitter)
            r = search.plan(problem, pc, action_order=order)
            if not r.success or not checker.check_path(sc, r.path).ok:
                break
            paths.append(r.path.astype(np.float32))
            times.append(r.time_s)
        if len(paths) == cfg.trajectories:
            return {"scenario": sc, "paths": paths, "failures": failures, "plan_time_s": times,
                    "split": split_of(seed, index, cfg)}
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
    tmp = f"{path}.tmp{os.getpid()}"
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue())
    os.replace(tmp, path)


def _ragged(items):
    """List of (n_i, ...) arrays -> (flat, offsets (len+1,))."""
    offsets = np.cumsum([0] + [len(a) for a in items]).astype(np.int64)
    flat = np.concatenate(items) if items else np.zeros((0,))
    return flat, offsets


def build_chunk(seed: int, chunk: int, cfg: DatasetConfig, n_total: int,
                planner: search.PlannerConfig = search.PlannerConfig()) -> dict:
    """Arrays for scenarios [chunk * chunk_size, ...) of the run."""
    lo = chunk * cfg.chunk_size
    hi = min(n_total, lo + cfg.chunk_size)
    cond, targ, starts, goals, split, obs, obs_count, paths, path_count, fails, ptimes = \
        [], [], [], [], [], [], [], [], [], [], []
    for i in range(lo, hi):
        ex = make_example(seed, i, cfg, planner)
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
        ptimes.extend(ex["plan_time_s"])
    obs_flat, obs_off = _ragged(obs)
    path_flat, path_off = _ragged(paths)
    return {"index": np.arange(lo, hi), "condition": np.stack(cond), "target": np.stack(targ),
            "start": np.asarray(starts, np.float32), "goal": np.asarray(goals, np.float32),
            "split": np.asarray(split, np.int8), "obstacle_vertices": obs_flat.astype(np.float32),
            "obstacle_offsets": obs_off, "obstacles_per_scenario": np.asarray(obs_count, np.int64),
            "path_points": path_flat.astype(np.float32), "path_offsets": path_off,
            "paths_per_scenario": np.asarray(path_count, np.int64),
            "resamples": np.asarray(fails, np.int64),
            "plan_time_s": np.asarray(ptimes, np.float64),
            "chunk_key": np.array(cfg.key())}


def chunk_path(workdir: str, chunk: int) -> str:
    return os.path.join(workdir, f"chunk_{chunk:05d}.npz")


def check_chunk(path: str, cfg: DatasetConfig, chunk: int, n_total: int) -> bool:
    """True if a finished chunk for this run exists; raise if it is corrupt or mismatched."""
    if not os.path.exists(path):
        return False
    try:
        with np.load(path) as z:
            key, index = str(z["chunk_key"]), z["index"]
    except Exception as e:  # zipfile/npy errors of all kinds
        raise DatasetError(f"{path}: corrupt chunk ({type(e).__name__}: {e}); delete it to "
                           f"regenerate") from e
    lo = chunk * cfg.chunk_size
    want = np.arange(lo, min(n_total, lo + cfg.chunk_size))
    if key != cfg.key() or not np.array_equal(index, want):
        raise DatasetError(f"{path}: chunk from a different run (config key {key} vs "
                           f"{cfg.key()}, or other indices); use another --workdir or delete it")
    return True


def _chunk_job(args):
    seed, chunk, cfg, n_total, workdir, planner = args
    arrays = build_chunk(seed, chunk, cfg, n_total, planner)
    save_npz(chunk_path(workdir, chunk), arrays)
    return chunk, len(arrays["index"])


def generate(cfg: DatasetConfig, out: str, workers: int | None = None, workdir: str | None = None,
             planner: search.PlannerConfig = search.PlannerConfig(), progress=None) -> dict:
    """Generate (or resume) the dataset and merge it into `out` (.npz). Returns the metadata.

    Raises:
      DatasetError: bad sizes, unwritable output, corrupt or mismatched chunks — before work.
    """
    cfg.validate()
    workers = os.cpu_count() or 1 if workers is None else workers
    if workers < 1:
        raise DatasetError(f"workers must be >= 1, got {workers}")
    out_dir = os.path.dirname(os.path.abspath(out))
    try:
        os.makedirs(out_dir, exist_ok=True)
    except OSError as e:
        raise DatasetError(f"{out}: cannot create output directory ({e.strerror})") from e
    if not os.access(out_dir, os.W_OK) or (os.path.exists(out) and not os.access(out, os.W_OK)):
        raise DatasetError(f"{out}: output path is not writable")
    workdir = workdir or f"{os.path.splitext(os.path.abspath(out))[0]}.chunks"
    os.makedirs(workdir, exist_ok=True)
    n_chunks = math.ceil(cfg.num_scenarios / cfg.chunk_size)
    todo = [c for c in range(n_chunks)
            if not check_chunk(chunk_path(workdir, c), cfg, c, cfg.num_scenarios)]
    t0 = time.perf_counter()
    jobs = [(cfg.seed, c, cfg, cfg.num_scenarios, workdir, planner) for c in todo]
    done = cfg.num_scenarios - sum(min(cfg.chunk_size, cfg.num_scenarios - c * cfg.chunk_size) for c in todo)
    if progress:
        progress.update(done)
    if workers == 1 or len(jobs) <= 1:
        for j in jobs:
            _, n = _chunk_job(j)
            if progress:
                progress.update(n)
    else:
        import multiprocessing as mp
        with mp.get_context("spawn").Pool(workers) as pool:
            for _, n in pool.imap_unordered(_chunk_job, jobs):
                if progress:
                    progress.update(n)
    gen_time = time.perf_counter() - t0
    meta = merge(cfg, workdir, out, n_chunks)
    meta["generation_time_s_this_run"] = gen_time
    meta["chunks_generated_this_run"] = len(todo)
    return meta


def merge(cfg: DatasetConfig, workdir: str, out: str, n_chunks: int) -> dict:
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
    ptimes = cat("plan_time_s")
    meta = {"generator_version": GENERATOR_VERSION, "config": dataclasses.asdict(cfg),
            "config_key": cfg.key(), "seed": cfg.seed, "num_scenarios": int(len(split)),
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
    # Timings differ from run to run, so they are returned but kept out of the file's bytes.
    meta["expert_plan_time_s"] = {"mean": float(ptimes.mean()), "max": float(ptimes.max())}
    return meta


def load(path: str) -> dict:
    """Load a merged dataset; `metadata` is parsed from JSON."""
    try:
        z = np.load(path)
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise DatasetError(f"{path}: cannot read dataset ({e})") from e
    with z:
        d = {k: z[k] for k in z.files}
    if "metadata" not in d or "condition" not in d:
        raise DatasetError(f"{path}: not an nhastar_jax dataset (no metadata/condition arrays)")
    d["metadata"] = json.loads(str(d["metadata"]))
    return d


def scenario_paths(d: dict, i: int) -> list[np.ndarray]:
    """The expert paths of scenario i of a loaded dataset."""
    first = int(np.sum(d["paths_per_scenario"][:i]))
    off = d["path_offsets"]
    return [d["path_points"][off[j]:off[j + 1]] for j in range(first, first + int(d["paths_per_scenario"][i]))]


def scenario_at(d: dict, i: int, lot: world.LotConfig = world.LotConfig()) -> world.Scenario:
    """Rebuild scenario i of a loaded dataset."""
    first = int(np.sum(d["obstacles_per_scenario"][:i]))
    off = d["obstacle_offsets"]
    polys = tuple(d["obstacle_vertices"][off[j]:off[j + 1]].astype(np.float64)
                  for j in range(first, first + int(d["obstacles_per_scenario"][i])))
    return world.Scenario(width_m=lot.width_m, height_m=lot.height_m, resolution_m=lot.resolution_m,
                          obstacles=polys, start=d["start"][i].astype(np.float64),
                          goal=d["goal"][i].astype(np.float64), name=f"data-{int(d['index'][i])}")


def pairwise_overlap(paths, shape_hw, origin, resolution_m, thickness_px=1) -> float:
    """Mean pairwise IoU of the rasterised trajectories (1 = identical paths)."""
    imgs = [rasterise_paths([p], shape_hw, origin, resolution_m, thickness_px).astype(bool) for p in paths]
    ious = [np.sum(a & b) / max(1, np.sum(a | b)) for i, a in enumerate(imgs) for b in imgs[i + 1:]]
    return float(np.mean(ious)) if ious else 1.0
