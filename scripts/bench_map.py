#!/usr/bin/env python
"""Benchmark map building and planning on sensor-sized maps: each shipped scenario as polygons
and the same lot as a fused sensor map (`world.as_sensor_map`: 5,000 segments and 20,000
points by default), in the same run.

Prints per scenario the map-building time of each (best of --reps, with its parts), the plan
time of each (median of --reps, interleaved) and their ratios, and checks the sensor map's path
with the independent checker. Figures, not tests; the targets (plan time within 2x of the
polygon lot's, map building within 50 ms) are read off the table.
"""
import numpy as np

from nhastar_jax import checker, cli, files, problem, report, search, world
from nhastar_jax.benchmarking import medians_interleaved


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--segments", type=cli.pos_int, default=5000)
    p.add_argument("--points", type=cli.nonneg_int, default=20000)
    p.add_argument("--reps", type=cli.pos_int, default=5)
    p.add_argument("--json", help="write the figures to this file")
    a = p.parse_args(argv)
    if a.json:
        files.check_output(a.json, "--json")
    cfg = cli.experiment_from_args(a).planner
    rows = []
    for n in (1, 2, 3, 4):
        polygons = world.load_fixed_scenario(n)
        sensor = world.as_sensor_map(polygons, a.segments, a.points, seed=n)
        built = {}
        for name, sc in (("polygons", polygons), ("sensor", sensor)):
            problem.prepare(sc, cfg)                                    # first-call costs apart
            runs = [problem.prepare(sc, cfg) for _ in range(a.reps)]
            built[name] = min(runs, key=lambda pr: pr.map_time_s)
        for pr in built.values():
            search.plan(pr, cfg)                                        # compile before timing
        times = medians_interleaved({k: (lambda pr=pr: search.plan(pr, cfg)) for k, pr in built.items()}, a.reps)
        result = search.plan(built["sensor"], cfg)
        ok = result.success and checker.check_path(sensor, result.path).ok
        best = built["sensor"]
        rows.append({"scenario": n, "edges": len(best.footprint.a),
                     "build_polygons_ms": 1e3 * built["polygons"].map_time_s,
                     "build_sensor_ms": 1e3 * best.map_time_s,
                     "plan_polygons_ms": 1e3 * times["polygons"], "plan_sensor_ms": 1e3 * times["sensor"],
                     "plan_ratio": times["sensor"] / times["polygons"], "sensor_path_valid": ok,
                     "sensor_parts_ms": {k: round(1e3 * v, 1) for k, v in best.map_times.items()}})
    cols = [c for c in rows[0] if c != "sensor_parts_ms"]
    print(report.table(rows, cols))
    for r in rows:
        print(f"scenario {r['scenario']} sensor map building parts [ms]: {r['sensor_parts_ms']}")
    print(f"median plan ratio sensor / polygons: {np.median([r['plan_ratio'] for r in rows]):.2f}; "
          f"largest sensor map building: {max(r['build_sensor_ms'] for r in rows):.1f} ms")
    if a.json:
        files.write_json(a.json, {"segments": a.segments, "points": a.points, "rows": rows})
        print(f"wrote {a.json}")
    return 0 if all(r["sensor_path_valid"] for r in rows) else 1


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
