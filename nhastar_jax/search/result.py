"""What a plan returns, and how the results of consecutive stages add up."""
from __future__ import annotations

import dataclasses
import math
import re

import numpy as np

from nhastar_jax.geometry import gear_switches  # noqa: F401 (part of this module's API)


@dataclasses.dataclass
class PlanResult:
    """What a plan returns; `path` rows are x [m], y [m], heading [rad], direction (+1/-1)."""
    success: bool
    reason: str
    path: np.ndarray
    path_length_m: float
    gear_switches: int
    cost: float
    expanded_nodes: int
    open_list_nodes: int
    analytic_attempts: int
    time_s: float
    heuristic_time_s: float
    search_time_s: float
    inference_time_s: float | None
    pruned_successors: int = 0
    # seconds the search spent making a pending map (its first pruning expansion)
    inference_wait_s: float = 0.0
    # a guided plan that went on unguided (a stage after the guided ones, or a resumed tree)
    fallback: bool = False
    # expansions of the escape from a boxed-in start or goal (escape.py), included in expanded_nodes
    escape_expansions: int = 0
    # seconds inside the jitted step and analytic-shot calls (dispatch and transfer included),
    # part of search_time_s: the rest of it is the Python loop around them. A shot that rides
    # in its node's step call counts that call as shot time.
    step_time_s: float = 0.0
    shot_time_s: float = 0.0
    expanded_xy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    # the shortcut pass (SearchConfig.shortcut_m): its seconds (part of time_s), and the
    # search's own path and cost before it (None without the pass)
    shortcut_time_s: float = 0.0
    search_path: np.ndarray | None = None
    search_cost: float | None = None

    @property
    def exhausted(self) -> bool:
        """Whether the plan failed by running out of open nodes (not of budget)."""
        return not self.success and self.reason.endswith(EXHAUSTED)

    @property
    def out_of_budget(self) -> bool:
        """Whether the plan failed by running out of expansions or time."""
        return not self.success and bool(_BUDGET.search(self.reason))


EXHAUSTED = "open list exhausted"
_BUDGET = re.compile(r"(expansion budget reached \(\d+\)|time limit reached \([^)]*\))$")

#: the counters and times a later stage's result adds to the one before it
_SUMMED = ("expanded_nodes", "open_list_nodes", "analytic_attempts", "time_s", "heuristic_time_s",
           "search_time_s", "pruned_successors", "inference_wait_s", "step_time_s", "shot_time_s",
           "escape_expansions")


def failure(reason: str, **counters) -> PlanResult:
    """A result without a path."""
    return PlanResult(success=False, reason=reason, path=np.zeros((0, 4)), path_length_m=0.0, gear_switches=0,
                      cost=math.inf, **counters)


def merged(first: PlanResult | None, second: PlanResult) -> PlanResult:
    """`second` (a stage that followed `first`) with `first`'s counters and times added; an
    inference both report is counted once."""
    if first is None:
        return second
    for f in _SUMMED:
        setattr(second, f, getattr(second, f) + getattr(first, f))
    if first.inference_time_s is not None:
        second.time_s -= second.inference_time_s or 0.0
        second.inference_time_s = first.inference_time_s
    second.fallback = first.fallback or second.fallback
    second.expanded_xy = np.concatenate([first.expanded_xy, second.expanded_xy])
    return second
