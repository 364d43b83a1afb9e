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
    fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return sorted(ts)[len(ts) // 2]
