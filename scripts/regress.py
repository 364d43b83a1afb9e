#!/usr/bin/env python
"""Record what the planners return on a fixed set of queries, or compare with a record.

A refactoring must not change a search: this plans the four fixed scenarios, the TPCAP cases
and N random lots of each level, conventionally and with each level's shipped model, and
writes one row per plan (success, cost, expansions, open-list nodes, fallback and a digest of
the path rounded to 1e-5). With --compare it exits 1 if any row differs from the record.

Examples:
  python scripts/regress.py --out out/regress_before.json
  python scripts/regress.py --out out/regress_after.json --compare out/regress_before.json
"""
import hashlib
import json
import os
import sys

import numpy as np

from nhastar_jax import cli, config, evaluate, files, guidance, levels, problem, tpcap, world


def _digest(path: np.ndarray) -> str:
    return hashlib.sha256(np.round(np.asarray(path, np.float64), 5).tobytes()).hexdigest()[:16]


def _row(name: str, planner: str, r: dict) -> dict:
    res = r["result"]
    return {"case": name, "planner": planner, "success": bool(res.success), "valid": r["valid"],
            "cost": round(float(res.cost), 6) if res.success else None,
            "expanded": res.expanded_nodes, "open_list": res.open_list_nodes,
            "fallback": bool(res.fallback), "path": _digest(res.path) if res.success else None}


def cases(n_random: int, tpcap_dir: str | None):
    """(name, scenario, experiment) of every query."""
    paper = config.load()
    for n in (1, 2, 3, 4):
        yield f"scenario-{n}", world.load_fixed_scenario(n), paper
    if tpcap_dir and os.path.isdir(tpcap_dir):
        tp = config.load(config.TPCAP_CONFIG)
        for f in tpcap.case_files(tpcap_dir):
            yield os.path.basename(f), tpcap.load_tpcap(f), tp
    for level in levels.LEVELS:
        exp = config.load(config.level_config(level))
        check = problem.make_pose_check(exp.planner)
        for i in range(n_random):
            sc = levels.sample(np.random.default_rng([7, i]), exp, pose_ok=check, name=f"{level}-{i}")
            yield sc.name, world.with_vehicle(sc, exp.vehicle) if sc.vehicle is None else sc, exp


def main(argv=None):
    p = cli.parser(__doc__)
    p.add_argument("--out", required=True, help="JSON record to write")
    p.add_argument("--compare", help="a record to compare with (exit 1 on any difference)")
    p.add_argument("--random", type=cli.nonneg_int, default=20, help="random lots per level (default 20)")
    p.add_argument("--tpcap-dir", default=os.path.join(config.REPO, "..", "shared", "tpcap"))
    a = p.parse_args(argv)
    files.check_output(a.out, "--out")
    guides = {}
    rows = []
    for name, sc, exp in cases(a.random, a.tpcap_dir):
        cfg = exp.planner
        pr = problem.prepare(sc, cfg)
        rows.append(_row(name, "hybrid", evaluate.run(pr, cfg)))
        print(json.dumps(rows[-1]), flush=True)
        if not name.endswith(".csv"):
            level = exp.level.name
            if level not in guides:
                guides[level] = guidance.load_guide(guidance.checkpoint_for(level), level=exp.level)
            rows.append(_row(name, "neural", evaluate.neural_run(pr, cfg, guides[level], seed=0)))
            print(json.dumps(rows[-1]), flush=True)
    files.write_json(a.out, {"rows": rows})
    if not a.compare:
        return 0
    old = {(r["case"], r["planner"]): r for r in json.load(open(a.compare))["rows"]}
    diff = [(r, old.get((r["case"], r["planner"]))) for r in rows if old.get((r["case"], r["planner"])) != r]
    for new, was in diff:
        print(f"DIFFERS {new['case']} {new['planner']}: was {was}, now {new}")
    print(f"{len(rows) - len(diff)} of {len(rows)} plans identical")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(cli.run_main(main, pin_search=True))
