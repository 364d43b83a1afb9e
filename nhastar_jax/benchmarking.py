"""The benchmark's scenario groups and runs, and timing helpers (figures, never assertions)."""
from __future__ import annotations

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
