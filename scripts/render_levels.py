#!/usr/bin/env python
"""Draw random samples of every scenario level (one row per level), with the conventional
planner's path on each (--plan).

Example: python scripts/render_levels.py --out docs/figures/levels.png --plan
"""
import numpy as np

from nhastar_jax import cli, config, files, levels, plot, problem, search


def main(argv=None):
    p = cli.parser(__doc__)
    p.add_argument("--out", required=True, help="output figure (.png, .pdf or .svg)")
    p.add_argument("--levels", nargs="+", choices=levels.LEVELS, default=list(levels.LEVELS))
    p.add_argument("--samples", type=cli.pos_int, default=4, help="samples per level")
    p.add_argument("--seed", type=cli.nonneg_int, default=0)
    p.add_argument("--plan", action="store_true", help="plan each sample and draw the path")
    a = p.parse_args(argv)
    files.check_output(a.out, "--out", files.FIGURE_FORMATS)
    samples, results = {}, {}
    for name in a.levels:
        exp = config.load(config.level_config(name))
        check = problem.make_pose_check(exp.planner)
        samples[name] = [levels.sample(np.random.default_rng([a.seed, i]), exp, pose_ok=check, name=f"seed {a.seed}, {i}")
                         for i in range(a.samples)]
        if a.plan:
            results[name] = [search.plan(problem.prepare(sc, exp.planner), exp.planner) for sc in samples[name]]
    print(f"wrote {plot.levels_figure(samples, a.out, results if a.plan else None)}")


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
