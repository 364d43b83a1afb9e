#!/usr/bin/env python
"""Reproduce the paper's Table I, run the held-out comparison with ablations, draw the figures.

Neural times always include the inference; JIT compilation happens before timing. Held-out
scenarios come from a seed stream no dataset run can produce, half of them with uniformly
random start headings (the training data has 0 and 180 deg only).

Example: python scripts/evaluate.py                     # full: Table I, 200 held-out, figures
         python scripts/evaluate.py --num 20 --no-ablations --no-figures   # a quick look
"""
import os

from nhastar_jax import cli, evaluate, files, guidance, report
from nhastar_jax.config import REPO


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--checkpoint", default=guidance.DEFAULT_CHECKPOINT)
    p.add_argument("--num", type=cli.nonneg_int, default=200, help="held-out scenarios (0: none)")
    p.add_argument("--runs", type=cli.pos_int, default=5, help="runs per fixed scenario (Table I)")
    p.add_argument("--seed", type=cli.nonneg_int, default=0)
    p.add_argument("--no-ablations", action="store_true")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--figdir", default=os.path.join(REPO, "docs", "figures"))
    p.add_argument("--json", default=None, help="write all numbers here")
    p.add_argument("--markdown", default=None, help="write the tables here")
    p.add_argument("--update-readme", action="store_true", help="replace the README's Results block")
    a = p.parse_args(argv)
    for path in (a.json, a.markdown):
        if path:
            files.check_output(path)
    exp = cli.experiment_from_args(a)
    guide = guidance.load_guide(a.checkpoint)
    t1 = evaluate.table1(guide, exp.planner, a.runs)
    out = {"guidance": dict(threshold=guide.cfg.threshold, prob=guide.cfg.prob,
                            num_samples=guide.cfg.num_samples), "table1": t1}
    summary = None
    if a.num > 0:
        h = evaluate.heldout(guide, exp, a.num, a.seed, ablations=not a.no_ablations)
        summary = h["summary"]
        out["heldout"] = {"summary": summary, "rows": h["rows"]}
    text = report.results_block(guide.cfg, t1, summary)
    print(text)
    if not a.no_figures:
        print("wrote " + ", ".join(evaluate.figures(guide, exp, a.figdir, a.runs)))
    if a.json:
        files.write_json(a.json, out)
        print(f"wrote {a.json}")
    if a.markdown:
        files.write_text(a.markdown, text)
        print(f"wrote {a.markdown}")
    if a.update_readme and report.replace_results_block(os.path.join(REPO, "README.md"), text):
        print("updated README.md")


if __name__ == "__main__":
    cli.run_main(main)
