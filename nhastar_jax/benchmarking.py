"""Timing helpers for the benchmark scripts (figures, never assertions)."""
from __future__ import annotations

import time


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
