#!/usr/bin/env python
"""Render a scenario (polygons, start and goal) beside its condition image.

Example: python scripts/render_scenario.py --scenario 2 --out s2.png
"""
from nhastar_jax import cli, files, plot, world


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_scenario_args(p)
    p.add_argument("--out", required=True, help="output figure (.png, .pdf or .svg)")
    p.add_argument("--save-json", help="also write the scenario in the JSON format")
    a = p.parse_args(argv)
    files.check_output(a.out, "--out", files.FIGURE_FORMATS)
    if a.save_json:
        files.check_output(a.save_json, "--save-json")
    sc, _, _ = cli.scenario_from_args(a)
    plot.scenario_figure(sc, world.condition_image(sc), a.out)
    print(f"wrote {a.out}")
    if a.save_json:
        world.save_scenario(sc, a.save_json)
        print(f"wrote {a.save_json}")


if __name__ == "__main__":
    cli.run_main(main)
