"""The experiment config: one frozen dataclass tree, one strict loader, hashed into artefacts.

An `Experiment` says everything that produces a result: the vehicle, the lot, the planner
(motion, search, costs), the expert dataset, the model, its training and the guidance rule.
`load(path)` reads a JSON file of any subset of its sections (missing keys keep the defaults
below, which are the paper's) and refuses unknown keys, wrong types, non-finite numbers and
out-of-range values, naming the file and the field. `dataset_key` hashes what generated a
dataset; checkpoints store the whole experiment they were trained with.
"""
from __future__ import annotations

import dataclasses
import math
import os
from typing import ClassVar

from nhastar_jax import schema
from nhastar_jax.escape import EscapeConfig
from nhastar_jax.motion import Costs, MotionConfig, Vehicle, substep_problem
from nhastar_jax.schema import ConfigError
from nhastar_jax.levels import LEVELS, LevelConfig
from nhastar_jax.world import LotConfig

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG_DIR = os.path.join(REPO, "configs")
DEFAULT_CONFIG = os.path.join(CONFIG_DIR, "default.json")
TPCAP_CONFIG = os.path.join(CONFIG_DIR, "tpcap.json")

__all__ = ["ConfigError", "SearchConfig", "PlannerConfig", "DatasetConfig", "ModelConfig", "TrainConfig",
           "GuidanceConfig", "Experiment", "load", "from_dict", "dataset_key"]


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """Search parameters. Defaults follow the paper where it gives them (2 m x 2 m x 15 deg).

    Attributes:
      xy_cell_m, yaw_cell_deg: closed-list cell size.
      heuristic_weight: f = g + w * h.
      use_holonomic: h is the maximum of the Reeds-Shepp length and, with this, the
        holonomic (obstacle-aware) cost to go.
      holo_cell_m: cell size of the holonomic cost map.
      analytic_every_m: a Reeds-Shepp shot is tried when at least max(1, floor(h_rs / this))
        expansions have passed since the last one (so every expansion once h_rs < this).
      analytic_paths: how many of the shortest words each shot collision-checks.
      analytic_max_m: longest word a shot samples (fixed shapes in the jitted shot).
      pop_batch: nodes popped and expanded in one jitted call (1: the paper's one at a time);
        with k > 1 a node may be expanded before the children of a better one in its batch.
      refine_cells: when the open list runs dry, search once more with closed-list cells of
        half the size (what is left of the budget): the 2 m cells are only resolution-complete.
      refine_gears: the refined cells are also split by the gear that reached a pose, so a
        car that drove past a parallel slot forwards may come back through the same cells in
        reverse, the textbook parallel manoeuvre that one cell per (x, y, heading) closes off.
      start_refined: the first search is already the refined one (with the exact footprint
        test): for levels where the unrefined cells run dry on most lots. Needs refine_cells.
      max_expansions, time_limit_s: search budget.
      shortcut_m: after a search succeeds, the shortcut pass (`nhastar_jax.shortcut`) splices
        cheaper collision-free Reeds-Shepp words into its path, from splice points this far
        apart [m], in the plan's time; 0: the search's own path. Expert datasets record the
        search's own paths, so it is not part of a dataset's key.
    """
    xy_cell_m: float = 2.0
    yaw_cell_deg: float = 15.0
    heuristic_weight: float = 1.5
    use_holonomic: bool = True
    holo_cell_m: float = 0.5
    analytic_every_m: float = 2.0
    analytic_paths: int = 3
    analytic_max_m: float = 20.0
    pop_batch: int = 1
    refine_cells: bool = True
    refine_gears: bool = False
    start_refined: bool = False
    max_expansions: int = 20000
    time_limit_s: float = 20.0
    shortcut_m: float = 0.0
    #: deleted options (`schema.build` accepts them only at these values; docs/tried.md)
    RETIRED: ClassVar[dict] = {"use_rs": True}

    def problems(self):
        out = [(k, "must be positive") for k in ("xy_cell_m", "holo_cell_m", "analytic_every_m",
                                                 "analytic_max_m", "time_limit_s") if not getattr(self, k) > 0]
        if 0 < self.holo_cell_m < 0.05:
            out.append(("holo_cell_m", f"must be at least 0.05 m (a finer heuristic grid buys nothing), got {self.holo_cell_m:g}"))
        if not 0 < self.yaw_cell_deg <= 180:
            out.append(("yaw_cell_deg", "must lie in (0, 180]"))
        if not self.heuristic_weight >= 0:
            out.append(("heuristic_weight", "must be >= 0"))
        if not 1 <= self.analytic_paths <= 44:
            out.append(("analytic_paths", "must lie in 1..44 (the Reeds-Shepp words)"))
        if self.max_expansions < 1:
            out.append(("max_expansions", "must be at least 1"))
        if not self.shortcut_m >= 0:
            out.append(("shortcut_m", "must be >= 0 (0: no shortcut pass)"))
        if self.start_refined and not self.refine_cells:
            out.append(("start_refined", "needs refine_cells (it starts with the refined cells)"))
        if not 1 <= self.pop_batch <= 256:
            out.append(("pop_batch", "must lie in 1..256"))
        return out

    @property
    def n_yaw(self) -> int:
        return max(1, int(round(360.0 / self.yaw_cell_deg)))


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    motion: MotionConfig = MotionConfig()
    search: SearchConfig = SearchConfig()
    costs: Costs = Costs()
    escape: EscapeConfig = EscapeConfig()


@dataclasses.dataclass(frozen=True)
class DatasetConfig:
    """What an expert dataset contains.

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
      escape_after_exhausted: whether the expert planner escapes an end without room after an
        exhausted search (`escape.after_exhausted`), or resamples that scenario as the planner
        did before the escape existed (the paper lot's and `complex`'s shipped datasets).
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
    escape_after_exhausted: bool = True
    RETIRED: ClassVar[dict] = {"random_heading_fraction": 0.0}

    def problems(self):
        out = [(k, "must be at least 1") for k in ("num_scenarios", "trajectories", "chunk_size",
                                                   "max_attempts") if getattr(self, k) < 1]
        if self.seed < 0:
            out.append(("seed", "must be >= 0"))
        if self.thickness_px < 0:
            out.append(("thickness_px", "must be >= 0"))
        if not self.cost_jitter >= 0:
            out.append(("cost_jitter", "must be >= 0"))
        if not (0 <= self.val_fraction and 0 <= self.test_fraction
                and self.val_fraction + self.test_fraction < 1):
            out.append(("val_fraction", "val_fraction + test_fraction must lie in [0, 1)"))
        return out


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """CVAE architecture and loss; defaults are the paper's."""
    height: int = 150
    width: int = 250
    channels: tuple = (16, 32, 64)
    kernel: int = 4
    code_dim: int = 32
    latent_dim: int = 32
    beta: float = 0.1
    # The reconstruction term. "l2" is the paper's squared error; "bce" is the Bernoulli
    # log-likelihood of the (soft) target, the natural likelihood of a map of probabilities.
    loss: str = "l2"
    # "mean" averages the per-pixel term (PyTorch's MSELoss default), "sum" adds it up (a
    # log-likelihood; with the paper's L2 it makes 0.1 * KL negligible and z carries the path).
    rec_reduction: str = "mean"
    # The decoder's output pixel is output_stride x the map's (1: the paper's; 2 drops its last
    # transposed convolution, a 0.2 m map upsampled by repetition).
    output_stride: int = 1
    # log-variance of q(z | c, xi) = b - softplus(b - raw), b = logvar_max: linear below b (the
    # KL's gradient never vanishes there) and smoothly capped above (no eval-mode explosion).
    logvar_max: float = 5.0
    # Free bits (Kingma et al. 2016): each latent dimension's KL counts in the loss only above
    # this many nats, so the encoder may spend up to that much on telling the paths apart
    # without the KL term erasing it (posterior collapse: the decoder ignoring z). 0: plain KL.
    free_bits: float = 0.0
    # BatchNorm's running-statistics momentum (Flax's 0.99 lags a network still changing).
    bn_momentum: float = 0.9
    RETIRED: ClassVar[dict] = {"pos_weight": 1.0, "input_stride": 1, "prior": "standard", "prior_hidden": 64,
                               "prior_rec_weight": 0.0, "skips": False}

    def problems(self):
        out = [(k, "must be at least 8") for k in ("height", "width") if getattr(self, k) < 8]
        out += [(k, "must be at least 1") for k in ("kernel", "code_dim", "latent_dim")
                if getattr(self, k) < 1]
        if any(c < 1 for c in self.channels):
            out.append(("channels", "must all be >= 1"))
        if not self.beta >= 0:
            out.append(("beta", "must be >= 0"))
        if self.loss not in ("l2", "bce"):
            out.append(("loss", "must be 'l2' or 'bce'"))
        if self.rec_reduction not in ("mean", "sum"):
            out.append(("rec_reduction", "must be 'mean' or 'sum'"))
        if self.output_stride not in (1, 2, 4) or 2 ** (len(self.channels) - 1) < self.output_stride:
            out.append(("output_stride", "must be 1, 2 or 4, at most 2 ** (len(channels) - 1)"))
        if not 0 < self.bn_momentum < 1:
            out.append(("bn_momentum", "must lie in (0, 1)"))
        if not self.free_bits >= 0:
            out.append(("free_bits", "must be >= 0"))
        if not self.logvar_max > 0:
            out.append(("logvar_max", "must be positive"))
        return out

    @property
    def output_hw(self) -> tuple[int, int]:
        """The decoder's output grid (the map's, divided by output_stride and rounded up)."""
        return math.ceil(self.height / self.output_stride), math.ceil(self.width / self.output_stride)

    @property
    def bottleneck_hw(self) -> tuple[int, int]:
        h, w = self.height, self.width
        for _ in self.channels:
            h, w = math.ceil(h / 2), math.ceil(w / 2)
        return h, w


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimisation; `epochs` may grow on resume, everything else fixes what was trained."""
    learning_rate: float = 1e-3
    batch_size: int = 32
    epochs: int = 18
    seed: int = 0
    flip_augment: bool = True
    # What one training pair's target xi is: "single", one of the scenario's expert paths drawn
    # at random each step (so z can tell the paths apart), or "union", all of them at once.
    target: str = "single"
    # Soft target exp(-d^2 / (2 sigma^2)) of the distance d to the path [m]; 0 keeps the
    # dataset's binary trace.
    target_sigma_m: float = 0.0
    RETIRED: ClassVar[dict] = {"first_path_prob": 0.0}

    def problems(self):
        out = []
        if self.target not in ("single", "union"):
            out.append(("target", "must be 'single' or 'union'"))
        if not self.target_sigma_m >= 0:
            out.append(("target_sigma_m", "must be >= 0"))
        if not self.learning_rate > 0:
            out.append(("learning_rate", "must be positive"))
        out += [(k, "must be at least 1") for k in ("batch_size", "epochs") if getattr(self, k) < 1]
        if self.seed < 0:
            out.append(("seed", "must be >= 0"))
        return out


@dataclasses.dataclass(frozen=True)
class GuidanceConfig:
    """How the model guides the search (Algorithm 2 and its fallbacks), chosen on the validation
    split (scripts/tune_guidance.py) and stored with each shipped model.

    threshold: tau; a successor whose map value is below it may be skipped.
    prob: p, the chance that a below-threshold successor is skipped (the paper's 0.8).
    num_samples: K decoder samples averaged into the map.
    temperature: z ~ N(0, temperature^2 I) (1: the prior, the paper's sampling; below 1 keeps
      the samples nearer the prior's mode).
    refine_guided: when the guided search exhausts its open list and `search.refine_cells` is
      on, search the refined cells still guided before falling back (guided coarse -> guided
      fine -> unguided fine) instead of falling back at once (guided coarse -> unguided coarse
      -> unguided fine): for levels where the coarse cells rarely suffice.
    resume_fallback: when the guided search exhausts its open list, restore the successors it
      pruned and go on unguided in the same tree, instead of searching again from the start.
    escape_first: where the last guided stage exhausts its open list at an end without room,
      escape (`escape.after_exhausted`) and plan guided between the poses with room before the
      unguided search runs.
    heuristic_boost: a successor below tau that pruning keeps gets its heuristic term w * h
      multiplied by 1 + this: kept, but searched later (0: Algorithm 2 as written).
    ridge_boost: a successor at or above tau gets its heuristic term multiplied by
      1 + this * (1 - v), v its map value: the search prefers the map's ridge (0: as written).
    area: with a > 0, tau is set per query from the map itself, the value above which a
      fraction a of its pixels lie (`threshold` is then not used). 0: the fixed tau.
    keep_best: where Algorithm 2 would prune every successor a node has left, keep the one the
      map rates highest, so a guided search goes on wherever some motion is free.

    The boosts make the heuristic inadmissible; the evaluation's cost ratios measure it.
    """
    threshold: float = 0.4
    prob: float = 0.8
    num_samples: int = 4
    temperature: float = 1.0
    refine_guided: bool = False
    resume_fallback: bool = False
    escape_first: bool = False
    heuristic_boost: float = 0.0
    ridge_boost: float = 0.0
    area: float = 0.0
    keep_best: bool = False
    RETIRED: ClassVar[dict] = {"wait_for_map": True, "inference": "inline", "resume_threshold": 0.0,
                               "unguided_expansions": 0, "keep_all": False, "mirror": False}

    def problems(self):
        out = [(k, "must lie in [0, 1]") for k in ("threshold", "prob") if not 0 <= getattr(self, k) <= 1]
        if not 0 <= self.area < 1:
            out.append(("area", "must lie in [0, 1)"))
        for k in ("heuristic_boost", "ridge_boost"):
            if not getattr(self, k) >= 0:
                out.append((k, "must be >= 0"))
        if self.num_samples < 1:
            out.append(("num_samples", "must be at least 1"))
        if not self.temperature >= 0:
            out.append(("temperature", "must be >= 0"))
        return out


@dataclasses.dataclass(frozen=True)
class Experiment:
    """Everything that produces a result, section by section."""
    description: str = ""
    vehicle: Vehicle = Vehicle()
    lot: LotConfig = LotConfig()
    motion: MotionConfig = MotionConfig()
    search: SearchConfig = SearchConfig()
    costs: Costs = Costs()
    # how a boxed-in start or goal is left (escape.py)
    escape: EscapeConfig = EscapeConfig()
    dataset: DatasetConfig = DatasetConfig()
    model: ModelConfig = ModelConfig()
    train: TrainConfig = TrainConfig()
    guidance: GuidanceConfig = GuidanceConfig()
    # the scenario generator: "paper" is the lot section's; the hard levels are levels.py's
    level: LevelConfig = LevelConfig()

    @property
    def planner(self) -> PlannerConfig:
        return PlannerConfig(self.motion, self.search, self.costs, self.escape)

    @property
    def expert_planner(self) -> PlannerConfig:
        """The planner that makes the expert dataset: `planner` without the shortcut pass (a
        guided search must find lattice paths) and with the dataset's escape setting."""
        p = self.planner
        return dataclasses.replace(p, search=dataclasses.replace(p.search, shortcut_m=0.0),
                                   escape=dataclasses.replace(p.escape,
                                                              after_exhausted=self.dataset.escape_after_exhausted
                                                              and p.escape.after_exhausted))

    def problems(self):
        why = substep_problem(self.vehicle, self.motion)
        return [("motion.substep_m", why)] if why else []

    def to_dict(self) -> dict:
        return schema.to_dict(self)


def from_dict(d, where: str = "config") -> Experiment:
    """Build and check an Experiment; errors name `where` and the field."""
    return schema.build(Experiment, d, where)


def load(path: str | os.PathLike | None = None) -> Experiment:
    """Read an experiment file (None: configs/default.json)."""
    return from_dict(schema.read_json(path or DEFAULT_CONFIG, ConfigError, "config file"), str(path or DEFAULT_CONFIG))


def dataset_key(exp: Experiment, generator_version: str) -> str:
    """Hash of everything that determines a dataset's bytes but its size: a chunk, a merged
    file and a checkpoint trained on it all carry it, and a mismatch is refused."""
    ds = schema.to_dict(dataclasses.replace(exp.dataset, num_scenarios=0))
    del ds["escape_after_exhausted"]            # it acts through the planner's escape section below
    planner = schema.to_dict(exp.expert_planner)
    # a deleted search option hashes as the value it always had, so keys stay as they were
    planner["search"].update(SearchConfig.RETIRED)
    # the generator plans its expert paths without the shortcut pass (dataset.expert_paths)
    del planner["search"]["shortcut_m"]
    # The escape (escape.py) acts on two kinds of query the planner without it cannot solve.
    # Boxed-in ends: no scenario of the shipped datasets, nor any attempt resampled for them,
    # has one (README, "Boxed-in starts and goals"), so that part leaves every key as it was.
    # Searches that exhausted their open list (`after_exhausted`): dataset generation resampled
    # those scenarios before, so with it on the escape's settings enter the key.
    esc = planner.pop("escape")
    if esc["enabled"] and esc["after_exhausted"]:
        planner["escape"] = esc
    # Fields added after datasets were made count only when set away from the behaviour
    # those datasets had, so that data made before them keeps its key (it is the same data).
    parts = {**planner, "level": schema.to_dict(exp.level)}
    for (section, field), old in LATER_FIELDS.items():
        if parts[section][field] == old:
            del parts[section][field]
    level = () if exp.level.name == "paper" else (parts["level"],)
    return schema.digest(generator_version, ds, exp.vehicle, exp.lot,
                         {k: parts[k] for k in planner}, *level)


#: Fields added after a shipped dataset was made, with the value that behaves as before.
LATER_FIELDS = {("motion", "short_when"): "all_blocked", ("level", "start_slot_prob"): 0.0, ("search", "refine_gears"): False, ("search", "start_refined"): False}


def level_config(name: str) -> str:
    """The experiment file of a scenario level (paper: configs/default.json)."""
    if name not in LEVELS:
        raise ConfigError(f"--level: unknown level {name!r} (one of {', '.join(LEVELS)})")
    return DEFAULT_CONFIG if name == "paper" else os.path.join(CONFIG_DIR, f"level_{name}.json")
