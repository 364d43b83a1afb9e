#!/usr/bin/env python
"""Choose where a plan's inference runs (guidance.inference): "thread" or "inline", paired.

On --num validation-stream lots of a level (the dataset config's validation indices, each at
its first draw: never a held-out test scenario), every lot is planned conventionally and with
the level's shipped model in both modes, the two modes in alternating order. Prints the median
time ratios against the conventional planner, the median inline / thread time, the inference
times and whether both modes expanded the same nodes (they must: only the clock differs).
Figures, not tests.

Example: python scripts/compare_inference.py --level complex --num 40
"""
import dataclasses

import numpy as np

from nhastar_jax import cli, evaluate, files, guidance, problem


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--num", type=cli.pos_int, default=40, help="validation-stream lots")
    p.add_argument("--json", help="write the per-lot figures here")
    a = p.parse_args(argv)
    if a.json:
        files.check_output(a.json)
    exp = cli.experiment_from_args(a)
    base = guidance.load_guide(guidance.checkpoint_for(exp.level.name), level=exp.level)
    guides = {m: guidance.Guide(base.model, dataclasses.replace(base.cfg, inference=m), exp.level)
              for m in ("thread", "inline")}
    cfg = exp.planner
    rows = []
    from tqdm.auto import tqdm
    for j, (i, sc) in enumerate(tqdm(evaluate.validation_stream(a.num, exp), desc="lots", total=a.num)):
        pr = problem.prepare(sc, cfg)
        row = {"index": i, "hybrid": evaluate.strip(evaluate.run(pr, cfg, None, 0))}
        for m in (("thread", "inline") if j % 2 == 0 else ("inline", "thread")):
            row[m] = evaluate.strip(evaluate.neural_run(pr, cfg, guides[m], 0))
        rows.append(row)
    t = {k: np.array([r[k]["time_s"] for r in rows]) for k in ("hybrid", "thread", "inline")}
    inf = {k: np.array([r[k]["inference_time_s"] or 0.0 for r in rows]) for k in ("thread", "inline")}
    summary = {"level": exp.level.name, "lots": len(rows),
               "time_ratio": {k: float(np.median(t[k] / t["hybrid"])) for k in ("thread", "inline")},
               "inline_over_thread_time": float(np.median(t["inline"] / t["thread"])),
               "inference_ms": {k: 1e3 * float(np.median(inf[k])) for k in inf},
               "same_expansions": all(r["thread"]["expanded"] == r["inline"]["expanded"] for r in rows)}
    print(f"{summary['level']}, {len(rows)} validation-stream lots: time ratio thread "
          f"{summary['time_ratio']['thread']:.3f}, inline {summary['time_ratio']['inline']:.3f}; inline / thread "
          f"time {summary['inline_over_thread_time']:.3f}; inference thread {summary['inference_ms']['thread']:.2f} ms, "
          f"inline {summary['inference_ms']['inline']:.2f} ms; same expansions: {summary['same_expansions']}")
    if a.json:
        files.write_json(a.json, {"summary": summary, "rows": rows})
        print(f"wrote {a.json}")


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
