"""The scenario file format (JSON, human-writable; README, Scenario files): reading it with
one clear line per problem, naming the file and the field, and writing it."""
from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np

from nhastar_jax import files, schema
from nhastar_jax.motion import Vehicle
from nhastar_jax.scenario import MAX_CELLS, MAX_RESOLUTION_M, MAX_VERTICES, Scenario, ScenarioError


def scenario_to_dict(s: Scenario) -> dict:
    """Scenario -> the documented JSON structure (headings in degrees)."""
    def pose(p):
        return {"x": round(float(p[0]), 9), "y": round(float(p[1]), 9),
                "heading_deg": round(math.degrees(float(p[2])), 9)}
    out = {"name": s.name,
           "map": {"width_m": s.width_m, "height_m": s.height_m,
                   "resolution_m": s.resolution_m, "origin": [float(v) for v in s.origin]},
           "obstacles": [np.asarray(p).round(6).tolist() for p in s.obstacles],
           "start": pose(s.start), "goal": pose(s.goal)}
    lines = [np.asarray(p) for p in s.polylines]
    points = [p[0].round(6).tolist() for p in lines if len(p) == 2 and np.array_equal(p[0], p[1])]
    segs = [p.round(6).tolist() for p in lines if not (len(p) == 2 and np.array_equal(p[0], p[1]))]
    if segs:
        out["polylines"] = segs
    if points:
        out["points"] = points
    if s.vehicle is not None:
        out["vehicle"] = s.vehicle.to_dict()
    return out


#: the largest coordinate a scenario may hold [m] (map frames such as UTM are ~1e7 m)
MAX_COORDINATE_M = 1e9


def _finite(v) -> bool:
    """A JSON number (not a boolean) that is finite as a float64 and within MAX_COORDINATE_M."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        f = float(v)
    except OverflowError:
        return False
    return math.isfinite(f) and abs(f) <= MAX_COORDINATE_M


def _field(d: dict, key: str, where: str, kind=None):
    if not isinstance(d, dict) or key not in d:
        raise ScenarioError(f"{where}: missing field '{key}'")
    v = d[key]
    if kind is float:
        if not _finite(v):
            raise ScenarioError(f"{where}: field '{key}' must be a finite number of at most "
                                f"{MAX_COORDINATE_M:g} in size, got {schema.short(v)}")
        return float(v)
    return v


def _known(d, keys: set, where: str) -> None:
    if isinstance(d, dict):
        unknown = sorted(set(d) - keys)
        if unknown:
            raise ScenarioError(f"{where}: unknown fields {unknown}; known: {sorted(keys)}")


def scenario_from_dict(d: Any, where: str = "scenario") -> Scenario:
    """Parse and validate the JSON structure; errors name `where` and the field."""
    if not isinstance(d, dict):
        raise ScenarioError(f"{where}: top level must be an object")
    m = _field(d, "map", where)
    if not isinstance(m, dict):
        raise ScenarioError(f"{where}: field 'map' must be an object")
    _known(m, {"width_m", "height_m", "resolution_m", "origin"}, f"{where}: map")
    w = _field(m, "width_m", f"{where}: map", float)
    h = _field(m, "height_m", f"{where}: map", float)
    res = _field({"resolution_m": 0.1, **m}, "resolution_m", f"{where}: map", float)
    for key, v in (("width_m", w), ("height_m", h), ("resolution_m", res)):
        if v <= 0:
            raise ScenarioError(f"{where}: map: field '{key}' must be positive, got {v!r}")
    if res > min(MAX_RESOLUTION_M, w, h):
        raise ScenarioError(f"{where}: map: field 'resolution_m' must be at most {MAX_RESOLUTION_M} m "
                            f"(and the map's size), got {res!r}")
    cells = round(w / res) * round(h / res)
    if cells > MAX_CELLS:
        raise ScenarioError(f"{where}: map: {round(w / res)} x {round(h / res)} pixels exceed the "
                            f"limit of {MAX_CELLS:,}; use a coarser resolution_m or a smaller map")
    origin = m.get("origin", [0.0, 0.0])
    if not isinstance(origin, list) or len(origin) != 2 or not all(_finite(v) for v in origin):
        raise ScenarioError(f"{where}: map: field 'origin' must be [x, y], finite numbers of at most "
                            f"{MAX_COORDINATE_M:g} in size")
    obstacles = _field(d, "obstacles", where)
    if not isinstance(obstacles, list):
        raise ScenarioError(f"{where}: field 'obstacles' must be a list of polygons")
    sizes = [len(p) if isinstance(p, list) else 0 for key in ("obstacles", "polylines") for p in
             (d.get(key) if isinstance(d.get(key), list) else [])]
    total = sum(sizes) + (len(d["points"]) if isinstance(d.get("points"), list) else 0)
    if total > MAX_VERTICES:
        raise ScenarioError(f"{where}: {total:,} obstacle vertices and points exceed the limit of {MAX_VERTICES:,}; "
                            f"merge or thin them")
    polys = []
    for i, p in enumerate(obstacles):
        arr = _points(p)
        if arr is None or arr.shape[0] < 3:
            raise ScenarioError(f"{where}: obstacles[{i}] must be a list of >= 3 finite [x, y] points")
        polys.append(arr)

    polylines = []
    for i, p in enumerate(d.get("polylines", [])) if isinstance(d.get("polylines", []), list) else ():
        arr = _points(p)
        if arr is None or arr.shape[0] < 2:
            raise ScenarioError(f"{where}: polylines[{i}] must be a list of >= 2 finite [x, y] points")
        polylines.append(arr)
    if not isinstance(d.get("polylines", []), list):
        raise ScenarioError(f"{where}: field 'polylines' must be a list of polylines")
    pts = d.get("points", [])
    arr = _points(pts) if pts else np.zeros((0, 2))
    if not isinstance(pts, list) or arr is None:
        raise ScenarioError(f"{where}: field 'points' must be a list of finite [x, y] points")
    polylines += [np.stack([q, q]) for q in arr]

    def pose(key):
        p = _field(d, key, where)
        if not isinstance(p, dict):
            raise ScenarioError(f"{where}: field '{key}' must be an object with x, y and heading_deg")
        _known(p, {"x", "y", "heading_deg"}, f"{where}: {key}")
        # wrap in degrees, in float64, before converting: 1e17 deg is a valid (if odd) heading
        heading = math.remainder(_field(p, "heading_deg", f"{where}: {key}", float), 360.0)
        return np.array([_field(p, "x", f"{where}: {key}", float),
                         _field(p, "y", f"{where}: {key}", float), math.radians(heading)])
    vehicle = None
    if "vehicle" in d:
        vehicle = schema.build(Vehicle, d["vehicle"], f"{where}: vehicle", ScenarioError)
    unknown = sorted(set(d) - {"name", "map", "obstacles", "polylines", "points", "start", "goal", "vehicle"})
    if unknown:
        raise ScenarioError(f"{where}: unknown fields {unknown}")
    if not isinstance(d.get("name", ""), str):
        raise ScenarioError(f"{where}: field 'name' must be a string, got {type(d['name']).__name__}")
    return Scenario(width_m=w, height_m=h, resolution_m=res, obstacles=tuple(polys),
                    start=pose("start"), goal=pose("goal"), vehicle=vehicle,
                    origin=(float(origin[0]), float(origin[1])), name=str(d.get("name", "")),
                    polylines=tuple(polylines))


def _points(p) -> np.ndarray | None:
    """A list of [x, y] pairs of JSON numbers (no booleans, each within MAX_COORDINATE_M) as a
    (V, 2) float64 array, or None."""
    if not isinstance(p, list) or not all(isinstance(q, list) and len(q) == 2 and _finite(q[0]) and _finite(q[1])
                                          for q in p):
        return None
    return np.asarray(p, dtype=np.float64).reshape(-1, 2)


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read a scenario JSON file; a malformed file raises ScenarioError naming file and field."""
    return scenario_from_dict(schema.read_json(path, ScenarioError, "scenario file"), where=str(path))


def save_scenario(s: Scenario, path: str | os.PathLike) -> None:
    """Write the JSON format, one obstacle polygon per line so that people can edit it."""
    d = scenario_to_dict(s)
    lines = ["{"]
    items = list(d.items())
    for k, (key, val) in enumerate(items):
        comma = "," if k < len(items) - 1 else ""
        if key in ("obstacles", "polylines"):
            polys = [json.dumps(p) for p in val]
            body = ",\n    ".join(polys)
            lines.append(f'  "{key}": [\n    {body}\n  ]{comma}' if polys else f'  "{key}": []{comma}')
        else:
            lines.append(f"  {json.dumps(key)}: {json.dumps(val)}{comma}")
    lines.append("}")
    files.write_text(str(path), "\n".join(lines) + "\n", "scenario file")
