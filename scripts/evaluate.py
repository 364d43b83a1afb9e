#!/usr/bin/env python
"""Reproduce the paper's Table I, run the held-out comparison with ablations, draw the figures.

Neural times always include the decoder's inference; JIT compilation happens before timing.
Held-out scenarios come from a seed stream no dataset run uses, half of them with uniformly
random start headings (the training data has 0 and 180 deg only).

Example: python scripts/evaluate.py                     # full: Table I, 200 held-out, figures
         python scripts/evaluate.py --num 20 --no-ablations --no-figures   # a quick look
"""
import argparse
import os
import re
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from nhastar_jax import cli, evaluate, guidance, training  # noqa: E402
from nhastar_jax import config as config_lib  # noqa: E402


def fmt_table1(t1: dict) -> str:
    rows = [{"": "Time (mean of 5) hybrid / neural [ms]",
             **{f"Scen. {n}": f"{1e3 * v['hybrid_time_s']:.1f} / {1e3 * v['neural_time_s']:.1f}" for n, v in t1.items()}},
            {"": "of which inference [ms]", **{f"Scen. {n}": f"{1e3 * v['neural_inference_s']:.1f}" for n, v in t1.items()}},
            {"": "Open-list nodes hybrid / neural", **{f"Scen. {n}": f"{v['hybrid_open_list']:.0f} / {v['neural_open_list']:.0f}" for n, v in t1.items()}},
            {"": "Time reduction", **{f"Scen. {n}": f"{v['time_reduction_pct']:.1f}%" for n, v in t1.items()}},
            {"": "Node reduction", **{f"Scen. {n}": f"{v['node_reduction_pct']:.1f}%" for n, v in t1.items()}}]
    return cli.table(rows, [""] + [f"Scen. {n}" for n in t1])


def fmt_heldout(s: dict) -> str:
    names = list(s["planners"])
    rows = []
    for k in names:
        st = s["planners"][k]
        pr = s["paired_vs_hybrid"].get(k, {})
        rows.append({"planner": k, "success": f"{100 * st['success_rate']:.1f}%",
                     "median ms": f"{1e3 * st['median_time_s']:.1f}", "p90 ms": f"{1e3 * st['p90_time_s']:.1f}",
                     "expanded": f"{st['median_expanded']:.0f}", "open list": f"{st['median_open_list']:.0f}",
                     "length m": f"{st['median_length_m']:.1f}", "switches": f"{st['median_gear_switches']:.0f}",
                     "time ratio": f"{pr.get('median_time_ratio', float('nan')):.3f}",
                     "open-list ratio": f"{pr.get('median_open_list_ratio', float('nan')):.3f}",
                     "cost ratio": f"{pr.get('median_cost_ratio', float('nan')):.3f}",
                     "fallback": f"{100 * st['fallback_rate']:.1f}%"})
    return cli.table(rows, list(rows[0]))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=guidance.DEFAULT_CHECKPOINT)
    p.add_argument("--guidance-config", default=guidance.DEFAULT_GUIDANCE_CONFIG)
    p.add_argument("--num", type=int, default=200, help="held-out scenarios")
    p.add_argument("--runs", type=int, default=5, help="runs per fixed scenario (Table I)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-ablations", action="store_true")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--figdir", default=os.path.join(cli.REPO, "docs", "figures"))
    p.add_argument("--json", default=None, help="write all numbers here")
    p.add_argument("--markdown", default=None, help="write the tables here")
    p.add_argument("--update-readme", action="store_true", help="replace the README's Results block")
    a = p.parse_args(argv)
    try:
        guide = guidance.load_guide(a.checkpoint, a.guidance_config)
    except (training.CheckpointError, config_lib.ConfigError) as e:
        cli.fail(str(e))
    cfg = config_lib.load_planner_config(os.path.join(cli.REPO, "configs", "planner.json"))
    g = guide.cfg
    t1 = evaluate.table1(guide, cfg, a.runs)
    md = [f"Guidance: tau = {g.threshold}, p = {g.prob}, K = {g.num_samples} (chosen on the validation split).",
          "", "**Table I** (four fixed scenarios, mean of five runs; neural time includes inference):", "",
          fmt_table1(t1)]
    print("\n".join(md))
    out = {"guidance": {"threshold": g.threshold, "prob": g.prob, "num_samples": g.num_samples},
           "table1": t1}
    if a.num > 0:
        h = evaluate.heldout(guide, cfg, a.num, a.seed, ablations=not a.no_ablations)
        s = h["summary"]
        ood = s["ood_heading"]
        block = ["", f"**Held-out scenarios** ({s['n']}, from a seed stream no dataset uses; "
                     f"{ood['n']} with random start headings). Ratios are per-scenario medians "
                     f"against conventional Hybrid A* (for `neural_weak`: against `hybrid_weak`):", "",
                 fmt_heldout(s), "",
                 f"Median recall of the conventional path's poses by the map above tau: "
                 f"{s['median_recall_of_hybrid_path']:.3f}. Random-heading subset: median open-list "
                 f"ratio {ood['paired']['median_open_list_ratio']:.3f}, time ratio "
                 f"{ood['paired']['median_time_ratio']:.3f}. Hard subset ({s['hard_subset']['n']} "
                 f"scenarios where conventional planning takes >= 100 ms): median open-list ratio "
                 f"{s['hard_subset']['paired']['median_open_list_ratio']:.3f}, time ratio "
                 f"{s['hard_subset']['paired']['median_time_ratio']:.3f}."]
        print("\n".join(block))
        md += block
        out["heldout"] = {"summary": s, "rows": h["rows"]}
    if not a.no_figures:
        paths = evaluate.figures(guide, cfg, a.figdir, a.runs)
        print("wrote " + ", ".join(paths))
    text = "\n".join(md) + "\n"
    if a.json:
        cli.write_json(a.json, out)
        print(f"wrote {a.json}")
    if a.markdown:
        with open(a.markdown, "w") as f:
            f.write(text)
        print(f"wrote {a.markdown}")
    if a.update_readme:
        readme = os.path.join(cli.REPO, "README.md")
        src = open(readme).read()
        new, n = re.subn(r"(<!-- results:start -->\n).*?(<!-- results:end -->)",
                         lambda m: m.group(1) + text + m.group(2), src, flags=re.S)
        if n:
            open(readme, "w").write(new)
            print("updated README.md")


if __name__ == "__main__":
    main()
