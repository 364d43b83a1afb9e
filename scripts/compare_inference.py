#!/usr/bin/env python
"""Choose where a plan's inference runs (guidance.inference): "inline", "thread" or "process", paired.

On --num validation-stream lots of a level (the dataset config's validation indices, each at
its first draw: never a held-out test scenario), every lot is planned conventionally and with
the level's shipped model in each mode, the modes in rotating order. Prints each mode's median
time ratio against the conventional planner and its median inference time, each mode's median
time against the first mode's, and whether every mode expanded the same nodes (with the map
awaited at the first pruning expansion they must: only the clock differs). Figures, not tests.

Example: python scripts/compare_inference.py --level complex --num 40 --modes inline process
"""
import dataclasses

import numpy as np

from nhastar_jax import cli, evaluate, files, guidance, problem

MODES = ("inline", "thread", "process")


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--num", type=cli.pos_int, default=40, help="validation-stream lots")
    p.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES),
                   help="inference modes to compare (the first is the reference)")
    p.add_argument("--json", help="write the per-lot figures here")
    a = p.parse_args(argv)
    if a.json:
        files.check_output(a.json)
    modes = list(dict.fromkeys(a.modes))
    exp = cli.experiment_from_args(a)
    base = guidance.load_guide(guidance.checkpoint_for(exp.level.name), level=exp.level)
    guides = {m: guidance.Guide(base.model, dataclasses.replace(base.cfg, inference=m), exp.level) for m in modes}
    cfg = exp.planner
    rows = []
    from tqdm.auto import tqdm
    try:
        for j, (i, sc) in enumerate(tqdm(evaluate.validation_stream(a.num, exp), desc="lots", total=a.num)):
            pr = problem.prepare(sc, cfg)
            row = {"index": i, "hybrid": evaluate.strip(evaluate.run(pr, cfg, None, 0))}
            for m in modes[j % len(modes):] + modes[:j % len(modes)]:
                row[m] = evaluate.strip(evaluate.neural_run(pr, cfg, guides[m], 0))
            rows.append(row)
    finally:
        for g in guides.values():
            g.close()
    t = {k: np.array([r[k]["time_s"] for r in rows]) for k in ("hybrid", *modes)}
    inf = {k: np.array([r[k]["inference_time_s"] or 0.0 for r in rows]) for k in modes}
    ref = modes[0]
    summary = {"level": exp.level.name, "lots": len(rows), "modes": modes,
               "time_ratio": {k: float(np.median(t[k] / t["hybrid"])) for k in modes},
               f"time_over_{ref}": {k: float(np.median(t[k] / t[ref])) for k in modes},
               "inference_ms": {k: 1e3 * float(np.median(inf[k])) for k in modes},
               "same_expansions": all(len({r[m]["expanded"] for m in modes}) == 1 for r in rows)}
    print(f"{summary['level']}, {len(rows)} validation-stream lots:")
    for k in modes:
        print(f"  {k:8s} time ratio {summary['time_ratio'][k]:.3f}, time / {ref} {summary[f'time_over_{ref}'][k]:.3f}, "
              f"inference {summary['inference_ms'][k]:.2f} ms")
    print(f"  same expansions in every mode: {summary['same_expansions']}")
    if a.json:
        files.write_json(a.json, {"summary": summary, "rows": rows})
        print(f"wrote {a.json}")


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
