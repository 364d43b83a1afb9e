"""One run of Algorithm 1 (Hybrid A*), with Algorithm 2 in the step when guided.

`search` is the loop, numbered by the paper's lines; the step (`step.make_step`) expands the
popped node, tries its analytic shot when due, and applies the pruning rule. Around it:
`MapSource` gives the step's constants (a pending map is made when the first pruning
expansion needs it, so a query whose first shot succeeds never runs the network), `Reserve`
keeps what pruning removed for a resumed fallback, and `_finish` builds the result.
"""
from __future__ import annotations

import dataclasses
import time

import jax.numpy as jnp
import numpy as np

from nhastar_jax import analytic
from nhastar_jax.config import PlannerConfig
from nhastar_jax.problem import Problem
from nhastar_jax.search import pruning
from nhastar_jax.search import step as step_lib
from nhastar_jax.search.frontier import Draws, Frontier, Tree
from nhastar_jax.search.pruning import Guidance
from nhastar_jax.search.result import EXHAUSTED, PlanResult, failure, gear_switches


def search(problem: Problem, config: PlannerConfig, guidance: Guidance | None, seed: int, order,
           max_expansions: int, time_limit_s: float, tight: bool = False, resume: bool = False) -> PlanResult:
    """Algorithm 1 from the problem's start; `tight` adds the exact footprint test where the
    disc cover rejects a motion; with `resume` (and guidance) an exhausted open list is refilled
    with what pruning removed and the search goes on unguided (reported as a fallback)."""
    s, t0 = config.search, time.perf_counter()
    run = _Run(problem, config, guidance, seed, order, tight, resume, t0)
    time_limit_s -= run.before                    # a pending query's budget counts from the query
    tree = Tree()
    frontier = Frontier(tree, problem.cells.n_cells)
    frontier.push_start(0.0, tuple(map(float, problem.scenario.start)), run.start_cell)   # 3: O <- {start}
    reason, found = EXHAUSTED, None
    while True:
        if not frontier and not run.reserve.refill(frontier, run.src):            # 4: while O is not empty
            break
        if run.expanded >= max_expansions:
            reason = f"expansion budget reached ({s.max_expansions})"
            break
        if time.perf_counter() - t0 > time_limit_s:
            reason = f"time limit reached ({s.time_limit_s:g} s)"
            break
        batch = frontier.pop_live(min(s.pop_batch, max_expansions - run.expanded))   # 5-6: n <- argmin f
        found, fused = run.shots(tree, batch)                                     # 7-9: analytic expansion
        if found is not None or not batch:
            if found is not None:
                break
            continue
        outs = run.expand(tree, batch, fused)                                     # 10: successors of n
        for nid, cols in zip(batch, outs):
            if fused:                                                             # 7-9: the shot in the call
                found = run.shot_of(tree.pose[nid], nid)
                if found is not None:
                    break
            frontier.push_successors(nid, cols, run.actions, run.dirs, run.steers)  # 11-18: O <- O + n'
            run.expanded_into(nid, tree.g[nid], cols)
        if found is not None:
            break
    return _finish(run, tree, found, "reached goal" if found is not None else reason, t0)


class MapSource:
    """The step's constants for one query. A pending map (`pruning.PendingMap`) is made when
    `ready` is first called, and the seconds that took are `wait`."""

    def __init__(self, problem: Problem, config: PlannerConfig, hmap, guidance: Guidance | None, tight: bool,
                 pending: bool):
        self.problem, self.config, self.hmap, self.g, self.tight = problem, config, hmap, guidance, tight
        self.wait, self._ones = 0.0, None
        self.now = None if pending else self._consts(None if guidance is None else guidance.dmap)

    def _consts(self, dmap):
        if self.g is None:
            return step_lib.consts(self.problem, self.config, self.hmap, tight=self.tight)
        return step_lib.consts(self.problem, self.config, self.hmap, pruning.rule_for(self.g, dmap), dmap, self.tight)

    def ones(self):
        """The constants with a map that keeps every successor (for a shot tried before the map)."""
        if self._ones is None:
            g = dataclasses.replace(self.g, area=0.0)
            ones = step_lib.ones_map(self.problem.scenario.shape_hw)
            self._ones = step_lib.consts(self.problem, self.config, self.hmap, pruning.rule_for(g, ones), ones,
                                         self.tight)
        return self._ones

    def ready(self):
        """The constants with the query's map, made now if it is pending."""
        if self.now is None:
            t = time.perf_counter()
            dmap = pruning.ready_map(self.g.dmap)
            self.wait = time.perf_counter() - t
            if self._ones is not None and self.g.area <= 0:     # the same rule: swap the map in
                self.now = self._ones._replace(dmap=jnp.asarray(dmap, jnp.float32))
            else:
                self.now = self._consts(dmap)
        return self.now


class Reserve:
    """GuidanceConfig.resume_fallback: the expansions that pruning removed successors from,
    pushed once (unboosted, where still the cheapest into their cells) when the guided search
    runs dry; it then goes on unguided in the same tree. Off: keeps and restores nothing."""

    def __init__(self, on: bool, dirs, steers, boost: float):
        self.on, self.dirs, self.steers, self.unboost = on, dirs, steers, 1.0 + boost
        self.deferred, self.restored = [], None

    def keep(self, nid: int, g: float, cols: list) -> None:
        if self.on:
            self.deferred.append((nid, g, cols))

    def refill(self, frontier: Frontier, src: MapSource) -> bool:
        """Whether the open list was refilled (once, and only with something pruned to restore)."""
        if not self.on or self.restored is not None or not self.deferred:
            return False
        src.now = src.now._replace(rule=pruning.unguided(src.now.rule))   # prune nothing from here on
        n = 0
        for nid, g, (x, y, theta, cost, f_h, h_rs, cell, _, pruned, length, *_) in self.deferred:
            for a, p in enumerate(pruned):
                if p > 0.5:
                    g2 = g + cost[a]
                    n += frontier.push_if_cheaper(g2 + f_h[a] / self.unboost, (x[a], y[a], theta[a]), g2, nid,
                                                  self.dirs[a], self.steers[a], int(cell[a]), h_rs[a], length[a])
        self.restored, self.deferred = n, []
        return bool(frontier)


class _Run:
    """A search's fixed inputs and counters: the jitted calls, the map source, the draws."""

    def __init__(self, problem, config, guidance, seed, order, tight, resume, t0):
        sc, s = problem.scenario, config.search
        self.problem, self.config, self.g = problem, config, guidance
        self.pending = guidance is not None and guidance.t_query is not None
        self.before = t0 - guidance.t_query if self.pending else 0.0
        hmap = step_lib.holonomic_map(problem, config)              # 1-2: the heuristic's map
        hmap.cost.block_until_ready()
        self.t_heur = time.perf_counter() - t0
        self.src = MapSource(problem, config, hmap, guidance, tight, self.pending)
        guided = guidance is not None
        self.step = step_lib.step_for(problem, config, guided, tight)
        self.fused = step_lib.step_for(problem, config, guided, tight, fused=True) if s.pop_batch == 1 else None
        self.shoot = step_lib.shot_for(problem, config, tight) if self.fused is None else None
        self.n_act = n = int(problem.prims.steer.shape[0])
        self.actions = list(range(n)) if order is None else order.tolist()   # the order successors are pushed in
        self.draws, self.no_draws = Draws(seed, n), np.zeros(n, np.float32)
        self.dirs = np.asarray(problem.prims.direction, np.float64).tolist()
        self.steers = np.asarray(problem.prims.steer, np.float64).tolist()
        self.reserve = Reserve(resume and guided, self.dirs, self.steers, guidance.heuristic_boost if guided else 0.0)
        self.start_cell = int(problem.cells.cell_of(np.asarray(sc.start, np.float64), sc.origin))
        self.expanded = self.attempts = self.pruned = 0
        self.t_steps = self.t_shots = 0.0
        self.since_shot = 10 ** 9        # the start's shot is always tried
        self.xy = []
        self.every = s.analytic_every_m

    def _row(self, tree: Tree, nid: int, out=None, draws: bool = True):
        """Node `nid` as the step's input row (Algorithm 2's draws when guided and `draws`)."""
        out = np.empty(5 + self.n_act, np.float32) if out is None else out
        return step_lib.pack_nodes(out, tree.pose[nid], tree.dir[nid], tree.steer[nid],
                                   self.draws() if draws and self.g is not None else self.no_draws)

    def shots(self, tree: Tree, batch: list):
        """Count the batch's expansions and try each due shot, in f order (the first found wins):
        -> (found or None, whether the shot rides in the node's step call)."""
        for nid in batch:
            self.expanded += 1
            self.xy.append(tree.pose[nid][:2])
            self.since_shot += 1
            if self.since_shot < max(1, int(tree.h_rs[nid] / self.every)):
                continue
            self.since_shot, self.attempts = 0, self.attempts + 1
            if self.fused is not None and self.src.now is not None:
                return None, True                   # tried in the node's step call (the batch's only node)
            t = time.perf_counter()
            if self.fused is None:                  # batched pops: the shot alone
                shot = self.shoot(tree.pose[nid], tree.dir[nid], tree.steer[nid])
            else:
                # The map is not made yet: the shot runs first (a query it solves never runs the
                # network), in a call whose expansion keeps everything and is dropped.
                out = np.asarray(self.fused(self.src.ones(), self._row(tree, nid, draws=False)))
                shot = step_lib.shot_in(out, tree.pose[nid], self.n_act, self.problem, self.config)
            self.t_shots += time.perf_counter() - t
            if shot is not None:
                return (nid, shot), False
        return None, False

    def expand(self, tree: Tree, batch: list, fused: bool) -> list:
        """The batch's expansions as named columns of Python floats (and the shot's rows)."""
        k = self.src.ready()
        n_pop = self.config.search.pop_batch
        packed = np.empty((n_pop, 5 + self.n_act), np.float32)
        for i, nid in enumerate(batch):
            self._row(tree, nid, packed[i])
        packed[len(batch):] = packed[0]                 # padded with copies of the first node
        t = time.perf_counter()
        if fused or n_pop == 1:
            a = np.asarray((self.fused if fused else self.step)(k, packed[0]))
            self.shot_out = a if fused else None
            outs = [step_lib.columns(a, self.n_act)]
        else:
            outs = [step_lib.columns(a, self.n_act) for a in np.asarray(self.step(k, packed))[:len(batch)]]
        dt = time.perf_counter() - t
        if fused:
            self.t_shots += dt
        else:
            self.t_steps += dt
        return outs

    def expanded_into(self, nid: int, g: float, cols: list) -> None:
        """Count what pruning removed from a node's successors (`cols[8]`), kept for a resume."""
        if self.g is not None:
            n = sum(v > 0.5 for v in cols[8])
            self.pruned += n
            if n:
                self.reserve.keep(nid, g, cols)

    def shot_of(self, pose, nid: int):
        """The shot that rode in the last step call (its node `nid`), if one was found."""
        shot = step_lib.shot_in(self.shot_out, pose, self.n_act, self.problem, self.config)
        return None if shot is None else (nid, shot)


def _finish(run: _Run, tree: Tree, found, reason: str, t0: float) -> PlanResult:
    """The result: the dense path (its making is part of the plan's time) and the counters."""
    path = chain = None
    if found is not None:
        nid, shot = found
        chain = tree.chain(nid)
        pick = lambda v, c: np.asarray([v[i] for i in c])      # noqa: E731
        path = analytic.reconstruct(run.problem, pick(tree.pose, chain), pick(tree.dir, chain[1:]),
                                    pick(tree.steer, chain[1:]), shot, pick(tree.length, chain[1:]),
                                    run.config.motion.substep_m)
        if len(path) < 2:                              # start == goal: a trivial, valid path
            path = np.concatenate([path, path])
    t_total = time.perf_counter() - t0
    restored = run.reserve.restored
    if restored is not None:
        reason = f"guided search failed ({EXHAUSTED}); unguided from its tree ({restored} pruned successors " \
                 f"restored): {reason}"
    g, src = run.g, run.src
    if run.pending:     # the wall time from the query; inference = what the search did not hide
        inf_t, t_all, t_search = run.before + src.wait, run.before + t_total, t_total - run.t_heur - src.wait
    else:
        inf_t = g.inference_time_s if g is not None else None
        t_all, t_search = t_total + (inf_t or 0.0), t_total - run.t_heur
    common = dict(expanded_nodes=run.expanded, open_list_nodes=len(tree), analytic_attempts=run.attempts,
                  time_s=t_all, heuristic_time_s=run.t_heur, inference_wait_s=src.wait, search_time_s=t_search,
                  inference_time_s=inf_t, pruned_successors=run.pruned,
                  expanded_xy=np.asarray(run.xy).reshape(-1, 2), fallback=restored is not None,
                  step_time_s=run.t_steps, shot_time_s=run.t_shots)
    if found is None:
        return failure(reason, **common)
    nid, shot = found
    return PlanResult(success=True, reason=reason, path=path,
                      path_length_m=sum(tree.length[i] for i in chain[1:]) + shot.length_m,
                      gear_switches=gear_switches(path), cost=tree.g[nid] + shot.cost, **common)
