"""Hybrid A* (the paper's Algorithm 1) with a heapq open list and Algorithm 2's pruning rule.

The package, one module per concept:

* `step`: the jitted step, every successor of a node (or of k nodes) in one call; the part
  other planners reuse;
* `pruning`: the guidance input (`Guidance`) and Algorithm 2's rule the step applies;
* `frontier`: the search tree and the open list;
* `loop`: one search, Algorithm 1's loop;
* `planner`: a plan as a list of stages (the first search, then the fallbacks) and `plan`;
* `escaping`: leaving a start or goal without room before or after a search;
* `result`: `PlanResult` and how stages add up.
"""
from nhastar_jax.config import PlannerConfig, SearchConfig
from nhastar_jax.problem import PlanningError, Problem, prepare
from nhastar_jax.search.loop import search as run
from nhastar_jax.search.pruning import Guidance, PendingMap, map_ready, ready_map
from nhastar_jax.search.result import PlanResult, gear_switches
from nhastar_jax.search.planner import Stage, boxed_ends, plan, prewarm, refined, stages, warmup
from nhastar_jax.search.step import (Expansion, NodeInput, StepConsts, consts, expand, holonomic_map, make_step,
                                     pack_nodes, rs_table, step_for, unpack)

__all__ = ["PlannerConfig", "SearchConfig", "PlanningError", "Problem", "prepare", "plan", "prewarm", "warmup",
           "PlanResult", "run", "gear_switches", "Guidance", "PendingMap", "map_ready", "ready_map", "Stage", "stages",
           "boxed_ends", "refined", "NodeInput", "Expansion", "StepConsts", "consts", "expand", "make_step", "pack_nodes",
           "step_for", "unpack", "holonomic_map", "rs_table"]
