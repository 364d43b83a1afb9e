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

Example: python scripts/evaluate.py --update-readme            # everything, both models
         python scripts/evaluate.py --num 20 --no-ablations --no-figures --model default
"""
import os

from nhastar_jax import cli, dataset, evaluate, figures, files, guidance, report, schema, tuning
from nhastar_jax.config import REPO

#: name -> (checkpoint, what it is, its loss in words)
MODELS = {"default": (guidance.DEFAULT_CHECKPOINT, "the project's default model", "BCE on a soft target"),
          "paper": (guidance.PAPER_CHECKPOINT, "the paper's model as written", "L2 + 0.1 KL")}


def about(what: str, loss: str, guide) -> str:
    """A shipped model's line in the Results block: what it is, its loss in words, then its
    layout as the checkpoint says it (so the line cannot go stale when the model is retrained)."""
    m = guide.model.config
    res = guide.experiment.lot.resolution_m * m.output_stride if guide.experiment is not None else None
    out = f", {res:g} m decoder output" if res is not None else ""
    return f"{what} ({loss}, conv {'/'.join(str(c) for c in m.channels)}{out})"


def _write(a, numbers: dict, text: str) -> None:
    if a.json:
        files.write_json(a.json, numbers)
        print(f"wrote {a.json}")
    if a.markdown:
        files.write_text(a.markdown, text)
        print(f"wrote {a.markdown}")


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--model", choices=sorted(MODELS), action="append",
                   help="evaluate this shipped model (repeatable; default: all)")
    p.add_argument("--checkpoint", help="evaluate this checkpoint instead of the shipped models")
    p.add_argument("--data", default="data/train.npz", help="dataset for the test-split map quality "
                                                            "(skipped if absent)")
    p.add_argument("--num", type=cli.nonneg_int, default=200, help="held-out scenarios (0: none)")
    p.add_argument("--runs", type=cli.pos_int, default=5, help="runs per fixed scenario (Table I)")
    p.add_argument("--seed", type=cli.nonneg_int, default=0)
    p.add_argument("--conventional-only", action="store_true",
                   help="only the conventional planner on --num held-out scenarios of the level "
                        "(success, expansions, time, failure reasons)")
    p.add_argument("--no-ablations", action="store_true")
    p.add_argument("--ablations", nargs="+", choices=evaluate.ABLATIONS,
                   help="only these ablations (default: all; the weak pair runs together)")
    p.add_argument("--baseline-weights", nargs="*", type=cli.pos_float, metavar="W",
                   default=list(evaluate.BASELINE_WEIGHTS),
                   help="also run the conventional planner at these heuristic weights on the held-out "
                        "lots, and compare the neural planner with the fastest of them whose mean "
                        "path cost is no higher than its own (default: %(default)s; none: no values)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--figdir", default=os.path.join(REPO, "docs", "figures"))
    p.add_argument("--json", default=None, help="write all numbers here")
    p.add_argument("--markdown", default=None, help="write the tables here")
    p.add_argument("--update-readme", action="store_true", help="replace the README's Results block")
    a = p.parse_args(argv)
    for path in (a.json, a.markdown):
        if path:
            files.check_output(path)
    if not a.no_figures:
        files.check_output_dir(a.figdir, "--figdir")
    exp = cli.experiment_from_args(a)
    if a.conventional_only:
        st = evaluate.conventional_study(exp, a.num)
        text = report.level_block(st)
        print(text)
        _write(a, st, text)
        return
    level_model = guidance.checkpoint_for(exp.level.name)
    if a.checkpoint:
        chosen = {os.path.basename(a.checkpoint.rstrip("/")): (a.checkpoint, a.checkpoint)}
    elif not a.model and level_model != guidance.DEFAULT_CHECKPOINT:       # a hard level's own model
        chosen = {exp.level.name: (level_model, f"the {exp.level.name} level's model")}
    else:
        chosen = {k: MODELS[k][:2] for k in (a.model or MODELS)}
    guides = {name: guidance.load_guide(path, level=exp.level) for name, (path, _) in chosen.items()}
    paper = exp.level.name == "paper"
    data = dataset.load(a.data) if os.path.isfile(a.data) else None
    if data is None:
        print(f"{a.data}: no dataset there, map quality skipped (make it with scripts/make_dataset.py)")
    elif dataset.experiment_of(data).level != exp.level:
        print(f"{a.data}: a dataset of another level, map quality skipped")
        data = None
    for name, guide in guides.items():
        if guide.experiment is not None and guide.experiment.level != exp.level:
            print(f"note: model {name} was trained for level {guide.experiment.level.name}, not "
                  f"{exp.level.name}: its rows plan unguided (flagged unsupported)")
    out, models, t1s = {}, {}, {}
    for name, guide in guides.items():
        print(f"== {name}: {chosen[name][0]}")
        m = {"guidance": guide.cfg, "about": about(*MODELS[name][1:], guide) if name in MODELS and not a.checkpoint
             else chosen[name][1]}
        res = {"guidance": schema.to_dict(guide.cfg), "level": exp.level.name}
        if paper:                      # Table I is the paper's four scenarios of its own lot
            t1s[name] = res["table1"] = evaluate.table1(guide, exp.planner, a.runs)
        if a.num > 0:
            h = evaluate.heldout(guide, exp, a.num, a.seed,
                                 ablations=False if a.no_ablations else (a.ablations or True),
                                 weights=a.baseline_weights)
            m["summary"] = h["summary"]
            res["heldout"] = {"summary": h["summary"], "rows": h["rows"]}
        if data is not None:
            test = [i for i in range(len(data["split"])) if data["split"][i] == 2]
            q, _ = tuning.split_map_quality(guide, data, test, tuning.THRESHOLDS, True, "test maps")
            m.update(quality=q, quality_n=len(test), bounded=tuning.area_bounded_recall(q))
            keys = {"dataset_key": data["metadata"].get("config_key"),
                    "model_dataset_key": guide.model.meta.get("dataset")}
            res["map_quality_test"] = {"by_tau": q, "area_bounded": m["bounded"], "n": len(test), **keys}
            if keys["dataset_key"] != keys["model_dataset_key"]:
                # the key also changes when the config schema grows, so this is said, not refused
                print(f"note: model {name} was trained on dataset {keys['model_dataset_key']}, {a.data} is "
                      f"{keys['dataset_key']}: its test split is of the same level, but check that its lots "
                      f"are not ones the model was trained on")
        models[name], out[name] = m, res
    text = report.results_block(models, t1s)
    print(text)
    with_weights = {n: m["summary"] for n, m in models.items() if m.get("summary", {}).get("weighted_baselines")}
    if not a.no_figures and with_weights:
        from nhastar_jax import plot
        print("wrote " + plot.tradeoff_figure(
            with_weights, os.path.join(a.figdir, f"tradeoff_{exp.level.name}.png"),
            f"{exp.level.name} level, {a.num} held-out lots: speed against path cost"))
    if not a.no_figures and not paper:
        for name, guide in guides.items():
            if guide.experiment is not None and guide.experiment.level == exp.level:
                print("wrote " + figures.level_figure(guide, exp, a.figdir))
    if not a.no_figures and paper:
        name = "default" if "default" in guides else next(iter(guides))
        print("wrote " + ", ".join(figures.figures(guides[name], exp, a.figdir, a.runs)))
        if data is not None:
            print("wrote " + figures.samples_figure(guides[name], data, os.path.join(a.figdir, "samples.png")))
    _write(a, out, text)
    if a.update_readme and report.replace_results_block(os.path.join(REPO, "README.md"), text):
        print("updated README.md")


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
