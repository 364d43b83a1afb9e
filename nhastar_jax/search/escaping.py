"""A plan through escapes (escape.py): leave the start and/or goal, plan between the poses
with room, and join the pieces (a goal's escape driven backwards in time)."""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from nhastar_jax import escape
from nhastar_jax.config import PlannerConfig
from nhastar_jax.problem import Problem
from nhastar_jax.search.pruning import Guidance, ready_map
from nhastar_jax.search.result import PlanResult, failure, gear_switches, merged


def plan_escaping(plan_fn, problem, config, guidance, seed: int, fallback: bool, action_order,
                  ends: tuple[bool, bool] | None = None, first: PlanResult | None = None) -> PlanResult:
    """Leave the ends `ends` (default the boxed-in ones), plan between the poses with room with
    `plan_fn` (the stages' planner, the escape turned off), join the pieces. With `first` (a
    plan that exhausted its open list) in what is left of its budget, reported together."""
    sc, s = problem.scenario, config.search
    start_esc, goal_esc = ends if ends is not None else boxed_ends(problem, config)
    escape.warmup(problem, config.escape)
    t0 = time.perf_counter()
    if first is not None:
        # the first search's clock (inference included) is where this budget started
        origin, pending = t0 - first.time_s, False
        guidance = settled(guidance, first)
    else:
        # a pending query's clock started at the query; the budget counts from there
        pending = guidance is not None and guidance.t_query is not None
        origin = guidance.t_query if pending else t0
    deadline = origin + s.time_limit_s
    found, spent = {}, 0
    what = "boxed in (no primitive leaves it)" if first is None else "without room after the search exhausted"
    for end, pose, todo in (("start", sc.start, start_esc), ("goal", sc.goal, goal_esc)):
        if not todo:
            continue
        esc, why, n = escape.escape(problem, config.escape, pose, deadline)
        spent += n
        if esc is None:
            now = time.perf_counter()
            fail = failure(f"the {end} is {what} and escaping it failed: {why}", expanded_nodes=spent,
                           open_list_nodes=0, analytic_attempts=0,
                           time_s=now - (origin if first is None else t0), heuristic_time_s=0.0,
                           search_time_s=now - t0, inference_time_s=None, escape_expansions=spent)
            return _joined(first, fail)
        found[end] = esc
    t_escape = time.perf_counter() - t0
    inner_sc = dataclasses.replace(sc, start=tuple(found["start"].poses[-1]) if start_esc else sc.start,
                                   goal=tuple(found["goal"].poses[-1]) if goal_esc else sc.goal)
    inner = dataclasses.replace(problem, scenario=inner_sc, warmed=set(), checked={})
    # the plan between the poses with room gets what is left of the budget (a pending query's
    # search subtracts the time since the query itself)
    left = s.time_limit_s if pending else max(1e-3, deadline - time.perf_counter())
    budget = s.max_expansions - (first.expanded_nodes if first is not None else 0)
    inner_cfg = dataclasses.replace(config, search=dataclasses.replace(s, time_limit_s=left,
                                                                       max_expansions=max(1, budget)),
                                    escape=dataclasses.replace(config.escape, enabled=False))
    r = plan_fn(inner, inner_cfg, guidance, seed, fallback, action_order)
    notes = [f"{end} {'boxed in' if first is None else 'without room'}: left by {len(e.length)} moves "
             f"({e.expansions} escape expansions)" for end, e in found.items()]
    r.reason = f"{r.reason}; " + "; ".join(notes)
    r.expanded_nodes += spent
    r.open_list_nodes += sum(e.open_list_nodes for e in found.values())
    r.escape_expansions = spent
    r.search_time_s += t_escape
    if not pending:
        r.time_s += t_escape
    if r.success:                    # joining the pieces is part of the plan's time
        t_join = time.perf_counter()
        _join_pieces(r, problem, config, found)
        t_join = time.perf_counter() - t_join
        r.search_time_s += t_join
        r.time_s += t_join
    return _joined(first, r)


def _joined(first: PlanResult | None, second: PlanResult) -> PlanResult:
    """`second` reported together with the exhausted plan before it (if any)."""
    if first is None:
        return second
    second.reason = f"{first.reason}; escaping: {second.reason}"
    return merged(first, second)


def _join_pieces(r: PlanResult, problem, config, found: dict) -> None:
    """Replace r's path (between the poses with room) by the whole one, escapes included."""
    sc, v = problem.scenario, problem.vehicle
    spacing = config.motion.substep_m
    pieces, cost, length = [], r.cost, r.path_length_m
    if "start" in found:
        e = found["start"]
        pieces.append(escape.move_rows(e.poses, e.direction, e.steer, e.length, spacing, v.wheelbase_m))
        cost += escape.cost_of(e, config.costs, v.max_steer_rad, reverse=False)
        length += float(np.sum(e.length))
    pieces.append(r.path if not pieces else r.path[1:])
    if "goal" in found:
        e = found["goal"]
        back = escape.reverse_rows(escape.move_rows(e.poses, e.direction, e.steer, e.length, spacing,
                                                    v.wheelbase_m))
        pieces.append(back[1:])
        cost += escape.cost_of(e, config.costs, v.max_steer_rad, reverse=True)
        length += float(np.sum(e.length))
    path = np.concatenate(pieces)
    # a gear change where the pieces join costs what the search charges for one
    joins = np.cumsum([len(p) for p in pieces])[:-1] - 1
    cost += config.costs.switch_m * sum(1 for j in joins if path[j, 3] != path[j + 1, 3])
    path[0, :3], path[-1, :3] = sc.start, sc.goal
    r.path, r.cost, r.path_length_m = path, cost, length
    r.gear_switches = gear_switches(path)


def settled(guidance: Guidance | None, first: PlanResult | None) -> Guidance | None:
    """The guidance of a stage after `first`: a pending map is made by now, and its time is
    `first`'s, counted once."""
    if guidance is None or first is None or guidance.t_query is None:
        return guidance
    return dataclasses.replace(guidance, dmap=np.asarray(ready_map(guidance.dmap)), t_query=None,
                               inference_time_s=first.inference_time_s)


def boxed_ends(problem: Problem, config: PlannerConfig) -> tuple[bool, bool]:
    """Whether the start and the goal are boxed in (`escape.boxed`; False, False with the
    escape off). Kept on the problem and made before any clock, with the escape's step
    compiled when one is needed."""
    if not config.escape.enabled:
        return False, False
    key = ("boxed", config.escape)
    if key not in problem.checked:
        sc = problem.scenario
        ends = (escape.boxed(problem, sc.start), escape.boxed(problem, sc.goal))
        if any(ends):
            escape.warmup(problem, config.escape)
        problem.checked[key] = ends
    return problem.checked[key]
