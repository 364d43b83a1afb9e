"""A plan as a list of stages: the first search, then the fallbacks, in the order `stages` gives.

Each stage is a search (in the query's cells or in refined ones, guided or not) or an escape
from an end without room (`escape.py`, then a plan between the poses with room). A stage after
the first runs only while the plan has failed with budget left: `on="exhausted"` when its last
search ran out of open nodes, `on="failed"` on any such failure. Every stage gets what is left
of the plan's expansions and time, and the result adds them all up (`result.merged`).
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from nhastar_jax import escape, heuristics, runtime, shortcut
from nhastar_jax.config import PlannerConfig
from nhastar_jax.problem import Problem, validate_query
from nhastar_jax.search import escaping, pruning
from nhastar_jax.search.escaping import boxed_ends, settled
from nhastar_jax.search import step as step_lib
from nhastar_jax.search.loop import search
from nhastar_jax.search.pruning import Guidance, ready_map
from nhastar_jax.search.result import PlanResult, merged


class Stage(NamedTuple):
    kind: str                  # "search" or "escape"
    fine: bool = False         # search: in the refined cells (with the exact footprint test)
    guided: bool = False
    resume: bool = False       # search: GuidanceConfig.resume_fallback
    on: str = "start"          # "start" (the first stage), "exhausted" or "failed"
    fallback: bool = False     # an unguided search after the guided ones


def stages(config: PlannerConfig, guidance: Guidance | None, fallback: bool = True) -> list[Stage]:
    """The stages of a plan with this config and guidance knobs (`fallback` False: no
    unguided stage after the guided ones; every stage guided)."""
    s = config.search
    fine_first = s.start_refined and s.refine_cells
    if guidance is None:
        out = [Stage("search", fine_first)]
        if s.refine_cells and not fine_first:
            out.append(Stage("search", True, on="exhausted"))
        return out + [Stage("escape", on="exhausted")]
    g = guidance
    refine_guided = g.refine_guided and s.refine_cells and not fine_first
    hold = refine_guided or (fine_first and g.escape_first)      # the guided stages come first
    resume = g.resume_fallback and fallback
    out = [Stage("search", fine_first, True, resume and not hold)]
    if refine_guided:
        out.append(Stage("search", True, True, resume, on="exhausted"))
    last_fine = fine_first or refine_guided
    if g.escape_first and last_fine:        # leave an end without room before giving up the map
        out += [Stage("escape", guided=True, on="exhausted"),
                Stage("search", True, on="failed", fallback=True)]
    else:
        out.append(Stage("search", last_fine, on="exhausted", fallback=True))
        if not last_fine and s.refine_cells:
            out.append(Stage("search", True, on="exhausted"))
        out.append(Stage("escape", guided=True, on="exhausted"))
    if not fallback:
        out = [st._replace(guided=True) for st in out if not st.fallback]
    return out


def plan(problem: Problem, config: PlannerConfig = PlannerConfig(), guidance: Guidance | None = None,
         seed: int = 0, fallback: bool = True, action_order: np.ndarray | None = None) -> PlanResult:
    """Plan from the scenario's start to its goal.

    With `guidance`, successors are pruned as in Algorithm 2 (seeded by `seed`); the stages
    after a failed guided search (`stages`) fall back to the unguided search with what is left
    of the budget, and every stage is reported together. Compilation is done before the clock
    starts. `action_order` (a permutation of the action indices) sets the order successors are
    offered to the open list, which decides ties: the paper's way of diversifying expert paths.

    A start or goal that no primitive leaves (boxed in) is left first by `escape.escape`, and
    the plan joins that manoeuvre to a plan between the poses with room (`config.escape`).
    With `config.search.shortcut_m` set, a found path is then shortcut (`shortcut.apply`, its
    time counted in the plan's).

    Raises:
      PlanningError: start or goal off the map, non-finite or in collision.
    """
    runtime.warn_if_async()
    result = _plan(problem, config, guidance, seed, fallback, action_order)
    if config.search.shortcut_m > 0 and result.success:
        result = shortcut.apply(problem, config, result, config.search.shortcut_m)
    return in_frame(problem, result)


def in_frame(problem: Problem, result: PlanResult) -> PlanResult:
    """`result` with its poses moved from the problem's local frame to the scenario's own
    (`problem.local_frame`: a no-op for maps near the origin)."""
    if problem.offset == (0.0, 0.0):
        return result
    shift = np.asarray(problem.offset, np.float64)
    moved = lambda p: None if p is None else np.concatenate([p[:, :2] + shift, p[:, 2:]], axis=1)  # noqa: E731
    return dataclasses.replace(result, path=moved(result.path), search_path=moved(result.search_path),
                               expanded_xy=np.asarray(result.expanded_xy) + shift)


def _plan(problem, config, guidance, seed, fallback, action_order) -> PlanResult:
    tight = not validate_query(problem)       # start or goal only clear by the exact test
    if any(boxed_ends(problem, config)):
        return escaping.plan_escaping(_plan, problem, config, guidance, seed, fallback, action_order)
    n_act = int(problem.prims.steer.shape[0])
    order = None if action_order is None else np.asarray(action_order, dtype=np.int64)
    if order is not None and sorted(order.tolist()) != list(range(n_act)):
        raise ValueError(f"action_order must be a permutation of 0..{n_act - 1}")
    fine = refined(problem, config) if config.search.refine_cells else problem
    result = None
    for st in stages(config, guidance, fallback):
        if result is not None:
            if result.success or result.out_of_budget:
                break
            if st.on == "exhausted" and not result.exhausted:
                continue
        if st.kind == "escape":
            ends = _escape_ends(problem, config) if result.exhausted else None
            if ends is not None:
                result = escaping.plan_escaping(_plan, problem, config, guidance, seed, fallback, action_order,
                                                ends, result)
            continue
        pr = fine if st.fine else problem
        result = _run_search(result, pr, config, guidance if st.guided else None, seed, order,
                             tight or st.fine, st.resume, st.fine, guidance is not None)
        result.fallback = result.fallback or st.fallback
    return result


def _run_search(first: PlanResult | None, problem: Problem, config: PlannerConfig, guidance, seed, order,
                tight: bool, resume: bool, fine: bool, guided_plan: bool = False) -> PlanResult:
    """A search stage with what is left of the budget, reported together with the stages before."""
    s = config.search
    spent_n, spent_t = (0, 0.0) if first is None else (first.expanded_nodes, first.time_s)
    guidance = settled(guidance, first)
    warmup(problem, config, guidance, tight)
    r = search(problem, config, guidance, seed, order, max(0, s.max_expansions - spent_n),
               max(0.0, s.time_limit_s - spent_t), tight, resume)
    cells = f"with {problem.cells.xy_cell_m:g} m cells and the exact footprint test" if fine else ""
    if first is None:
        r.reason = f"{'guided ' if guidance is not None else ''}{cells}: {r.reason}" if fine else r.reason
    else:
        what = " ".join(w for w in ("guided" if guidance is not None else "unguided" if guided_plan else "",
                                    cells if fine else "") if w)
        r.reason = f"{first.reason}; then {what}: {r.reason}"
    return merged(first, r)


def refined(problem: Problem, config: PlannerConfig) -> Problem:
    """The problem with closed-list cells of half the size in x and y, split by gear with
    `search.refine_gears` (compiled before use)."""
    return dataclasses.replace(problem, cells=problem.cells.refined(config.search.refine_gears))


def _escape_ends(problem: Problem, config: PlannerConfig) -> tuple[bool, bool] | None:
    """Which ends (start, goal) an exhausted plan leaves first (`escape.after_exhausted`): those
    without room, or None where no escape applies (off, none without room, or a start the
    holonomic map does not reach from the goal: the search ran dry for want of a way)."""
    if not (config.escape.enabled and config.escape.after_exhausted and _holonomically_connected(problem, config)):
        return None
    ends = tuple(not escape.has_room(problem, p) for p in (problem.scenario.start, problem.scenario.goal))
    return ends if any(ends) else None


def _holonomically_connected(problem: Problem, config: PlannerConfig) -> bool:
    hmap = step_lib.holonomic_map(problem, config)
    start = jnp.asarray(np.asarray(problem.scenario.start[:2], np.float32))[None]
    return bool(np.isfinite(np.asarray(heuristics.holonomic_lookup(hmap, start))[0]))


def warmup(problem: Problem, config: PlannerConfig, guidance: Guidance | None, tight: bool = False) -> None:
    """Compile every jitted function a search will call for this problem, before the clock."""
    key = (guidance is not None, config.search, config.motion, problem.cells, tight)   # frozen: hashable
    if key in problem.warmed:
        return
    guided = guidance is not None
    hmap = step_lib.holonomic_map(problem, config)
    n_act = int(problem.prims.steer.shape[0])
    node = step_lib.pack_nodes(np.empty(5 + n_act, np.float32), problem.scenario.start, 0.0, 0.0,
                               np.zeros(n_act, np.float32))
    batch = config.search.pop_batch
    dmap = step_lib.ones_map(problem.scenario.shape_hw) if guided else None
    k = step_lib.consts(problem, config, hmap, pruning.rule(**pruning.NONE) if guided else None, dmap, tight)
    step = step_lib.step_for(problem, config, guided, tight)
    np.asarray(step(k, node if batch == 1 else np.tile(node, (batch, 1))))
    if batch == 1:      # (its shots ride in the step with the shot: the search calls no other)
        np.asarray(step_lib.step_for(problem, config, guided, tight, fused=True)(k, node))
    else:
        step_lib.shot_for(problem, config, tight)(problem.scenario.start, 0.0, 0.0)
    if config.search.shortcut_m > 0:
        shortcut.warmup(problem, config)
    problem.warmed.add(key)


def prewarm(problem: Problem, config: PlannerConfig, guided: bool) -> None:
    """`warmup` for the query `plan` will see (a guided one with any map of the scenario's
    shape): call it before starting a clock that covers the inference."""
    g = Guidance(dmap=np.ones(problem.scenario.shape_hw, np.float32)) if guided else None
    first = refined(problem, config) if stages(config, g)[0].fine else problem
    warmup(first, config, g, first is not problem or not validate_query(problem))
    boxed_ends(problem, config)                   # compiles the escape when an end is boxed in
    if config.escape.enabled and config.escape.after_exhausted:
        escape.warmup(problem, config.escape)     # an exhausted search may escape

