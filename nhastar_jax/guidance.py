"""Neural guidance: the jitted CVAE decoder turns a scenario into Algorithm 2's distribution map."""
from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import numpy as np

from nhastar_jax import search, training, world

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_CHECKPOINT = os.path.join(REPO, "checkpoints", "cvae")
DEFAULT_GUIDANCE_CONFIG = os.path.join(REPO, "configs", "guidance.json")


@dataclasses.dataclass(frozen=True)
class GuidanceConfig:
    """Algorithm 2's knobs, chosen on the validation split (scripts/tune_guidance.py).

    threshold: tau; a successor whose map value is below it may be skipped.
    prob: p, the chance that a below-threshold successor is skipped (the paper's 0.8).
    num_samples: K decoder samples averaged into the map.
    """
    threshold: float = 0.1
    prob: float = 0.8
    num_samples: int = 4

    @staticmethod
    def load(path: str | None = None) -> "GuidanceConfig":
        from nhastar_jax.config import ConfigError, build, read_json
        path = path or DEFAULT_GUIDANCE_CONFIG
        if not os.path.exists(path):
            return GuidanceConfig()
        d = read_json(path)
        d = {k: v for k, v in d.items() if k in {f.name for f in dataclasses.fields(GuidanceConfig)}}
        cfg = build(GuidanceConfig, d, str(path))
        if not (0 <= cfg.prob <= 1) or cfg.num_samples < 1:
            raise ConfigError(f"{path}: prob must lie in [0, 1] and num_samples be >= 1")
        return cfg


class Guide:
    """A loaded model with its sampler; makes `search.Guidance` for scenarios."""

    def __init__(self, model: training.LoadedModel, cfg: GuidanceConfig):
        self.model, self.cfg = model, cfg
        self._sample = model.sampler(cfg.num_samples)
        self._warm = False

    def supports(self, sc: world.Scenario) -> bool:
        """Guidance needs the training map geometry: 25 x 15 m at 0.1 m with origin (0, 0)."""
        m = self.model.config
        return sc.shape_hw == (m.height, m.width) and abs(sc.resolution_m - 0.1) < 1e-9 \
            and tuple(sc.origin) == (0.0, 0.0)

    def warmup(self) -> None:
        if not self._warm:
            m = self.model.config
            np.asarray(self._sample(self.model.params, self.model.stats,
                                    np.zeros((m.height, m.width), np.uint8), jax.random.key(0)))
            self._warm = True

    def distribution_map(self, sc: world.Scenario, seed: int = 0) -> tuple[np.ndarray, float]:
        """(H, W) float32 map and the seconds it took (condition image + decoder), after warm-up."""
        self.warmup()
        t0 = time.perf_counter()
        cond = world.condition_image(sc)
        dmap = np.asarray(self._sample(self.model.params, self.model.stats, cond,
                                       jax.random.key(seed)))
        return dmap, time.perf_counter() - t0

    def guidance_for(self, sc: world.Scenario, seed: int = 0, threshold: float | None = None,
                     prob: float | None = None) -> search.Guidance | None:
        """Guidance for `sc`, or None where the map geometry is not the model's (run unguided)."""
        if not self.supports(sc):
            return None
        dmap, t = self.distribution_map(sc, seed)
        return search.Guidance(dmap=dmap, threshold=self.cfg.threshold if threshold is None else threshold,
                               prob=self.cfg.prob if prob is None else prob, inference_time_s=t)


def load_guide(checkpoint: str | None = None, config: str | None = None) -> Guide:
    """Load the shipped (or given) checkpoint and the guidance config.

    Raises:
      training.CheckpointError: missing, corrupt or mismatched checkpoint.
    """
    model = training.load_model(checkpoint or DEFAULT_CHECKPOINT, expect=None)
    return Guide(model, GuidanceConfig.load(config))


def map_quality(dmap: np.ndarray, target: np.ndarray, condition: np.ndarray, thresholds) -> dict:
    """Recall of expert-path pixels and fraction of free space above each threshold."""
    path = target > 0
    free = condition == 0
    return {float(t): {"recall": float(np.mean(dmap[path] >= t)) if path.any() else float("nan"),
                       "free_above": float(np.mean(dmap[free] >= t))} for t in thresholds}


def save_guidance_config(cfg: GuidanceConfig, path: str, sweep: dict | None = None) -> None:
    d = {"description": "Chosen on the validation split by scripts/tune_guidance.py",
         **dataclasses.asdict(cfg)}
    if sweep is not None:
        d["sweep"] = sweep
    with open(path, "w") as f:
        json.dump(d, f, indent=1)
        f.write("\n")
