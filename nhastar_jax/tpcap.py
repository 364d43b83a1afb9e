"""Import of TPCAP benchmark cases (Trajectory Planning Competition for Automated Parking)."""
from __future__ import annotations

import glob
import math
import os

import numpy as np

from nhastar_jax.motion import Vehicle
from nhastar_jax.world import Scenario, ScenarioError

#: The benchmark's vehicle (wheelbase 2.8, overhangs 0.96 / 0.929, width 1.942, steer 0.75 rad).
TPCAP_VEHICLE = Vehicle(wheelbase_m=2.8, length_m=0.96 + 2.8 + 0.929, width_m=1.942,
                        rear_overhang_m=0.929, max_steer_rad=0.75)



def load_tpcap(path: str | os.PathLike, margin_m: float = 3.0, resolution_m: float = 0.05,
               max_extent_m: float = 80.0) -> Scenario:
    """Read one TPCAP `CaseN.csv` into a Scenario.

    Coordinates are re-centred in float64 on the midpoint of start and goal before anything
    else (some cases lie ~1e9 m from the origin), headings are wrapped to [-pi, pi), and the map
    is the bounding box of obstacles, start and goal grown by `margin_m`, clipped to
    `max_extent_m` around the centre, with its size rounded up to whole pixels.

    Raises:
      ScenarioError: unreadable file or a malformed record, naming the file.
    """
    try:
        with open(path, "rb") as f:
            text = f.read().decode("utf-8")
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read TPCAP case ({e.strerror})") from e
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{path}: not a text TPCAP case (byte {e.start} is not UTF-8)") from e
    try:
        vals = np.array([float(v) for v in text.replace("\r", "").replace("\n", ",").split(",")
                         if v.strip()], dtype=np.float64)
    except ValueError as e:
        raise ScenarioError(f"{path}: not a comma-separated list of numbers ({e})") from e
    if not np.all(np.isfinite(vals)):
        raise ScenarioError(f"{path}: value {int(np.argmin(np.isfinite(vals))) + 1} is not a finite number")
    if len(vals) < 7:
        raise ScenarioError(f"{path}: too short for a TPCAP case ({len(vals)} numbers)")
    whole = lambda v: float(v).is_integer()                                    # noqa: E731
    if not whole(vals[6]):
        raise ScenarioError(f"{path}: value 7 (the obstacle count) must be a whole number, got {vals[6]:g}")
    start, goal, n_obs = vals[0:3], vals[3:6], int(vals[6])
    if n_obs > 0 and not all(whole(v) for v in vals[7:7 + n_obs]):
        bad = next(i for i, v in enumerate(vals[7:7 + n_obs]) if not whole(v))
        raise ScenarioError(f"{path}: value {8 + bad} (the vertex count of obstacle {bad + 1}) must be a whole "
                            f"number, got {vals[7 + bad]:g}")
    counts = vals[7:7 + n_obs].astype(int)
    coords = vals[7 + n_obs:]
    if n_obs < 0 or len(counts) != n_obs or np.any(counts < 3) or len(coords) != 2 * counts.sum():
        raise ScenarioError(f"{path}: obstacle counts do not match the coordinates")
    centre = 0.5 * (start[:2] + goal[:2])
    pts = coords.reshape(-1, 2) - centre
    polys, i = [], 0
    for n in counts:
        polys.append(pts[i:i + n].copy())
        i += n
    s = np.array([*(start[:2] - centre), math.remainder(start[2], 2 * math.pi)])
    g = np.array([*(goal[:2] - centre), math.remainder(goal[2], 2 * math.pi)])
    allpts = np.concatenate([pts, s[None, :2], g[None, :2]])
    lo = np.maximum(allpts.min(0) - margin_m, -max_extent_m)
    hi = np.minimum(allpts.max(0) + margin_m, max_extent_m)
    size = np.ceil((hi - lo) / resolution_m) * resolution_m
    for what, p in (("start", s), ("goal", g)):
        if np.any(p[:2] - lo < margin_m) or np.any(lo + size - p[:2] < margin_m):
            raise ScenarioError(f"{path}: the start and goal are {float(np.hypot(*(s[:2] - g[:2]))):.1f} m apart; "
                                f"the map is clipped to {2 * max_extent_m:g} m around their midpoint, which leaves "
                                f"the {what} off it")
    name = os.path.splitext(os.path.basename(str(path)))[0]
    return Scenario(width_m=float(size[0]), height_m=float(size[1]), resolution_m=resolution_m,
                    obstacles=tuple(polys), start=s, goal=g, vehicle=TPCAP_VEHICLE,
                    origin=(float(lo[0]), float(lo[1])), name=f"tpcap-{name}")


def case_files(folder: str) -> list[str]:
    """The `CaseN.csv` files in a folder, by case number."""
    found = glob.glob(os.path.join(folder, "Case*.csv"))
    return sorted(found, key=lambda f: int("".join(c for c in os.path.basename(f) if c.isdigit()) or 0))
