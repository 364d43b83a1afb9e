"""The benchmark's scenario groups and runs, and timing helpers (figures, never assertions)."""
from __future__ import annotations

import math
import time

import numpy as np

from nhastar_jax import levels, problem, tpcap, world
from nhastar_jax.config import Experiment


def best_of(fn, reps: int, rounds: int = 5) -> float:
    """Seconds per call of `fn`: the best of `rounds` means over `reps` calls (after one warm call)."""
    fn()
    out = []
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(reps):
            fn()
        out.append((time.perf_counter() - t) / reps)
    return min(out)


def median_of(fn, reps: int) -> float:
    """Median seconds per call of `fn` over `reps` calls (after one warm call)."""
    return medians_interleaved({"fn": fn}, reps)["fn"]


def medians_interleaved(fns: dict, reps: int) -> dict:
    """{name: median seconds per call} of several functions timed in turn within each of
    `reps` rounds (after one warm call each), so that drift of the machine hits all alike."""
    for fn in fns.values():
        fn()
    ts = {k: [] for k in fns}
    for _ in range(reps):
        for k, fn in fns.items():
            t = time.perf_counter()
            fn()
            ts[k].append(time.perf_counter() - t)
    return {k: sorted(v)[len(v) // 2] for k, v in ts.items()}


def benchmark_groups(exp: Experiment, tpcap_exp: Experiment, n_random: int, seed: int,
                     tpcap_dir: str | None) -> dict:
    """The benchmark's scenario groups: the fixed four, the TPCAP cases present, random lots."""
    groups = {"fixed": [(world.load_fixed_scenario(n), exp.planner) for n in (1, 2, 3, 4)]}
    found = tpcap.case_files(tpcap_dir) if tpcap_dir else []
    groups["tpcap"] = [(tpcap.load_tpcap(f), tpcap_exp.planner) for f in found]
    check = problem.make_pose_check(exp.planner)
    groups["random"] = [(levels.sample(np.random.default_rng([seed, 1000 + i]), exp, pose_ok=check,
                                       name=f"random-{i}"), exp.planner) for i in range(n_random)]
    return groups


def run_benchmark(groups: dict, guide=None, seed: int = 0, progress: bool = True,
                  repeats: int = 1) -> dict:
    """Every case of every group, conventional (or neural with `guide`): rows and aggregates.

    With `repeats` > 1 each case is planned that many times (the same seed, so the same search)
    and its row is the run of median time, with every run's time in `times_s`.
    """
    from tqdm.auto import tqdm

    from nhastar_jax import evaluate
    out = {}
    with tqdm(total=sum(len(v) for v in groups.values()), desc="benchmark", disable=not progress) as bar:
        for name, cases in groups.items():
            rows = []
            for sc, cfg in cases:
                pr = problem.prepare(sc, cfg)
                runs = sorted((evaluate.neural_run(pr, cfg, guide, seed) if guide is not None else evaluate.run(pr, cfg, None, seed)
                               for _ in range(repeats)), key=lambda r: r["time_s"])
                row = evaluate.strip(runs[(len(runs) - 1) // 2])
                row["times_s"] = [r["time_s"] for r in runs]
                rows.append(row)
                bar.update(1)
            out[name] = {"rows": rows, "aggregate": evaluate.aggregate(rows)}
    return out


def step_breakdown(pr: problem.Problem, cfg, n_nodes: int = 60, seed: int = 0) -> dict:
    """Where one node's time goes, per jitted call on `n_nodes` poses of the lot the exact test
    clears (each timed once per round, best of 3 rounds): an empty call (dispatch and transfer),
    the step with the disc cover alone, with the exact test behind it (tight mode) and with the
    node's analytic shot riding along; and for each, XLA's own count of its flops and
    transcendental functions (`cost_analysis`) and the disc-centre reads of the cover."""
    import jax
    import jax.numpy as jnp

    from nhastar_jax import exact
    from nhastar_jax.search import step as st
    rng = np.random.default_rng(seed)
    sc, (h, w) = pr.scenario, pr.grid.free.shape
    cand = np.c_[rng.uniform(sc.origin[0], sc.origin[0] + w * sc.resolution_m, 40 * n_nodes),
                 rng.uniform(sc.origin[1], sc.origin[1] + h * sc.resolution_m, 40 * n_nodes),
                 rng.uniform(-np.pi, np.pi, 40 * n_nodes)].astype(np.float32)
    poses = cand[np.asarray(exact.poses_clear(pr.footprint, jnp.asarray(cand)))][:n_nodes]
    n_act, n_sub, n_disc = (int(v) for v in pr.prims.local_discs.shape[:3])
    nodes = [st.pack_nodes(np.empty(5 + n_act, np.float32), p, 1.0, 0.0, np.zeros(n_act, np.float32)) for p in poses]
    hmap = st.holonomic_map(pr, cfg)

    def timed(fn, k):
        for nd in nodes[:3]:
            np.asarray(fn(k, nd))
        best = math.inf
        for _ in range(3):
            t = time.perf_counter()
            for nd in nodes:
                np.asarray(fn(k, nd))
            best = min(best, (time.perf_counter() - t) / len(nodes))
        ca = fn.lower(k, nodes[0]).compile().cost_analysis()
        ca = (ca[0] if isinstance(ca, list) else ca) or {}
        return {"us": 1e6 * best, "flops": float(ca.get("flops", float("nan"))),
                "transcendentals": float(ca.get("transcendentals", float("nan")))}

    out = {"nodes": len(nodes), "disc_reads": n_act * n_sub * n_disc, "sub_poses": n_act * n_sub,
           "exact_edges": int(pr.footprint.a.shape[0]),
           "empty_call": timed(jax.jit(lambda k, q: q[:3] + 1.0), None)}
    loose, tight = st.consts(pr, cfg, hmap), st.consts(pr, cfg, hmap, tight=True)
    out["cover"] = timed(st.step_for(pr, cfg, False, False, batch=1), loose)
    out["cover_and_exact"] = timed(st.step_for(pr, cfg, False, True, batch=1), tight)
    out["cover_and_exact_with_shot"] = timed(st.step_for(pr, cfg, False, True, fused=True, batch=1), tight)
    from nhastar_jax import search
    search.plan(pr, cfg)                                    # compiled, then timed
    res = search.plan(pr, cfg)
    n = max(res.expanded_nodes, 1)
    out["search"] = {"expansions": int(res.expanded_nodes), "success": bool(res.success),
                     "us_per_expansion": 1e6 * res.time_s / n, "step_us": 1e6 * res.step_time_s / n,
                     "shot_us": 1e6 * res.shot_time_s / n,
                     "loop_us": 1e6 * (res.search_time_s - res.step_time_s - res.shot_time_s) / n,
                     "rest_us": 1e6 * (res.time_s - res.search_time_s) / n}
    return out


def machine_limits(reps: int = 5) -> dict:
    """This core's measured limits for a roofline, through XLA as the step runs: the flop rate
    of a large float32 matmul, the rate of random gathers from a 4 MB table (a sensor-sized
    grid; the step's reads are gathers) and an empty jitted call's time (dispatch and the
    transfer back). XLA's own "bytes accessed" is no measure of a gather's reads (it counts
    the whole table), so the roofline counts the reads themselves."""
    import jax
    import jax.numpy as jnp
    n = 1024
    a = jnp.ones((n, n), jnp.float32)
    mm = jax.jit(lambda x: x @ x)
    t_mm = best_of(lambda: mm(a).block_until_ready(), reps, 3)
    table = jnp.ones(1 << 20, jnp.float32)
    idx = jnp.asarray(np.random.default_rng(0).integers(0, 1 << 20, 1 << 20), jnp.int32)
    gather = jax.jit(lambda t, i: t[i].sum())
    t_g = best_of(lambda: gather(table, idx).block_until_ready(), reps, 3)
    empty = jax.jit(lambda q: q[:3] + 1.0)
    q = np.zeros(8, np.float32)
    t_e = best_of(lambda: np.asarray(empty(q)), 50 * reps)
    return {"matmul_gflops": 2 * n ** 3 / t_mm / 1e9, "gathers_per_us": idx.shape[0] / t_g / 1e6,
            "empty_call_us": 1e6 * t_e}


def roofline(breakdown: dict, limits: dict) -> dict:
    """A `step_breakdown` result and `machine_limits` -> each step call's bound in place
    ("bound_us": the empty call + its flops at the matmul's rate + the cover's reads at the
    gather rate), the limits stored under "machine"; returns the limits."""
    breakdown["machine"] = limits
    for name in ("cover", "cover_and_exact", "cover_and_exact_with_shot"):
        r = breakdown[name]
        r["bound_us"] = (limits["empty_call_us"] + r["flops"] / limits["matmul_gflops"] / 1e3
                         + breakdown["disc_reads"] / limits["gathers_per_us"])
    breakdown["empty_call"]["bound_us"] = 0.0
    return limits
