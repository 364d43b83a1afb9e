#!/usr/bin/env python
"""Reproduce the paper's Table I, run the held-out comparison with ablations, measure map
quality on the dataset's test split, draw the figures; for each model given.

Neural times always include the inference (the wall time from the query to the path; the
network runs at the first pruning expansion); JIT compilation happens before timing. Held-out
scenarios come from a seed stream no dataset run can produce, half of them with uniformly
random start headings (the training data has 0 and 180 deg only). Map quality needs the
dataset (--data): the recall of the conventional planner's path by the map above tau, and the
free space above tau, on its test split.

By default both shipped models are evaluated: `default` (checkpoints/cvae, what plan.py uses)
and `paper` (checkpoints/cvae_paper, the paper's loss as written); with --level LEVEL, the
level's own model (checkpoints/cvae_LEVEL) where one ships.

With --update-readme the README's block of the level is regenerated from the run's numbers;
--report FILE renders a run stored with --json (no planning), e.g. to regenerate a block.

Example: python scripts/evaluate.py --update-readme            # everything, both models
         python scripts/evaluate.py --num 20 --no-ablations --no-figures --model default
         python scripts/evaluate.py --report docs/results/heldout_complex_a75e1ef.json.gz --update-readme
"""
import json
import os

from nhastar_jax import cli, evaluate, figures, files, guidance, report, study
from nhastar_jax.config import REPO


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--model", choices=sorted(study.MODELS), action="append",
                   help="evaluate this shipped model (repeatable; default: all)")
    p.add_argument("--checkpoint", help="evaluate this checkpoint instead of the shipped models")
    p.add_argument("--data", default="data/train.npz", help="dataset for the test-split map quality (skipped if absent)")
    p.add_argument("--num", type=cli.nonneg_int, default=200, help="held-out scenarios (0: none)")
    p.add_argument("--runs", type=cli.pos_int, default=5, help="runs per fixed scenario (Table I)")
    p.add_argument("--seed", type=cli.nonneg_int, default=0)
    p.add_argument("--conventional-only", action="store_true",
                   help="only the conventional planner on --num held-out scenarios of the level")
    p.add_argument("--no-ablations", action="store_true")
    p.add_argument("--ablations", nargs="+", choices=evaluate.ABLATIONS,
                   help="only these ablations (default: all; the weak pair runs together)")
    p.add_argument("--baseline-weights", nargs="*", type=cli.pos_float, metavar="W",
                   default=list(evaluate.BASELINE_WEIGHTS),
                   help="also run the conventional planner at these heuristic weights and compare the neural "
                        "planner with the fastest whose mean path cost is no higher (default: %(default)s)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--figdir", default=os.path.join(REPO, "docs", "figures"))
    p.add_argument("--json", help="write all numbers here (.json or .json.gz)")
    p.add_argument("--markdown", help="write the tables here")
    p.add_argument("--report", metavar="FILE", help="render a run stored with --json instead of running one")
    p.add_argument("--update-readme", action="store_true", help="replace the README's block of the level")
    a = p.parse_args(argv)
    for path in (a.json, a.markdown):
        if path:
            files.check_output(path)
    if not a.no_figures and not a.report:
        files.check_output_dir(a.figdir, "--figdir")
    if a.report:
        level, models, t1s = study.render(files.read_json(a.report))
        return _publish(a, None, level, models, t1s)
    exp = cli.experiment_from_args(a)
    if a.conventional_only:
        st = evaluate.conventional_study(exp, a.num)
        text = report.level_block(st)
        print(text)
        _write(a, st, text)
        return 0
    chosen = study.chosen_models(exp, a.checkpoint, a.model)
    guides = {name: guidance.load_guide(path, level=exp.level) for name, (path, _) in chosen.items()}
    data = study.same_level_data(a.data, exp)
    out = {}
    for name, guide in guides.items():
        print(f"== {name}: {chosen[name][0]}")
        out[name] = study.model_study(guide, exp, data, a.num, a.seed,
                                      False if a.no_ablations else (a.ablations or True), a.baseline_weights, a.runs)
    level, models, t1s = study.render(json.loads(json.dumps(out, default=float)))
    if not a.no_figures:
        _figures(a, exp, guides, models, data)
    return _publish(a, out, level, models, t1s)


def _figures(a, exp, guides, models, data) -> None:
    with_weights = {n: m["summary"] for n, m in models.items() if m.get("summary", {}).get("weighted_baselines")}
    if with_weights:
        from nhastar_jax import plot
        print("wrote " + plot.tradeoff_figure(with_weights, os.path.join(a.figdir, f"tradeoff_{exp.level.name}.png"),
                                              f"{exp.level.name} level, {a.num} held-out lots: speed against path cost"))
    if exp.level.name != "paper":
        for guide in guides.values():
            if guide.experiment is not None and guide.experiment.level == exp.level:
                print("wrote " + figures.level_figure(guide, exp, a.figdir))
        return
    name = "default" if "default" in guides else next(iter(guides))
    print("wrote " + ", ".join(figures.figures(guides[name], exp, a.figdir, a.runs)))
    if data is not None:
        print("wrote " + figures.samples_figure(guides[name], data, os.path.join(a.figdir, "samples.png")))


def _publish(a, numbers, level: str, models: dict, t1s: dict) -> int:
    text = report.results_block(models, t1s)
    print(text)
    _write(a, numbers, text)
    if a.update_readme:
        block = report.level_results(level, models, t1s)
        if report.replace_results_block(os.path.join(REPO, "README.md"), block, level):
            print(f"updated README.md ({level})")
        else:
            print(f"README.md has no block for {level} (<!-- results:{level}:start -->)")
    return 0


def _write(a, numbers, text: str) -> None:
    if a.json and numbers is not None:
        files.write_json(a.json, numbers)
        print(f"wrote {a.json}")
    if a.markdown:
        files.write_text(a.markdown, text)
        print(f"wrote {a.markdown}")


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
