#!/usr/bin/env python
"""What scaling out costs and buys on this machine: dataset generation with the local and the
Ray backend, and training steps on 1 vs N forced host devices.

* Dataset: the same --num-scenarios set generated with `--backend local` and `--backend ray`
  (both with --workers processes/CPUs), scenarios per second over the whole call (Ray's start
  included) and the merged files compared byte for byte.
* Training: seconds per train step of the experiment's model at its batch size, in a fresh
  process per device count (XLA_FLAGS=--xla_force_host_platform_device_count=N; the batch is
  split over the devices), after compilation, median of --steps; and the epoch time that
  implies for the dataset's 800 training scenarios (25 steps of 32).

Figures, not tests. Example: python scripts/bench_scaling.py --json out/bench_scaling.json
"""
import dataclasses
import os
import tempfile
import time

from nhastar_jax import cli, dataset, files, scaling

def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--num-scenarios", type=cli.pos_int, default=40)
    p.add_argument("--workers", type=cli.pos_int, default=2)
    p.add_argument("--devices", type=cli.pos_int, nargs="+", default=[1, 2])
    p.add_argument("--steps", type=cli.pos_int, default=10)
    p.add_argument("--skip-dataset", action="store_true")
    p.add_argument("--json", help="write the figures to this file")
    a = p.parse_args(argv)
    if a.json:
        files.check_output(a.json)
    exp = cli.experiment_from_args(a)
    exp = dataclasses.replace(exp, dataset=dataclasses.replace(exp.dataset, num_scenarios=a.num_scenarios,
                                                               chunk_size=5))
    res = {"workers": a.workers}
    if not a.skip_dataset:
        with tempfile.TemporaryDirectory() as tmp:
            outs = {}
            for backend in ("local", "ray"):
                outs[backend] = os.path.join(tmp, f"{backend}.npz")
                t = time.perf_counter()
                dataset.generate(exp, outs[backend], workers=a.workers, backend=backend)
                wall = time.perf_counter() - t
                res[f"dataset_{backend}"] = {"wall_s": wall, "scenarios_per_s": a.num_scenarios / wall}
                print(f"dataset, {backend} backend: {a.num_scenarios} scenarios in {wall:.1f} s "
                      f"({a.num_scenarios / wall:.2f} scenarios/s)")
            with open(outs["local"], "rb") as f1, open(outs["ray"], "rb") as f2:
                res["dataset_same_bytes"] = f1.read() == f2.read()
            print(f"merged files byte-identical: {res['dataset_same_bytes']}")
    res["train"] = {}
    for n in a.devices:
        r = scaling.train_step_time(exp, n, a.steps)
        r["epoch_s_800"] = 25 * r["step_s"]
        res["train"][str(n)] = r
        print(f"training, {n} forced host device(s): {r['step_s']:.2f} s per step of "
              f"{exp.train.batch_size}, ~{r['epoch_s_800']:.0f} s per 25-step epoch")
    cli.write_json(a.json, res)


if __name__ == "__main__":
    cli.run_main(main)
