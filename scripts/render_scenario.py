#!/usr/bin/env python
"""Render a scenario (polygons, start and goal) beside its condition image to PNG.

Example: python scripts/render_scenario.py --scenario 2 --out s2.png
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from nhastar_jax import cli, plot, world  # noqa: E402
from nhastar_jax.config import ConfigError  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    cli.add_scenario_args(p)
    p.add_argument("--out", required=True, help="output PNG")
    p.add_argument("--save-json", help="also write the scenario in the JSON format")
    a = p.parse_args(argv)
    try:
        sc, _, _ = cli.scenario_from_args(a)
    except (world.ScenarioError, ConfigError) as e:
        cli.fail(str(e))
    plot.scenario_figure(sc, world.condition_image(sc), a.out)
    print(f"wrote {a.out}")
    if a.save_json:
        world.save_scenario(sc, a.save_json)
        print(f"wrote {a.save_json}")


if __name__ == "__main__":
    main()
