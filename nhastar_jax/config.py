"""JSON config files -> frozen dataclasses, with errors that name the file and the key."""
from __future__ import annotations

import dataclasses
import os
from typing import Any

from nhastar_jax.motion import Costs, MotionConfig
from nhastar_jax.search import PlannerConfig, SearchConfig
from nhastar_jax.world import read_json_file


class ConfigError(ValueError):
    """A config file is unreadable or has unknown keys or wrongly typed values."""


def read_json(path: str | os.PathLike) -> dict:
    d = read_json_file(path, ConfigError, "config")
    if not isinstance(d, dict):
        raise ConfigError(f"{path}: top level must be an object")
    return d


def build(cls, d: Any, where: str):
    """Instantiate dataclass `cls` from dict `d`, type-checking against the defaults."""
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: must be an object")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown}; known: {sorted(fields)}")
    default = cls()
    kwargs = {}
    for k, v in d.items():
        ref = getattr(default, k)
        if isinstance(ref, bool):
            ok = isinstance(v, bool)
        elif isinstance(ref, int):
            ok = isinstance(v, int) and not isinstance(v, bool)
        elif isinstance(ref, float):
            ok = isinstance(v, (int, float)) and not isinstance(v, bool)
            v = float(v) if ok else v
        else:
            ok = True
        if not ok:
            raise ConfigError(f"{where}: key '{k}' must be {type(ref).__name__}, got {v!r}")
        kwargs[k] = v
    return cls(**kwargs)


def planner_config_from_dict(d: dict, where: str = "config") -> PlannerConfig:
    unknown = sorted(set(d) - {"motion", "search", "costs", "description"})
    if unknown:
        raise ConfigError(f"{where}: unknown sections {unknown}; known: motion, search, costs")
    cfg = PlannerConfig(motion=build(MotionConfig, d.get("motion", {}), f"{where}: motion"),
                        search=build(SearchConfig, d.get("search", {}), f"{where}: search"),
                        costs=build(Costs, d.get("costs", {}), f"{where}: costs"))
    s, m = cfg.search, cfg.motion
    if min(s.xy_cell_m, s.yaw_cell_deg, s.holo_cell_m, s.heuristic_weight, m.step_m, m.substep_m,
           s.time_limit_s) <= 0 or s.max_expansions < 1 or m.n_steer < 2 or m.disc_rows < 1 \
            or m.disc_cols < 1:
        raise ConfigError(f"{where}: sizes, weights and budgets must be positive")
    return cfg


def load_planner_config(path: str | os.PathLike | None) -> PlannerConfig:
    """Planner config from a JSON file (None: built-in defaults)."""
    if path is None:
        return PlannerConfig()
    return planner_config_from_dict(read_json(path), str(path))


def to_dict(obj) -> dict:
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    return obj
