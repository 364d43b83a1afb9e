#!/usr/bin/env python
"""Benchmark a planner on the four fixed scenarios, the TPCAP cases present and random lots.

Prints a per-group table and aggregates (success, time, nodes, expansions per second, path
length, gear switches, validity under the independent checker) and where the time went per
expanded node (jitted step calls, analytic shots, heuristic map, inference, the Python loop);
--json writes everything. Neural times include inference. Each case is planned --repeats times (the same search each
time) and reported by its run of median time: single runs of millisecond plans are noisy.

Example: python scripts/benchmark.py --planner hybrid --json bench.json

Side by side with PythonRobotics' Hybrid A* (issue 10's speed-up figure): clone it once,
  git clone https://github.com/AtsushiSakai/PythonRobotics ../PythonRobotics
  python scripts/benchmark.py --random 0 --pythonrobotics ../PythonRobotics
and its planner runs on the fixed scenarios and the TPCAP cases in the same run, each case in a
child process on the same core, with its own resolutions and costs and the scenario's car
(nhastar_jax/pythonrobotics.py says what is adapted). Nothing of it is copied here.

Side by side with OMPL (`pip install ompl`): --ompl runs, per case, RRTConnect (its first
solution within --ompl-first seconds) and BIT* (after --ompl-optimal seconds) with OMPL's
Reeds-Shepp space and an exact footprint check, every path through our checker
(nhastar_jax/ompl_peer.py).
"""
import os

from nhastar_jax import benchmarking, cli, config, evaluate, files, report

COLS = ["case", "success", "valid", "time_s", "expanded", "open_list", "expansions_per_s",
        "length_m", "gear_switches"]
#: The TPCAP cases with the most expansions (issue 10's loop figure), fixed before any run.
BUSIEST_TPCAP = ("2", "3", "8", "10")


def main(argv=None):
    p = cli.parser(__doc__)
    cli.add_config_arg(p)
    p.add_argument("--planner", choices=["hybrid", "neural"], default="hybrid")
    p.add_argument("--random", type=cli.nonneg_int, default=100, help="random lot scenarios")
    p.add_argument("--tpcap-dir", default=os.path.join(config.REPO, "..", "shared", "tpcap"))
    p.add_argument("--seed", type=cli.nonneg_int, default=0)
    p.add_argument("--repeats", type=cli.pos_int, default=3, help="runs per case (the median is reported)")
    p.add_argument("--pythonrobotics", metavar="DIR",
                   help="a PythonRobotics checkout: run its Hybrid A* on the fixed and TPCAP cases too")
    p.add_argument("--pr-timeout", type=cli.pos_float, default=60.0,
                   help="seconds before a PythonRobotics plan is stopped (default 60)")
    p.add_argument("--ompl", action="store_true", help="run OMPL's RRTConnect and BIT* on every case too")
    p.add_argument("--ompl-first", type=cli.pos_float, default=20.0, help="RRTConnect's budget per case [s]")
    p.add_argument("--ompl-optimal", type=cli.pos_float, default=10.0, help="BIT*'s time per case [s]")
    p.add_argument("--json")
    a = p.parse_args(argv)
    if a.json:
        files.check_output(a.json)
    if a.pythonrobotics:
        from nhastar_jax import pythonrobotics
        try:
            pythonrobotics.check_checkout(a.pythonrobotics)
        except pythonrobotics.CheckoutError as e:
            cli.fail(f"--pythonrobotics {e}")
    if a.ompl:
        from nhastar_jax import ompl_peer
        if not ompl_peer.available():
            cli.fail("--ompl needs OMPL: pip install ompl")
    exp = cli.experiment_from_args(a)
    guide = None
    if a.planner == "neural":
        from nhastar_jax import guidance
        guide = guidance.load_guide(guidance.checkpoint_for(exp.level.name))
    groups = benchmarking.benchmark_groups(exp, config.load(config.TPCAP_CONFIG), a.random, a.seed, a.tpcap_dir)
    res = benchmarking.run_benchmark(groups, guide, a.seed, repeats=a.repeats)
    for name in ("fixed", "tpcap"):
        if res[name]["rows"]:
            print(f"\n{name}:")
            print(report.table(res[name]["rows"], COLS))
    # the loop figure: the TPCAP cases with the most expansions, per second of plan time
    busy = [r for r in res["tpcap"]["rows"] if r["case"].rsplit("Case", 1)[-1] in BUSIEST_TPCAP]
    if busy:
        res["tpcap_busiest"] = {"cases": [r["case"] for r in busy],
                                "expansions_per_s_plan": sum(r["expanded"] for r in busy) / sum(r["time_s"] for r in busy)}
        print(f"\nTPCAP cases {', '.join(BUSIEST_TPCAP)}: "
              f"{res['tpcap_busiest']['expansions_per_s_plan']:,.0f} expansions per second of plan time")
    agg = [{"group": k, **v["aggregate"]} for k, v in res.items() if "aggregate" in v]
    print("\naggregate:")
    print(report.table(agg, list(agg[0])))
    split = []
    for k, v in list(res.items()):
        t = evaluate.time_split(v["rows"]) if isinstance(v, dict) and v.get("rows") else {}
        if t:
            v["time_split"] = t
            split.append({"group": k, **t})
    if busy:
        res["tpcap_busiest"]["time_split"] = evaluate.time_split(busy)
        split.append({"group": f"tpcap {', '.join(BUSIEST_TPCAP)}", **res["tpcap_busiest"]["time_split"]})
    if split:
        print("\nwhere the time went, per expanded node [us] (step and shot calls incl. dispatch; "
              "rest: the Python loop, path reconstruction and escapes):")
        print(report.table(split, list(split[0])))
    out = {"planner": a.planner, "groups": res}
    if a.pythonrobotics:
        cmp = pythonrobotics.compare(a.pythonrobotics, groups, res, timeout_s=a.pr_timeout)
        out["pythonrobotics"] = cmp
        print(f"\nPythonRobotics' Hybrid A* beside ours, same run (obstacles as points every "
              f"{cmp['point_spacing_m']} m; stopped at {a.pr_timeout:g} s):")
        print(report.table(cmp["rows"], ["group", "case", "ours_time_s", "pr_time_s", "speedup", "pr_success",
                                         "pr_valid", "ours_length_m", "pr_length_m", "ours_gear_switches",
                                         "pr_gear_switches", "pr_reason"]))
        print(f"it solved {cmp['pr_solved']} / {cmp['cases']} ({cmp['pr_valid']} valid under our checker); "
              f"median speed-up {cmp['median_speedup_solved']:.1f}x on the cases both solved, "
              f"{cmp['median_speedup_all_lower_bound']:.1f}x on all (stopped runs at the timeout: a lower bound); "
              f"ratio of median times {cmp['ratio_of_medians_solved']:.1f}x")
    if a.ompl:
        cmp = ompl_peer.compare(groups, res, a.ompl_first, a.ompl_optimal, a.seed, switch_m=exp.planner.costs.switch_m)
        out["ompl"] = cmp
        print(f"\nOMPL beside ours, same run (RRTConnect within {a.ompl_first:g} s, BIT* after {a.ompl_optimal:g} s):")
        print(report.table(cmp["rows"], ["group", "case", "ours_time_s", "rrtconnect_time_s", "time_ratio_vs_rrtconnect",
                                         "ours_length_m", "rrtconnect_length_m", "bitstar_length_m",
                                         "length_ratio_vs_bitstar", "cost_ratio_vs_bitstar", "ours_gear_switches", "rrtconnect_gear_switches",
                                         "bitstar_gear_switches", "rrtconnect_valid", "bitstar_valid"]))
        print(f"solved and valid of {cmp['cases']}: ours {cmp['success']['ours']}, RRTConnect "
              f"{cmp['success']['rrtconnect']}, BIT* {cmp['success']['bitstar']}; median time against RRTConnect's "
              f"first solution {cmp['median_time_ratio_vs_rrtconnect']:.3f}, median length against BIT*'s "
              f"{cmp['median_length_ratio_vs_bitstar']:.3f}, median cost (length + {cmp['switch_m']:g} m a gear "
              f"switch) against BIT*'s {cmp['median_cost_ratio_vs_bitstar']:.3f}")
    cli.write_json(a.json, out)


if __name__ == "__main__":
    cli.run_main(main, pin_search=True)
