#!/usr/bin/env python
"""Whether the map and the plans get better with more data: a learning curve from sweeps.

Give one `tune_guidance.py` sweep per model, each model trained on a dataset of another size
and every sweep run on the same validation lots (the largest dataset's validation split and
stream: the smaller datasets' scenarios are its first ones, with the same splits, since a
scenario is a function of its seed and index). Prints per training-split size the map's recall
of the conventional paths at a fixed area of free space (--area) and the planning figures of
the setting at --threshold; writes them as JSON and draws them (--figure).

Example (the paper lot at 250 / 500 / 1,000 / 3,000 scenarios):
  python scripts/make_dataset.py --num-scenarios 3000 --out data/train3000.npz      # and 250, 500
  python scripts/train.py --data data/train250.npz --workdir runs/lc250 --export runs/cvae250
  python scripts/tune_guidance.py --data data/train3000.npz --checkpoint runs/cvae250 --dry-run \\
      --stream --plan-scenarios 200 --sweep threshold=0.05,0.1,0.2,0.3,0.54 --baseline-weights 2 3 4 6 8 \\
      --results runs/sweep250.json
  python scripts/learning_curve.py runs/sweep250.json ... --figure lc.png      # each at its tuned τ
"""

from nhastar_jax import checkpoint, cli, files, plot, tuning


def main(argv=None):
    p = cli.parser(__doc__)
    p.add_argument("sweeps", nargs="+", help="tune_guidance.py --results files, one per model")
    p.add_argument("--threshold", type=cli.nonneg_float,
                   help="the setting whose plans to report (default: each model's own tuned τ, the sweep's choice)")
    p.add_argument("--area", type=cli.pos_float, default=0.15, help="free-space fraction for the recall (default 0.15)")
    p.add_argument("--json", help="write the rows here")
    p.add_argument("--figure", help="draw the curve here (PNG)")
    p.add_argument("--title", default="", help="the figure's title")
    a = p.parse_args(argv)
    for out in (a.json, a.figure):
        if out:
            files.check_output(out)
    sweeps = [tuning.check_sweep(files.read_json(f, "sweep"), f, a.threshold is None) for f in a.sweeps]
    metas = [checkpoint.read_meta(s["checkpoint"]) for s in sweeps]
    rows = tuning.learning_curve(sweeps, metas, a.threshold, a.area)
    print(f"| training scenarios | recall at {100 * a.area:.0f} % of free space | τ | open list | time vs weight 1.5 "
          f"| mean cost | fallback | cost-matched weight | time vs it |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['train_scenarios']} | {r['recall_at_area']:.3f} | {r['threshold']:g} | {r['median_open_list_ratio']:.3f} | "
              f"{r['median_time_ratio']:.3f} | {r['mean_cost_ratio']:.3f} | {100 * r['fallback_rate']:.1f} % | "
              f"{r['matched_weight']:g} | {r['matched_time_ratio']:.3f} |")
    cli.write_json(a.json, rows)
    if a.figure:
        print("wrote " + plot.learning_curve_figure(rows, a.figure, a.title))
    return 0


if __name__ == "__main__":
    cli.run_main(main)
