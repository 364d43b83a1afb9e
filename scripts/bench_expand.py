#!/usr/bin/env python
"""Benchmark the vectorised successor evaluation against the NumPy reference (figures, not tests).

Prints and optionally writes (--json) microseconds per node: one node per call including the
transfer back to NumPy, and per node for batches of 16, 64 and 256; the same for the NumPy
reference in the same run. Every figure includes checking all intermediate poses.
"""
import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from nhastar_jax import motion, reference, search, world  # noqa: E402


def best_of(fn, reps, rounds=5):
    out = []
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(reps):
            fn()
        out.append((time.perf_counter() - t) / reps)
    return min(out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--json", help="write the figures to this file")
    p.add_argument("--reps", type=int, default=300)
    a = p.parse_args(argv)
    sc = world.load_fixed_scenario(1)
    cfg = search.PlannerConfig()
    prims = motion.make_primitives(sc.vehicle_or_default, cfg.motion)
    grid = search.collision_grid(sc, prims, cfg.motion)
    free = np.asarray(grid.free)
    rng = np.random.default_rng(0)

    def poses(n):
        return np.c_[rng.uniform(3, 22, n), rng.uniform(3, 9, n), rng.uniform(-3.1, 3.1, n)].astype(np.float32)

    costs = jax.tree_util.tree_map(np.float32, cfg.costs)
    one = poses(1)[0]

    def single():
        out = motion.expand_jit(prims, grid, one, np.float32(1.0), np.float32(0.0), costs)
        return [np.asarray(x) for x in out]
    single()
    res = {"single_us": 1e6 * best_of(single, a.reps), "batch_us": {}}
    for b in (16, 64, 256):
        x, d, s = poses(b), np.ones(b, np.float32), np.zeros(b, np.float32)

        def batch():
            out = motion.expand_batch(prims, grid, x, d, s, costs)
            return [np.asarray(v) for v in out]
        batch()
        res["batch_us"][str(b)] = 1e6 * best_of(batch, max(5, a.reps // b * 4)) / b
    ref_one = one.astype(np.float64)
    res["numpy_single_us"] = 1e6 * best_of(
        lambda: reference.expand_np(ref_one, 1.0, 0.0, free, (0, 0), 0.1, motion=cfg.motion),
        max(20, a.reps // 5))
    res["numpy_batch_us"] = {}
    for b in (16, 64, 256):
        x = poses(b).astype(np.float64)
        res["numpy_batch_us"][str(b)] = 1e6 * best_of(
            lambda: [reference.expand_np(q, 1.0, 0.0, free, (0, 0), 0.1, motion=cfg.motion) for q in x],
            1, rounds=3) / b
    res["speedup_vs_numpy_at_256"] = res["numpy_batch_us"]["256"] / res["batch_us"]["256"]
    res["config"] = {"actions": int(prims.steer.shape[0]), "substeps": cfg.motion.n_substeps,
                     "discs": cfg.motion.n_discs, "grid": list(free.shape),
                     "jax": jax.__version__, "device": str(jax.devices()[0])}
    print(f"single node per call (incl. transfer): {res['single_us']:.1f} us   "
          f"NumPy reference: {res['numpy_single_us']:.1f} us")
    for b in ("16", "64", "256"):
        print(f"batch {b:>3}: {res['batch_us'][b]:.2f} us/node   NumPy: {res['numpy_batch_us'][b]:.1f} us/node")
    print(f"speed-up at batch 256: {res['speedup_vs_numpy_at_256']:.1f}x")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
        print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
