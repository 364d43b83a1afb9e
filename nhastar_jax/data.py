"""A merged expert dataset as its readers see it: loading and checking the file, each
scenario's paths, obstacles and generating experiment, and the paths rasterised as traces
(`dataset` makes the files)."""
from __future__ import annotations

import json
import os
import zipfile

import numpy as np

from nhastar_jax import config as config_lib
from nhastar_jax import geometry, schema, world
from nhastar_jax.config import Experiment


class DatasetError(schema.ConfigError):
    """Bad dataset arguments, or an existing chunk that is corrupt or from another run."""


def rasterise_paths(paths, shape_hw, origin, resolution_m, thickness_px: int) -> np.ndarray:
    """(H, W) uint8: 1 on pixels the rear-axle traces of `paths` pass over, dilated."""
    h, w = shape_hw
    img = np.zeros((h, w), dtype=bool)
    for p in paths:
        xy = np.asarray(p, np.float64)[:, :2]
        # densify to a fraction of a pixel so the trace is continuous
        seg = np.hypot(*np.diff(xy, axis=0).T)
        n = np.maximum(1, np.ceil(seg / (0.5 * resolution_m))).astype(int)
        pts = [xy[:1]] + [a + (b - a) * (np.arange(1, k + 1) / k)[:, None]
                          for a, b, k in zip(xy[:-1], xy[1:], n)]
        row, col, ok = geometry.pixel_index(np.concatenate(pts), np.asarray(origin, np.float64),
                                            resolution_m, (h, w))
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


def load(path: str) -> dict:
    """Load a merged dataset; `metadata` is parsed from JSON."""
    if not os.path.isfile(path):
        raise DatasetError(f"{path}: no dataset there; make one with scripts/make_dataset.py")
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        # np.load's own messages (e.g. its allow_pickle hint for random bytes) mislead here
        raise DatasetError(f"{path}: not a readable .npz dataset (corrupt or another kind of file: "
                           f"{type(e).__name__})") from e
    if "metadata" not in d or "condition" not in d:
        raise DatasetError(f"{path}: not an nhastar_jax dataset (no metadata/condition arrays)")
    try:
        d["metadata"] = json.loads(str(d["metadata"]))
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: corrupt dataset metadata") from e
    return d


def scenario_paths(d: dict, i: int) -> list[np.ndarray]:
    """The expert paths of scenario i of a loaded dataset."""
    first = int(np.sum(d["paths_per_scenario"][:i]))
    off = d["path_offsets"]
    return [d["path_points"][off[j]:off[j + 1]] for j in range(first, first + int(d["paths_per_scenario"][i]))]


def experiment_of(d: dict) -> Experiment:
    """The generating experiment stored in a loaded dataset's metadata."""
    return config_lib.from_dict(d["metadata"]["experiment"], "dataset metadata")


def trajectory_images(d: dict) -> tuple[np.ndarray, np.ndarray]:
    """Each expert path of a loaded dataset rasterised on its own (thickness as generated).

    Returns (N, T, H, W) uint8 traces (scenarios with fewer paths repeat their first) and the
    (N,) number of paths per scenario.
    """
    exp = experiment_of(d)
    lot = exp.lot
    n, (h, w) = len(d["condition"]), d["condition"].shape[1:]
    counts = d["paths_per_scenario"].astype(np.int64)
    out = np.zeros((n, max(1, int(counts.max(initial=1))), h, w), np.uint8)
    for i in range(n):
        paths = scenario_paths(d, i)
        for j in range(out.shape[1]):
            out[i, j] = rasterise_paths([paths[j if j < len(paths) else 0]], (h, w), (0.0, 0.0),
                                        lot.resolution_m, exp.dataset.thickness_px)
    return out, counts


def scenario_at(d: dict, i: int) -> world.Scenario:
    """Rebuild scenario i of a loaded dataset (its lot and vehicle from the metadata)."""
    exp = experiment_of(d)
    lot = exp.lot
    first = int(np.sum(d["obstacles_per_scenario"][:i]))
    off = d["obstacle_offsets"]
    polys = tuple(d["obstacle_vertices"][off[j]:off[j + 1]].astype(np.float64)
                  for j in range(first, first + int(d["obstacles_per_scenario"][i])))
    return world.Scenario(width_m=lot.width_m, height_m=lot.height_m, resolution_m=lot.resolution_m,
                          obstacles=polys, start=d["start"][i].astype(np.float64),
                          goal=d["goal"][i].astype(np.float64), vehicle=exp.vehicle,
                          name=f"data-{int(d['index'][i])}")


def pairwise_overlap(paths, shape_hw, origin, resolution_m, thickness_px=1) -> float:
    """Mean pairwise IoU of the rasterised trajectories (1 = identical paths)."""
    imgs = [rasterise_paths([p], shape_hw, origin, resolution_m, thickness_px).astype(bool) for p in paths]
    ious = [np.sum(a & b) / max(1, np.sum(a | b)) for i, a in enumerate(imgs) for b in imgs[i + 1:]]
    return float(np.mean(ious)) if ious else 1.0


def diversity(d: dict, n: int) -> dict:
    """Mean pairwise IoU of the expert trajectories over the first `n` scenarios of a dataset."""
    n = min(n, len(d["split"]))
    exp = experiment_of(d)
    lot, px = exp.lot, exp.dataset.thickness_px
    shape = (int(round(lot.height_m / lot.resolution_m)), int(round(lot.width_m / lot.resolution_m)))
    ious = [pairwise_overlap(scenario_paths(d, i), shape, (0.0, 0.0), lot.resolution_m, px) for i in range(n)]
    return {"n": n, "mean_iou": float(np.mean(ious)) if ious else float("nan"),
            "identical": int(sum(v > 0.999 for v in ious))}
