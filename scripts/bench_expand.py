#!/usr/bin/env python
"""Benchmark the jitted successor evaluation against the vectorised NumPy reference.

Prints and optionally writes (--json) microseconds per node: one node per call including the
transfer back to NumPy, and per node for batches of 16, 64 and 256; the same for the NumPy
reference (arrays over nodes, actions, substeps and discs: no per-element Python loop) in the
same run. Every figure includes checking all intermediate poses. With --breakdown (and --level),
where a search node's time goes instead (`benchmarking.step_breakdown`), as a roofline: each
step call's time beside this core's measured limits (`benchmarking.machine_limits`: the flop
rate, the gather rate, an empty call), and a search's time per expansion split into the step
calls, the shots and the Python loop. Two JAX entry points are
timed: the generic `expand_jit` / `expand_batch` (tables passed on every call) and
`motion.NodeExpander` (tables bound once per map, one packed input and output), the one to use
for many nodes on one map. Figures, not tests.
"""
import jax
import numpy as np

from nhastar_jax import benchmarking, cli, exact, files, levels, motion, problem, reference, world
from nhastar_jax.benchmarking import best_of


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--json", help="write the figures to this file")
    p.add_argument("--reps", type=cli.pos_int, default=300)
    p.add_argument("--breakdown", action="store_true",
                   help="instead: where a search node's time goes on a lot of the level (--level): an "
                   "empty call, the step with the cover, with the exact test, with the shot; XLA's flops; "
                   "the roofline against this core's measured limits; a search's time per expansion")
    a = p.parse_args(argv)
    if a.json:
        files.check_output(a.json)
    exp = cli.experiment_from_args(a)
    if a.breakdown:
        return breakdown(exp, a.json)
    sc = world.load_fixed_scenario(1)
    prims = motion.make_primitives(exp.vehicle, exp.motion)
    grid = problem.collision_grid(sc, prims, exp.motion)
    free = np.asarray(grid.free)
    rng = np.random.default_rng(0)

    def poses(n):
        return np.c_[rng.uniform(3, 22, n), rng.uniform(3, 9, n), rng.uniform(-3.1, 3.1, n)].astype(np.float32)

    # the cost weights live on the device, made once per query as the search makes them
    costs = jax.tree_util.tree_map(lambda v: jax.numpy.float32(v), exp.costs)
    one = poses(1)[0]

    def single():
        return [np.asarray(x) for x in motion.expand_jit(prims, grid, one, np.float32(1.0), np.float32(0.0), costs)]
    bound = motion.NodeExpander(prims, grid, exp.costs)
    res = {"single_us": 1e6 * best_of(single, a.reps), "batch_us": {}, "numpy_batch_us": {},
           "bound_single_us": 1e6 * best_of(lambda: bound(one, 1.0, 0.0), a.reps), "bound_batch_us": {}}
    ref = dict(free=free, origin_xy=(0.0, 0.0), resolution_m=sc.resolution_m, vehicle=exp.vehicle,
               motion=exp.motion, costs=exp.costs)
    res["numpy_single_us"] = 1e6 * best_of(lambda: reference.expand_np(one, 1.0, 0.0, **ref), max(20, a.reps // 5))
    for b in (16, 64, 256):
        x, d, s = poses(b), np.ones(b, np.float32), np.zeros(b, np.float32)

        def batch():
            return [np.asarray(v) for v in motion.expand_batch(prims, grid, x, d, s, costs)]
        res["batch_us"][str(b)] = 1e6 * best_of(batch, max(5, a.reps // b * 4)) / b
        res["bound_batch_us"][str(b)] = 1e6 * best_of(lambda: bound.batch(x, d, s), max(5, a.reps // b * 4)) / b
        x64 = x.astype(np.float64)
        res["numpy_batch_us"][str(b)] = 1e6 * best_of(lambda: reference.expand_np(x64, d, s, **ref),
                                                      max(3, a.reps // b)) / b
    res["speedup_vs_numpy_at_256"] = res["numpy_batch_us"]["256"] / min(res["batch_us"]["256"],
                                                                       res["bound_batch_us"]["256"])
    res["config"] = {"actions": int(prims.steer.shape[0]), "substeps": exp.motion.n_substeps,
                     "discs": exp.motion.n_discs, "grid": list(free.shape),
                     "jax": jax.__version__, "device": str(jax.devices()[0])}
    print(f"single node per call (incl. transfer): expand_jit {res['single_us']:.1f} us, "
          f"NodeExpander {res['bound_single_us']:.1f} us   NumPy reference: {res['numpy_single_us']:.1f} us")
    for b in ("16", "64", "256"):
        print(f"batch {b:>3}: expand_batch {res['batch_us'][b]:.2f} us/node, NodeExpander.batch "
              f"{res['bound_batch_us'][b]:.2f} us/node   NumPy: {res['numpy_batch_us'][b]:.1f} us/node")
    print(f"speed-up over vectorised NumPy at batch 256: {res['speedup_vs_numpy_at_256']:.1f}x")
    cli.write_json(a.json, res)


def breakdown(exp, json_path):
    cfg = exp.planner
    sc = levels.sample(np.random.default_rng([11, 1]), exp, pose_ok=problem.make_pose_check(cfg))
    res = benchmarking.step_breakdown(problem.prepare(sc, cfg), cfg)
    print(f"{exp.level.name}: {res['nodes']} nodes the exact test clears; per node {res['sub_poses']} sub-poses, "
          f"{res['disc_reads']:,} disc-centre reads, exact test against {res['exact_edges']} edges ({exact.LOCAL_EDGES} near ones)")
    lim = benchmarking.roofline(res, benchmarking.machine_limits())
    print(f"this core: {lim['matmul_gflops']:.1f} Gflop/s (matmul), {lim['gathers_per_us']:.0f} random gathers a us, "
          f"an empty call {lim['empty_call_us']:.1f} us")
    print(f"  {'per call':28s} {'time':>10s} {'kflop':>8s} {'Gflop/s':>8s} {'bound':>9s}  (the roofline: the empty "
          f"call + the flops at the matmul's rate + the cover's {res['disc_reads']:,} reads at the gather rate)")
    for name in ("empty_call", "cover", "cover_and_exact", "cover_and_exact_with_shot"):
        r = res[name]
        print(f"  {name.replace('_', ' '):28s} {r['us']:7.1f} us {r['flops'] / 1e3:8.0f} "
              f"{r['flops'] / max(r['us'], 1e-9) / 1e3:8.2f} {r['bound_us']:6.1f} us")
    s = res["search"]
    print(f"  the search on this lot: {s['us_per_expansion']:.1f} us per expansion ({s['expansions']} expansions, "
          f"{1e6 / s['us_per_expansion']:,.0f} per second, solved {s['success']}): the step calls {s['step_us']:.1f}, "
          f"the shots {s['shot_us']:.1f}, the Python loop {s['loop_us']:.1f}, outside the search (maps, path) "
          f"{s['rest_us']:.1f} us")
    cli.write_json(json_path, res)
    return 0


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
