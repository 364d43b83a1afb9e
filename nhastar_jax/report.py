"""Markdown for people: tables of results and the README's generated Results block."""
from __future__ import annotations

import math
import re

from nhastar_jax import files

def results_marker(level: str) -> re.Pattern:
    """The README's generated block of one level's results."""
    return re.compile(rf"(<!-- results:{re.escape(level)}:start -->\n).*?(<!-- results:{re.escape(level)}:end -->)", re.S)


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


#: Table I of the paper: time and open-list node reductions against Hybrid A*, per scenario.
PAPER_TABLE1 = {1: (24.75, 50.91), 2: (30.33, 53.30), 3: (50.0, 79.36), 4: (10.86, 35.35)}


def table1(t1s: dict) -> str:
    """Table I for one or more models ({name: table1 result}) beside the paper's reductions."""
    first = next(iter(t1s.values()))
    cols = [f"Scen. {n}" for n in first]
    runs = first[next(iter(first))]["runs"]
    rows = [{"": f"Hybrid A* time (mean of {runs}) [ms] / open-list nodes",
             **{f"Scen. {n}": f"{_f(v['hybrid_time_s'], '.1f', 1e3)} / {v['hybrid_open_list']:.0f}"
                for n, v in first.items()}}]
    for name, t1 in t1s.items():
        rows += [
            {"": f"{name}: time [ms] (of which inference) / open-list nodes",
             **{f"Scen. {n}": f"{_f(v['neural_time_s'], '.1f', 1e3)} ({_f(v['neural_inference_s'], '.1f', 1e3)}) "
                              f"/ {v['neural_open_list']:.0f}" for n, v in t1.items()}},
            {"": f"{name}: time / node reduction",
             **{f"Scen. {n}": f"{_f(v['time_reduction_pct'], '.1f', suffix='%')} / "
                              f"{_f(v['node_reduction_pct'], '.1f', suffix='%')}" for n, v in t1.items()}}]
    rows.append({"": "paper (its own Hybrid A*): time / node reduction",
                 **{f"Scen. {n}": f"{PAPER_TABLE1[n][0]:.1f}% / {PAPER_TABLE1[n][1]:.1f}%" for n in first}})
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
                     "mean cost ratio": _f(pr.get("mean_cost_ratio", math.nan), ".3f"),
                     "fallback": _f(st["fallback_rate"], ".1f", 100, "%")})
    return table(rows, list(rows[0]))


def _matched(m: dict) -> str:
    """The cost-matched baseline of a `cost_matched` entry, by name."""
    return "the conventional planner as configured" if m["weight"] is None else f"weight {m['weight']:g}"


def matched_headline(name: str, s: dict) -> str:
    """The held-out study's main figure, first: the guided planner against the fastest
    conventional weight whose mean path cost is no higher, beside the planner as configured."""
    m = s["cost_matched"]["neural"]
    return (f"**`{name}` against the cost-matched conventional planner** ({_matched(m)}, mean cost ratio "
            f"{_f(m['baseline_mean_cost_ratio'], '.3f')} against the guided planner's "
            f"{_f(m['mean_cost_ratio'], '.3f')}): the guided planner takes "
            f"**{_f(m['vs_baseline']['median_time_ratio'], '.3f')}** of its time (paired median, inference "
            f"included); against the planner as configured, "
            f"{_f(s['paired_vs_hybrid']['neural']['median_time_ratio'], '.3f')}.")


def weighted_lines(s: dict) -> str:
    """The held-out study against the conventional planner at higher heuristic weights: what
    each weight buys and costs, and the neural planner (and the oracle map) against the
    cost-matched one."""
    parts = [f"weight {b['weight']:g}: time ratio {_f(b['vs_hybrid']['median_time_ratio'], '.3f')}, "
             f"mean cost ratio {_f(b['vs_hybrid']['mean_cost_ratio'], '.3f')}"
             for b in s["weighted_baselines"].values()]

    def who(m):
        return _matched(m) + f" (mean cost ratio {_f(m['baseline_mean_cost_ratio'], '.3f')})"
    m = s["cost_matched"]["neural"]
    nv = m["vs_baseline"]
    text = (f"**Against a greedier conventional planner.** Weighted A* trades path cost for speed "
            f"as pruning and the heuristic boosts do, so the conventional planner also ran at higher "
            f"heuristic weights on the same lots ({'; '.join(parts)}). The neural planner's mean "
            f"cost ratio is {_f(m['mean_cost_ratio'], '.3f')}; the fastest conventional planner "
            f"whose paths are no dearer on average is {who(m)}. Against it the neural planner's "
            f"median time ratio is **{_f(nv['median_time_ratio'], '.3f')}**, open-list ratio "
            f"{_f(nv['median_open_list_ratio'], '.3f')}, cost ratio {_f(nv['median_cost_ratio'], '.3f')} "
            f"(mean {_f(nv['mean_cost_ratio'], '.3f')}).")
    o = s["cost_matched"].get("oracle")
    if o:
        text += (f" The oracle map (no inference; mean cost ratio {_f(o['mean_cost_ratio'], '.3f')}) "
                 f"against {who(o)}: time ratio {_f(o['vs_baseline']['median_time_ratio'], '.3f')}, "
                 f"open-list ratio {_f(o['vs_baseline']['median_open_list_ratio'], '.3f')}.")
    return text


def replace_results_block(readme_path: str, text: str, level: str = "paper") -> bool:
    """Replace the README's generated Results block of `level` (atomically); False if it has none."""
    with open(readme_path) as f:
        src = f.read()
    new, n = results_marker(level).subn(lambda m: m.group(1) + text + m.group(2), src)
    if n:
        files.write_text(readme_path, new, "README")
    return bool(n)


def level_results(level: str, models: dict, t1s: dict | None = None) -> str:
    """One level's generated Results block: per model, the planners on the held-out lots led by
    the guided planner against its cost-matched conventional planner, then Table I (paper lot)."""
    md = []
    for name, m in models.items():
        s = m.get("summary")
        if not s:
            continue
        g = m["guidance"]
        cm = s.get("cost_matched", {})
        base = cm.get("neural", {}).get("baseline")
        rows = []
        for k in ["hybrid", base, "neural", "oracle", "constant"]:
            if k is None or k not in s["planners"] or (k == base and k == "hybrid" and rows):
                continue
            st, pr = s["planners"][k], s["paired_vs_hybrid"].get(k, {})
            vs = cm.get(k, {}).get("vs_baseline", {})
            rows.append({"planner": {"hybrid": "conventional, weight 1.5", base: f"conventional, weight {k[8:]} (cost-matched)",
                                     "neural": f"guided (`{name}`)", "oracle": "oracle map (no inference)",
                                     "constant": "all-zero map"}[k],
                         "success": _f(st["success_rate"], ".1f", 100, "%"),
                         "median ms": _f(st["median_time_s"], ".1f", 1e3), "p90 ms": _f(st["p90_time_s"], ".1f", 1e3),
                         "open list": _f(st["median_open_list"], ".0f"),
                         "mean cost ratio": _f(pr.get("mean_cost_ratio", 1.0 if k == "hybrid" else math.nan), ".3f"),
                         "time vs weight 1.5": _f(pr.get("median_time_ratio", 1.0 if k == "hybrid" else math.nan), ".3f"),
                         "time vs its cost-matched": _f(vs.get("median_time_ratio", math.nan), ".3f", suffix="")
                         if vs else "",
                         "fallback": _f(st["fallback_rate"], ".1f", 100, "%")})
        tau = f"τ per map (area {g.area:g})" if g.area else f"τ {g.threshold:g}"
        md += [f"**`{level}`, model `{name}`**: {s['n']} held-out lots; {tau}, p {g.prob:g}, K {g.num_samples}, "
               f"z temperature {g.temperature:g}, boosts {g.heuristic_boost:g} / {g.ridge_boost:g}"
               + (", keep_best" if g.keep_best else "") + (", resumed fallback" if g.resume_fallback else "")
               + (", escape before the fallback" if g.escape_first else "") + ".", "",
               table(rows, list(rows[0])), ""]
    if t1s:
        runs = next(iter(next(iter(t1s.values())).values()))["runs"]
        md += [f"**Table I** (the four fixed scenarios, mean of {runs} runs; neural time includes inference; "
               f"reductions are 1 - neural / Hybrid A*):", "", table1(t1s), ""]
    return "\n".join(md)


def level_block(st: dict) -> str:
    """One level's conventional-planner study as a markdown line and table."""
    g = st["aggregate"]
    row = {"level": st["level"], "scenarios": g["n"], "success": _f(g["success_rate"], ".1f", 100, "%"),
           "all paths valid": "yes" if g["all_valid"] else "NO",
           "median expanded": _f(g["median_expanded"], ".0f"), "median ms": _f(g["median_time_s"], ".1f", 1e3),
           "p90 ms": _f(g["p90_time_s"], ".1f", 1e3),
           "slowest failure s": _f(st["max_failure_time_s"], ".2f")}
    fails = ", ".join(f"{k} ({v})" for k, v in sorted(st["failure_reasons"].items(), key=lambda kv: -kv[1]))
    kinds = ", ".join(f"{k} {v['solved']}/{v['n']}" for k, v in st["kinds"].items())
    return table([row], list(row)) + f"\n\nSolved by slot kind: {kinds}. Failures: {fails or 'none'}.\n"


def quality_table(quality: dict, chosen_tau: float) -> str:
    rows = [{"tau": t, "recall of the conventional path": q["recall"], "free space above tau": q["free_above"],
             "": "chosen" if abs(t - chosen_tau) < 1e-12 else ""} for t, q in sorted(quality.items())]
    return table(rows, ["tau", "recall of the conventional path", "free space above tau", ""])


def results_block(models: dict, t1s: dict | None) -> str:
    """The README's Results block: Table I of every model, then each model's held-out study
    and map quality. `models`: {name: {"guidance", "summary", "quality", "bounded", "about"}}."""
    md = []
    for name, m in models.items():
        g = m["guidance"]
        tau = f"tau per map (the value above which {g.area:g} of its pixels lie)" if g.area else f"tau = {g.threshold}"
        md.append(f"* `{name}`: {m['about']}; {tau}, p = {g.prob}, K = {g.num_samples}, "
                  f"z temperature {g.temperature}"
                  + (f", heuristic boost {g.heuristic_boost:g}" if g.heuristic_boost else "")
                  + (f", ridge boost {g.ridge_boost:g}" if g.ridge_boost else "")
                  + " (chosen on the validation split)"
                  + ("; an exhausted guided search resumes unguided in its own tree" if g.resume_fallback else "")
                  + ("; an exhausted guided search leaves an end without room before it falls back"
                     if g.escape_first else "")
                  + ".")
    if t1s:
        runs = next(iter(next(iter(t1s.values())).values()))["runs"]
        md += ["", f"**Table I** (four fixed scenarios, mean of {runs} runs; neural time includes "
                   f"inference; reductions are 1 - neural / Hybrid A*):", "", table1(t1s)]
    for name, m in models.items():
        s = m.get("summary")
        if s:
            ood, hard = s["ood_heading"], s["hard_subset"]
            if s.get("weighted_baselines"):
                md += ["", matched_headline(name, s)]
            md += ["", f"**Held-out scenarios, `{name}`** ({s['n']}, from a seed stream no dataset uses; "
                       f"{ood['n']} with random start headings). Ratios are per-scenario medians against "
                       f"conventional Hybrid A* (for `neural_weak`: against `hybrid_weak`). The `oracle` "
                       f"(the expert paths themselves as the map) and `constant` (an all-zero map) rows "
                       f"carry no inference: they bound what a map can do, they are not planners:", "",
                   heldout(s), "",
                   f"Median recall of the conventional path's poses by the map above tau: "
                   f"{_f(s['median_recall_of_hybrid_path'], '.3f')}. Random-heading subset: median "
                   f"open-list ratio {_f(ood['paired']['median_open_list_ratio'], '.3f')}, time ratio "
                   f"{_f(ood['paired']['median_time_ratio'], '.3f')}. Hard subset ({hard['n']} scenarios "
                   f"where {hard['definition']}): median open-list ratio "
                   f"{_f(hard['paired']['median_open_list_ratio'], '.3f')}, time ratio "
                   f"{_f(hard['paired']['median_time_ratio'], '.3f')}."]
            if s.get("weighted_baselines"):
                md += ["", weighted_lines(s)]
            u = s.get("neural_vs_unshortcut_hybrid")
            if u:
                md += ["", f"Both planners ran the shortcut pass (search.shortcut_m); it took the "
                           f"conventional plans a median {_f(u['median_hybrid_shortcut_ms'], '.1f')} ms and "
                           f"saved {_f(u['median_hybrid_cost_saved'], '.1f', 100, '%')} of their cost. "
                           f"Against the conventional planner without it (the same search: its time "
                           f"less the pass's, its cost before it), the neural planner's time ratio is "
                           f"{_f(u['median_time_ratio'], '.3f')} and its cost ratio "
                           f"{_f(u['median_cost_ratio'], '.3f')}."]
        q = m.get("quality")
        if q:
            b = m["bounded"]
            md += ["", f"**Map quality, `{name}`** ({m['quality_n']} test-split scenarios of the dataset): "
                       f"at the highest-recall tau whose area is at most 15 % of free space (tau = "
                       f"{_f(b['tau'], 'g')}) the map covers {_f(b['recall'], '.3f')} of the conventional "
                       f"path's poses over {_f(b['free_above'], '.1f', 100, '%')} of free space.", "",
                   quality_table(q, math.nan if m["guidance"].area else m["guidance"].threshold)]
    return "\n".join(md) + "\n"
