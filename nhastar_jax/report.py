"""Markdown for people: tables of results and the README's generated Results block."""
from __future__ import annotations

import math
import re

from nhastar_jax import files

RESULTS_BLOCK = re.compile(r"(<!-- results:start -->\n).*?(<!-- results:end -->)", re.S)


def table(rows: list[dict], cols: list[str]) -> str:
    """A markdown table; floats to 4 significant digits, NaN as n/a."""
    def fmt(v):
        if isinstance(v, float):
            return "n/a" if math.isnan(v) else f"{v:.4g}"
        return str(v)
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(fmt(r.get(c, "")) for c in cols) + " |")
    return "\n".join(out)


def _f(v, spec, scale=1.0, suffix=""):
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{scale * v:{spec}}{suffix}"


def table1(t1: dict) -> str:
    cols = [f"Scen. {n}" for n in t1]
    runs = next(iter(t1.values()))["runs"]
    rows = [
        {"": f"Time (mean of {runs}) hybrid / neural [ms]",
         **{f"Scen. {n}": f"{_f(v['hybrid_time_s'], '.1f', 1e3)} / {_f(v['neural_time_s'], '.1f', 1e3)}"
            for n, v in t1.items()}},
        {"": "of which inference [ms]", **{f"Scen. {n}": _f(v["neural_inference_s"], ".1f", 1e3) for n, v in t1.items()}},
        {"": "Open-list nodes hybrid / neural",
         **{f"Scen. {n}": f"{v['hybrid_open_list']:.0f} / {v['neural_open_list']:.0f}" for n, v in t1.items()}},
        {"": "Time reduction", **{f"Scen. {n}": _f(v["time_reduction_pct"], ".1f", suffix="%") for n, v in t1.items()}},
        {"": "Node reduction", **{f"Scen. {n}": _f(v["node_reduction_pct"], ".1f", suffix="%") for n, v in t1.items()}}]
    return table(rows, [""] + cols)


def heldout(s: dict) -> str:
    rows = []
    for k, st in s["planners"].items():
        pr = s["paired_vs_hybrid"].get(k, {})
        rows.append({"planner": k, "success": _f(st["success_rate"], ".1f", 100, "%"),
                     "median ms": _f(st["median_time_s"], ".1f", 1e3), "p90 ms": _f(st["p90_time_s"], ".1f", 1e3),
                     "expanded": _f(st["median_expanded"], ".0f"), "open list": _f(st["median_open_list"], ".0f"),
                     "length m": _f(st["median_length_m"], ".1f"),
                     "switches": _f(st["median_gear_switches"], ".0f"),
                     "time ratio": _f(pr.get("median_time_ratio", math.nan), ".3f"),
                     "open-list ratio": _f(pr.get("median_open_list_ratio", math.nan), ".3f"),
                     "cost ratio": _f(pr.get("median_cost_ratio", math.nan), ".3f"),
                     "fallback": _f(st["fallback_rate"], ".1f", 100, "%")})
    return table(rows, list(rows[0]))


def replace_results_block(readme_path: str, text: str) -> bool:
    """Replace the README's generated Results block (atomically); False if it has none."""
    with open(readme_path) as f:
        src = f.read()
    new, n = RESULTS_BLOCK.subn(lambda m: m.group(1) + text + m.group(2), src)
    if n:
        files.write_text(readme_path, new, "README")
    return bool(n)


def results_block(guidance, t1: dict | None, summary: dict | None) -> str:
    """The README's Results block: Table I and the held-out study."""
    md = [f"Guidance: tau = {guidance.threshold}, p = {guidance.prob}, K = {guidance.num_samples} "
          f"(chosen on the validation split)."]
    if t1:
        runs = next(iter(t1.values()))["runs"]
        md += ["", f"**Table I** (four fixed scenarios, mean of {runs} runs; neural time includes "
                   f"inference):", "", table1(t1)]
    if summary:
        s, ood, hard = summary, summary["ood_heading"], summary["hard_subset"]
        md += ["", f"**Held-out scenarios** ({s['n']}, from a seed stream no dataset uses; {ood['n']} "
                   f"with random start headings). Ratios are per-scenario medians against conventional "
                   f"Hybrid A* (for `neural_weak`: against `hybrid_weak`); `oracle` and `constant` carry "
                   f"no inference (they bound what a map can do):", "", heldout(s), "",
               f"Median recall of the conventional path's poses by the map above tau: "
               f"{_f(s['median_recall_of_hybrid_path'], '.3f')}. Random-heading subset: median open-list "
               f"ratio {_f(ood['paired']['median_open_list_ratio'], '.3f')}, time ratio "
               f"{_f(ood['paired']['median_time_ratio'], '.3f')}. Hard subset ({hard['n']} scenarios where "
               f"{hard['definition']}): median open-list ratio "
               f"{_f(hard['paired']['median_open_list_ratio'], '.3f')}, time ratio "
               f"{_f(hard['paired']['median_time_ratio'], '.3f')}."]
    return "\n".join(md) + "\n"
