#!/usr/bin/env python
"""Benchmark the neural inference per query: condition image + K decoder samples + transfer.

For each checkpoint (default: the two shipped models) and each K it prints the median over
--reps queries after compilation of:
  * `query_ms`: what a guided plan pays (`Guide.distribution_map` with the planner's map
    building given): the two arrows drawn on the device on the obstacle raster map building
    put there (`inference.make_arrows`, a jitted call of its own), the condition encoder
    once, K decoder samples in one batched call, the mean, the transfer;
  * `query_raster_ms`: the same when the obstacle raster is rasterised again (no map building
    at hand: the polygons are tested per pixel);
  * the parts: `arrows_device_ms` (the query's arrows, on the device), `condition_ms` (the
    same arrows drawn in NumPy, `world.condition_image`, as queries did before 2026-12-16's
    2026-12-16, and as `query_raster_ms` still does), `raster_ms` (the obstacle raster alone) and
    `network_ms` (encoder + K decodes + transfer: the fast pass of `nhastar_jax.inference`)
    and `flax_network_ms` (the same function through the Flax modules, `guidance.make_sampler`,
    in the same run).
The four are timed in turn within each of --reps rounds (so each call finds the others' data in
the cache, not its own: closer to a plan, whose search runs before its first pruning expansion,
than back-to-back calls). Targets (issue 11): query_ms <= 5 ms for the default model, <= 10 ms
for the paper's. Figures, not tests; the machine's timings drift between runs, so compare
figures of one run.

Example: python scripts/bench_inference.py --json out/bench_inference.json
"""
import os

import jax
import numpy as np

from nhastar_jax import checkpoint, cli, files, geometry, guidance, inference, problem, world
from nhastar_jax.benchmarking import median_of, medians_interleaved
from nhastar_jax.config import REPO, GuidanceConfig

SHIPPED = {"default": guidance.DEFAULT_CHECKPOINT, "paper": guidance.PAPER_CHECKPOINT}


def bench(path: str, samples, reps: int, scenario: int) -> dict:
    model = checkpoint.load_model(path)
    sc = world.load_fixed_scenario(scenario)
    pr = problem.prepare(sc, model.experiment.planner)
    out = {"checkpoint": os.path.relpath(path, REPO), "decoder_output_hw": list(model.config.output_hw),
           "raster_ms": 1e3 * median_of(lambda: geometry.occupancy(
               sc.shape_hw, sc.origin, sc.resolution_m, list(sc.obstacles), list(sc.polylines)), reps),
           "condition_ms": 1e3 * median_of(lambda: world.condition_image(sc, pr.occupancy), reps),
           "by_K": {}}
    draw = inference.make_arrows(sc.resolution_m)
    poses = [np.asarray(v, np.float32) for v in (sc.start, sc.goal, sc.origin)]
    out["arrows_device_ms"] = 1e3 * median_of(lambda: np.asarray(draw(pr.occupancy_device, *poses)), reps)
    cond = world.condition_image(sc, pr.occupancy)
    for k in samples:
        g = guidance.Guide(model, GuidanceConfig(num_samples=k))
        g.warmup()
        key = jax.random.key(0)
        ref = guidance.make_sampler(model.graphdef, model.config, k, g.cfg.temperature)
        m = medians_interleaved({
            "query_ms": lambda: g.distribution_map(sc, 0, problem=pr),
            "query_raster_ms": lambda: g.distribution_map(sc, 0),
            "network_ms": lambda: np.asarray(g._sample(cond, key)),
            "flax_network_ms": lambda: np.asarray(ref(model.params, model.stats, cond, key))}, reps)
        out["by_K"][str(k)] = {name: 1e3 * v for name, v in m.items()}
    return out


def main(argv=None):
    p = cli.parser(__doc__)
    p.add_argument("--checkpoint", action="append", help="a checkpoint to time (repeatable; default: "
                                                         "checkpoints/cvae and checkpoints/cvae_paper)")
    p.add_argument("--samples", type=cli.pos_int, nargs="+", default=[1, 2, 4])
    p.add_argument("--reps", type=cli.pos_int, default=50)
    p.add_argument("--scenario", type=int, choices=(1, 2, 3, 4), default=2)
    p.add_argument("--json", help="write the figures to this file")
    a = p.parse_args(argv)
    if a.json:
        files.check_output(a.json)
    paths = {os.path.basename(c.rstrip("/")): c for c in a.checkpoint} if a.checkpoint else SHIPPED
    res = {"devices": f"{jax.device_count()} x {jax.devices()[0].platform}", "scenario": a.scenario,
           "models": {name: bench(path, a.samples, a.reps, a.scenario) for name, path in paths.items()}}
    for name, r in res["models"].items():
        print(f"{name} ({r['checkpoint']}, decoder output {r['decoder_output_hw'][1]} x "
              f"{r['decoder_output_hw'][0]}): raster {r['raster_ms']:.2f} ms (map building), "
              f"arrows {r['arrows_device_ms']:.2f} ms on the device ({r['condition_ms']:.2f} ms in NumPy)")
        for k, v in r["by_K"].items():
            print(f"  K={k}: query {v['query_ms']:.2f} ms (network {v['network_ms']:.2f} ms; the Flax "
                  f"reference pass {v['flax_network_ms']:.2f} ms, ratio "
                  f"{v['network_ms'] / v['flax_network_ms']:.2f}); rasterising again: "
                  f"{v['query_raster_ms']:.2f} ms")
    cli.write_json(a.json, res)


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
