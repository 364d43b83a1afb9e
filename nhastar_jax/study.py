"""The evaluation study `scripts/evaluate.py` runs for each model: Table I on the paper's lot,
the held-out comparison with ablations and weighted baselines, map quality on a dataset's test
split; and the report of a stored run (`render`), so a README block is made from the numbers a
run wrote, never typed."""
from __future__ import annotations

import os

from nhastar_jax import dataset, evaluate, guidance, schema, tuning
from nhastar_jax.config import Experiment, GuidanceConfig

#: the paper lot's shipped models: name -> (checkpoint, what it is, its loss in words)
MODELS = {"default": (guidance.DEFAULT_CHECKPOINT, "the project's default model", "BCE on a soft target"),
          "paper": (guidance.PAPER_CHECKPOINT, "the paper's model as written", "L2 + 0.1 KL")}


def chosen_models(exp: Experiment, checkpoint: str | None, names) -> dict:
    """{name: (checkpoint, words)}: the given checkpoint, a hard level's own model, or the paper
    lot's shipped models (all, or those `names`)."""
    level_model = guidance.checkpoint_for(exp.level.name)
    if checkpoint:
        return {os.path.basename(checkpoint.rstrip("/")): (checkpoint, checkpoint)}
    if not names and level_model != guidance.DEFAULT_CHECKPOINT:
        return {exp.level.name: (level_model, f"the {exp.level.name} level's model")}
    return {k: MODELS[k][:2] for k in (names or MODELS)}


def model_study(guide: guidance.Guide, exp: Experiment, data: dict | None, num: int, seed: int, ablations,
                weights, runs: int, log=print) -> dict:
    """One model's numbers (JSON-able): its knobs, Table I on the paper's lot, the held-out study
    (`evaluate.heldout`) and the test split's map quality where `data` is of the same level."""
    res = {"guidance": schema.to_dict(guide.cfg), "level": exp.level.name}
    if exp.level.name == "paper":
        res["table1"] = evaluate.table1(guide, exp.planner, runs)
    if num > 0:
        h = evaluate.heldout(guide, exp, num, seed, ablations=ablations, weights=weights)
        res["heldout"] = {"summary": h["summary"], "rows": h["rows"]}
    if data is not None:
        test = [i for i in range(len(data["split"])) if data["split"][i] == 2]
        q, _ = tuning.split_map_quality(guide, data, test, tuning.THRESHOLDS, True, "test maps")
        keys = {"dataset_key": data["metadata"].get("config_key"), "model_dataset_key": guide.model.meta.get("dataset")}
        res["map_quality_test"] = {"by_tau": q, "area_bounded": tuning.area_bounded_recall(q), "n": len(test), **keys}
        if keys["dataset_key"] != keys["model_dataset_key"]:
            log(f"note: the model was trained on dataset {keys['model_dataset_key']}, this one is "
                f"{keys['dataset_key']}: check that its test lots are not ones the model was trained on")
    return res


def render(out: dict) -> tuple[str, dict, dict]:
    """A stored run ({model name: `model_study` result}) -> (its level, the models and Table I
    as `report` takes them)."""
    models, t1s, level = {}, {}, None
    for name, res in out.items():
        level = res.get("level", "paper")
        m = {"guidance": schema.build(GuidanceConfig, res["guidance"], f"{name}: guidance"), "about": name}
        if "heldout" in res:
            m["summary"] = res["heldout"]["summary"]
        if "map_quality_test" in res:
            q = {float(t): v for t, v in res["map_quality_test"]["by_tau"].items()}
            m.update(quality=q, quality_n=res["map_quality_test"]["n"], bounded=res["map_quality_test"]["area_bounded"])
        if "table1" in res:
            t1s[name] = {int(k): v for k, v in res["table1"].items()}
        models[name] = m
    return level, models, t1s


def same_level_data(path: str, exp: Experiment, log=print) -> dict | None:
    """The dataset at `path` for the test split's map quality, or None (absent, or another level's)."""
    if not os.path.isfile(path):
        log(f"{path}: no dataset there, map quality skipped (make it with scripts/make_dataset.py)")
        return None
    data = dataset.load(path)
    if dataset.experiment_of(data).level != exp.level:
        log(f"{path}: a dataset of another level, map quality skipped")
        return None
    return data
