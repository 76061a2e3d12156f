"""Reports of evaluation folders: ``summary.md``, ``scores.json`` and PNG plots, from ``results.jsonl`` and the
published peers.

- ``summary.md``: per mode, the six scores of every algorithm with the number of instances each rests on (a
  warning under `FEW_INSTANCES`); per set and agent count: runs, CSR, ISR, SoC, makespan (MAPF) or throughput
  (lifelong), runtime per step and collisions per agent-step; SoC relative to LaCAM's on jointly solved
  instances; the warehouse table of the RAILGUN paper (CSR, SoC, makespan for 32..192 agents) for our algorithms
  beside the published ones and the paper's reported RAILGUN row.
- ``scores.json``: `scores.compute_scores` per mode (with ``"spread"`` and ``"seeds"`` where seeds were run).
- ``radar_<mode>.png`` (the scored axes, x100, as POGEMA draws them; a bar chart when fewer than 3 are scored),
  ``<mode>_csr.png`` / ``<mode>_soc.png`` / ``mapf_soc_vs_lacam.png`` (MAPF) and ``lmapf_throughput.png``: the
  metric against the number of agents, one panel per set.

Comparisons are on the same instances: published records are restricted to the instances of our own results of
the same set and mode, and sets we did not run are left out (a published score over instances we never ran
would stand beside nothing of ours). A published algorithm whose name matches one of ours up to case (our
``lacam``, the published ``LaCAM``) is shown as ``NAME (published)``. Colours are fixed per algorithm name
(`algorithm_color`), so the same algorithm looks the same in every report.

Several folders can share one report (``railgun report --results A B``): one per seed, or one per checkpoint
(``--name base ft`` labels their learned-policy runs ``railgun-shield [base]`` and ``railgun-shield [ft]``). Runs of one algorithm with several ``algo_seed`` values are seeds:
cells and scores show the mean and ``±`` half the range of the per-seed values.
"""

from __future__ import annotations

import argparse
import json
import sys
import zlib
from pathlib import Path
from typing import Iterable

import numpy as np

from railgun_env.files import atomic_write_text

from .published import annotate_steps, load_published
from .results import RESULTS_FILE, instance_key, read_results
from .scores import SCORES, compute_scores

WAREHOUSE_AGENTS = (32, 64, 96, 128, 160, 192)
PAPER_RAILGUN_WAREHOUSE = {
    "CSR": (1.00, 0.97, 0.73, 0.13, 0.01, 0.0),
    "SoC": (1220, 2920, 5390, 9050, 13170, 17390),
    "makespan": (63.9, 82.5, 105.7, 126.4, 127.9, None),
}
"""RAILGUN as reported in its paper (Tang et al., IROS 2025, arXiv 2503.02992) on POGEMA's warehouse (SoC given
there in thousands, to two decimals)."""

FEW_INSTANCES = 30
"""A score resting on fewer joined instances than this gets a warning in the summary."""

OWN_COLORS = {
    "railgun-shield": "#d62728", "railgun": "#ff7f0e", "pibt": "#1f77b4", "pibt-aside": "#17becf", "pibt-priced": "#0b6e79",
    "lacam": "#2ca02c", "greedy": "#7f7f7f", "ppo-decentralized": "#bcbd22",
}
PUBLISHED_COLORS = {
    "LaCAM": "#98df8a", "SCRIMP": "#9467bd", "DCC": "#8c564b", "MAMBA": "#e377c2", "QMIX": "#c5b0d5",
    "QPLEX": "#c49c94", "VDN": "#f7b6d2", "IQL": "#dbdb8d", "DMM-MICPO-3M": "#ffbb78", "Follower": "#aec7e8",
    "RHCR": "#9edae5", "MATS-LP": "#393b79", "ASwitcher": "#c7c7c7", "LSwitcher": "#a55194",
}
"""Fixed colours of the algorithms this package runs and of the published POGEMA baselines."""
_EXTRA_COLORS = ("#637939", "#8c6d31", "#843c39", "#7b4173", "#3182bd", "#e6550d", "#31a354", "#756bb1",
                 "#636363", "#e7ba52", "#ad494a", "#6baed6")
PUBLISHED_SUFFIX = " (published)"


def algorithm_color(name: str) -> str:
    """The colour of an algorithm in every plot: fixed for known names (a published name that was renamed
    ``NAME (published)`` keeps its colour), else picked by a CRC-32 of the name (stable across runs and machines)."""
    if name in OWN_COLORS:
        return OWN_COLORS[name]
    base = name[: -len(PUBLISHED_SUFFIX)] if name.endswith(PUBLISHED_SUFFIX) else name
    if base in PUBLISHED_COLORS:
        return PUBLISHED_COLORS[base]
    return _EXTRA_COLORS[zlib.crc32(name.encode()) % len(_EXTRA_COLORS)]


class ReportError(ValueError):
    """An evaluation folder without results."""


def _mean(vals: list[float]) -> float | None:
    return float(np.mean(vals)) if vals else None


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, float) and abs(v) >= 100:
        return f"{v:.0f}"
    return f"{v:.{digits}g}" if isinstance(v, float) else str(v)


def combine(own: list[dict], published: list[dict]) -> list[dict]:
    """Own records plus the published ones restricted to the instances of our runs of the same set and mode
    (published rows of sets we did not run are left out); a published name that matches one of ours up to case
    gets `` (published)``."""
    own_names = {r["algorithm"].lower() for r in own}
    keys: dict[tuple, set] = {}
    for r in own:
        keys.setdefault((r["mode"], r.get("set", "")), set()).add(instance_key(r))
    out = list(own)
    pub = []
    for r in published:
        ks = keys.get((r["mode"], r.get("set", "")))
        if ks is None or instance_key(r) not in ks:
            continue
        r = dict(r)
        if r["algorithm"].lower() in own_names:
            r["algorithm"] = f"{r['algorithm']}{PUBLISHED_SUFFIX}"
        pub.append(r)
    annotate_steps(pub, own)
    return out + pub


def _steps(r: dict) -> float:
    if "makespan" in r:  # MAPF rules: the episode ends at the step the last agent arrives, or at the limit
        return max(float(r["makespan"]), 1.0)
    return float(r.get("max_episode_steps") or 256)


def _by_seed(recs: list[dict]) -> dict:
    """Records grouped by their algorithm seed (``algo_seed``; published records have none: one group)."""
    out: dict = {}
    for r in recs:
        out.setdefault(r.get("algo_seed"), []).append(r)
    return out


def cell_stats(recs: list[dict]) -> dict:
    """Means of one (set, agent count, algorithm) cell: runs, CSR, ISR, SoC, makespan, avg_throughput,
    runtime per step (ms), collisions per agent-step, ``rescued`` (the share of runs in which the shield's
    rescue plans moved the team; None where the records lack the field); with runs of several seeds also
    ``seeds`` and ``spread`` (half the range of the per-seed means of each metric)."""
    def col(rs, k):
        return _mean([float(r[k]) for r in rs if k in r])
    coll = [(r["a_collisions"] + r["o_collisions"]) / (_steps(r) * r["num_agents"]) for r in recs
            if "a_collisions" in r and "o_collisions" in r]
    rps = [1000.0 * float(r["runtime"]) / _steps(r) for r in recs if "runtime" in r]
    metrics = ("CSR", "ISR", "SoC", "makespan", "avg_throughput")
    out = {"runs": len(recs), **{k: col(recs, k) for k in metrics}, "ms_per_step": _mean(rps),
           "collisions": _mean(coll), "rescued": _mean([float(r["rescue_steps"] > 0) for r in recs
                                                        if "rescue_steps" in r]),
           "seeds": 1, "spread": {}}
    groups = _by_seed(recs)
    if len(groups) > 1:
        out["seeds"] = len(groups)
        for k in metrics:
            per_seed = [m for m in (col(g, k) for g in groups.values()) if m is not None]
            if len(per_seed) > 1:
                out["spread"][k] = (max(per_seed) - min(per_seed)) / 2
    return out


def _fmt_stat(st: dict, key: str, digits: int = 3) -> str:
    text = _fmt(st[key], digits)
    if key in st["spread"]:
        text += f" ±{_fmt(st['spread'][key], 2)}"
    return text


def _group(records: Iterable[dict]) -> dict:
    g: dict = {}
    for r in records:
        g.setdefault(r["mode"], {}).setdefault(r.get("set", ""), {}).setdefault(int(r["num_agents"]), {}) \
            .setdefault(r["algorithm"], []).append(r)
    return g


def _order(algos: Iterable[str], own: set[str]) -> list[str]:
    algos = list(dict.fromkeys(algos))
    return [a for a in algos if a in own] + sorted(a for a in algos if a not in own)


def lacam_reference(names: Iterable[str]) -> str | None:
    """The LaCAM that SoC is compared with: the published one when present, else ours."""
    names = set(names)
    for cand in ("LaCAM", f"LaCAM{PUBLISHED_SUFFIX}", "lacam"):
        if cand in names:
            return cand
    return None


def soc_vs_reference(cells: dict, reference: str) -> dict:
    """Per agent count and algorithm: ``(mean of SoC / the reference's SoC, instances)`` over the instances
    both solved (CSR 1), as learned solvers are compared with LaCAM; seeds pooled."""
    out: dict = {}
    for n, algos in cells.items():
        ref = {instance_key(r): float(r["SoC"]) for r in algos.get(reference, []) if r.get("CSR") == 1 and r.get("SoC")}
        for a, recs in algos.items():
            if a == reference:
                continue
            ratios = [float(r["SoC"]) / ref[instance_key(r)] for r in recs
                      if r.get("CSR") == 1 and instance_key(r) in ref]
            if ratios:
                out.setdefault(n, {})[a] = (float(np.mean(ratios)), len(ratios))
    return out


def seeded_scores(records: list[dict], mode: str, own: set[str]) -> dict:
    """`compute_scores` of one mode; where own algorithms were run with several seeds, computed once per seed
    round (round i: each own algorithm's i-th seed, or its last one if it has fewer, with every published
    record) and reported as the mean over rounds, with ``"spread"`` (half the range over the rounds, for the
    algorithms run with several seeds) and ``"seeds"`` (their seed counts)."""
    recs = [r for r in records if r.get("mode") == mode]
    seeds = {a: sorted({r.get("algo_seed") for r in recs if r["algorithm"] == a}, key=str) for a in own}
    seeds = {a: v for a, v in seeds.items() if v}
    rounds = max((len(v) for v in seeds.values()), default=1)
    if rounds <= 1:
        return compute_scores(recs, mode)
    results = []
    for i in range(rounds):
        pick = {a: v[min(i, len(v) - 1)] for a, v in seeds.items()}
        results.append(compute_scores([r for r in recs if r["algorithm"] not in pick
                                       or r.get("algo_seed") == pick[r["algorithm"]]], mode))
    out = results[0]
    out["seeds"] = {a: len(v) for a, v in seeds.items() if len(v) > 1}
    out["spread"] = {}
    for a in out["scores"]:
        for s in SCORES:
            vals = [r["scores"][a][s] for r in results if r["scores"][a][s] is not None]
            out["scores"][a][s] = float(np.mean(vals)) if vals else None
            if a in out["seeds"] and len(vals) > 1:
                out["spread"].setdefault(a, {})[s] = (max(vals) - min(vals)) / 2
    return out


def summary_markdown(records: list[dict], scores: dict[str, dict], own: set[str], notes: Iterable[str] = ()) -> str:
    """The ``summary.md`` text."""
    lines = ["# Evaluation summary", ""]
    lines.append("Own algorithms: " + ", ".join(sorted(own)) + " (`lacam` is this package's LaCAM*). Published peers "
                 "are shown on the same instances (their runtimes were measured on other hardware); sets without "
                 "own runs are left out. Metric definitions: POGEMA's (docs/evaluation.md). `±`: half the range of "
                 "the per-seed values, where an algorithm was run with several seeds.")
    for n in notes:
        lines.append(f"- note: {n}")
    lines.append("")
    grouped = _group(records)
    for mode in sorted(grouped, key=lambda m: (m != "mapf", m)):
        lines += [f"## {mode.upper()}", "", "### Scores (POGEMA, x100)", ""]
        sc = scores.get(mode, {})
        algos = _order(sc.get("scores", {}).keys(), own)
        scored = [s for s in SCORES if any(sc["scores"][a][s] is not None for a in algos)]
        spread = sc.get("spread", {})
        if scored:
            lines.append("| algorithm | " + " | ".join(scored) + " |")
            lines.append("|---|" + "---:|" * len(scored))
            for a in algos:
                vals = sc["scores"][a]
                cells = []
                for s in scored:
                    text = "–" if vals[s] is None else f"{100 * vals[s]:.1f}"
                    if s in spread.get(a, {}):
                        text += f" ±{100 * spread[a][s]:.1f}"
                    cells.append(text)
                seeds = sc.get("seeds", {}).get(a)
                lines.append(f"| {a}{f' ({seeds} seeds)' if seeds else ''} | " + " | ".join(cells) + " |")
            counts = sc.get("instances", {})
            lines.append("| *instances* | " + " | ".join(str(counts.get(s, 0)) for s in scored) + " |")
            lines.append("")
            few = [f"{s} ({counts.get(s, 0)})" for s in scored if counts.get(s, 0) < FEW_INSTANCES]
            if few:
                lines.append(f"- warning: few instances (under {FEW_INSTANCES}) behind {', '.join(few)}: "
                             "read these scores as a spot check, not a ranking.")
        unscored = [s for s in SCORES if s not in scored]
        if unscored:
            lines.append(f"- not scored (no own runs on their sets): {', '.join(unscored)}.")
        for n in sc.get("notes", []):
            lines.append(f"- {n}")
        lines.append("")
        if "03-warehouse" in grouped[mode] and mode == "mapf":
            lines += warehouse_table(grouped[mode]["03-warehouse"], own)
        if mode == "mapf":
            lines += soc_vs_lacam_tables(grouped[mode], own)
        for set_name in sorted(grouped[mode]):
            cells = grouped[mode][set_name]
            lines += [f"### {set_name}", ""]
            if mode == "mapf" or any("CSR" in r for c in cells.values() for v in c.values() for r in v):
                head = ["agents", "algorithm", "runs", "CSR", "ISR", "SoC", "makespan", "ms/step", "coll./agent-step"]
                keys = ["runs", "CSR", "ISR", "SoC", "makespan", "ms_per_step", "collisions"]
            else:
                head = ["agents", "algorithm", "runs", "throughput", "ms/step", "coll./agent-step"]
                keys = ["runs", "avg_throughput", "ms_per_step", "collisions"]
            if any("rescue_steps" in r for c in cells.values() for v in c.values() for r in v):
                # how much a planner, not the policy, moved: the share of runs a rescue plan took over
                head.append("rescued runs")
                keys.append("rescued")
            lines.append("| " + " | ".join(head) + " |")
            lines.append("|---:|---|" + "---:|" * (len(head) - 2))
            for n in sorted(cells):
                for a in _order(cells[n].keys(), own):
                    st = cell_stats(cells[n][a])
                    row = [f"{st['runs']} ({st['seeds']} seeds)" if st["seeds"] > 1 else str(st["runs"])]
                    row += [_fmt_stat(st, k) for k in keys[1:]]
                    lines.append(f"| {n} | {a} | " + " | ".join(row) + " |")
            lines.append("")
    return "\n".join(lines) + "\n"


def soc_vs_lacam_tables(sets: dict, own: set[str]) -> list[str]:
    """Per set: SoC relative to LaCAM's on the instances both solved, per agent count (instances in brackets)."""
    lines: list[str] = []
    for set_name in sorted(sets):
        cells = sets[set_name]
        ref = lacam_reference(a for c in cells.values() for a in c)
        if ref is None:
            continue
        rel = soc_vs_reference(cells, ref)
        algos = _order((a for n in rel for a in rel[n]), own)
        if not algos:
            continue
        agents = sorted(rel)
        if not lines:
            lines += ["### SoC relative to LaCAM (instances both solved)", ""]
        lines += [f"{set_name}, against {ref}: mean SoC / LaCAM's SoC (instances)", "",
                  "| algorithm | " + " | ".join(str(n) for n in agents) + " |", "|---|" + "---:|" * len(agents)]
        for a in algos:
            lines.append(f"| {a} | " + " | ".join(f"{rel[n][a][0]:.3f} ({rel[n][a][1]})" if a in rel[n] else "–"
                                                   for n in agents) + " |")
        lines.append("")
    return lines


def warehouse_table(cells: dict, own: set[str]) -> list[str]:
    """The RAILGUN paper's warehouse table: CSR / SoC / makespan (means over the instances) per agent count."""
    agents = [n for n in WAREHOUSE_AGENTS if n in cells] or sorted(cells)
    lines = ["### Warehouse (the RAILGUN paper's table): CSR / SoC / makespan", "",
             "| algorithm | " + " | ".join(str(n) for n in agents) + " |", "|---|" + "---:|" * len(agents)]
    algos = _order((a for n in agents for a in cells.get(n, {})), own)
    for a in algos:
        row = []
        for n in agents:
            recs = cells.get(n, {}).get(a)
            if not recs:
                row.append("–")
                continue
            st = cell_stats(recs)
            row.append(f"{_fmt(st['CSR'], 2)} / {_fmt(st['SoC'])} / {_fmt(st['makespan'])}")
        lines.append(f"| {a} | " + " | ".join(row) + " |")
    paper = []
    for n in agents:
        if n in WAREHOUSE_AGENTS:
            i = WAREHOUSE_AGENTS.index(n)
            ms = PAPER_RAILGUN_WAREHOUSE["makespan"][i]
            paper.append(f"{PAPER_RAILGUN_WAREHOUSE['CSR'][i]:.2f} / {PAPER_RAILGUN_WAREHOUSE['SoC'][i]} / "
                         f"{'–' if ms is None else ms}")
        else:
            paper.append("–")
    lines.append("| RAILGUN (paper, reported; all 128 seeds) | " + " | ".join(paper) + " |")
    lines.append("")
    return lines


# ------------------------------------------------------------------------------------------ plots


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _style(name: str, own: set[str]) -> dict:
    """Line style of an algorithm: ours solid, thick and on top; published dashed and thinner."""
    if name in own:
        return {"color": algorithm_color(name), "lw": 2.4, "ls": "-", "marker": "o", "zorder": 4, "alpha": 1.0}
    return {"color": algorithm_color(name), "lw": 1.3, "ls": "--", "marker": "s", "zorder": 2, "alpha": 0.85, "ms": 4}


def radar_plot(scores: dict, path: str | Path, title: str = "", own: set[str] = frozenset()) -> None:
    """The scores (x100) of every algorithm with at least one: a radar over the scored axes (each labelled with
    its instance count) when there are 3 or more, else horizontal bars. Ours are drawn last (on top)."""
    plt = _pyplot()
    counts = scores.get("instances", {})
    axes_ = [s for s in SCORES if any(v[s] is not None for v in scores["scores"].values())]
    algos = [a for a in scores["scores"] if any(scores["scores"][a][s] is not None for s in axes_)]
    algos = sorted(algos, key=lambda a: (a in own, a))  # published first, ours on top
    labels = [f"{s}\n({counts.get(s, 0)} inst.)" for s in axes_]
    if len(axes_) >= 3:
        angles = np.linspace(0, 2 * np.pi, len(axes_), endpoint=False)
        fig, ax = plt.subplots(figsize=(8, 8), subplot_kw={"polar": True})
        for a in algos:
            # a score the algorithm has no results for is a gap in its line, not a zero
            vals = [np.nan if scores["scores"][a][s] is None else 100 * scores["scores"][a][s] for s in axes_]
            ax.plot(np.append(angles, angles[0]), vals + vals[:1], label=a, **_style(a, own))
        ax.set_xticks(angles)
        ax.set_xticklabels(labels)
        ax.tick_params(axis="x", pad=14)
        ax.set_rlabel_position(360 / len(axes_) / 2)  # radius labels between the first two axes
        ax.set_ylim(0, 100)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=4, fontsize=8)
    else:
        from matplotlib.patches import Patch

        fig, ax = plt.subplots(figsize=(8, 1.2 + 0.35 * len(algos) * max(1, len(axes_))))
        height = 0.8 / max(1, len(axes_))
        hatches = [None, "//"]
        for k, s in enumerate(axes_):
            ys = np.arange(len(algos)) + k * height
            vals = [0.0 if scores["scores"][a][s] is None else 100 * scores["scores"][a][s] for a in algos]
            ax.barh(ys, vals, height=height * 0.9, color=[algorithm_color(a) for a in algos], hatch=hatches[k],
                    edgecolor="black", linewidth=0.3)
        ax.set_yticks(np.arange(len(algos)) + 0.4 - height / 2)
        ax.set_yticklabels(algos)
        ax.set_xlim(0, 100)
        ax.set_xlabel("score x100")
        ax.legend([Patch(facecolor="white", edgecolor="black", hatch=hatches[k]) for k in range(len(axes_))],
                  [label.replace("\n", " ") for label in labels], fontsize=8, loc="lower right")
        ax.grid(axis="x", alpha=0.3)
    ax.set_title(title)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _series_plot(panels: list[tuple[str, dict]], path: str | Path, own: set[str], ylabel: str,
                 reference_line: float | None = None) -> None:
    """One panel per set: ``{agents: {algorithm: value}}`` drawn against the number of agents."""
    plt = _pyplot()
    cols = min(3, len(panels))
    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.8 * rows), squeeze=False)
    all_algos = sorted({a for _, series in panels for v in series.values() for a in v}, key=lambda a: (a in own, a))
    for ax, (s, series) in zip(axes.ravel(), panels):
        for a in all_algos:
            xs = [n for n in sorted(series) if a in series[n]]
            if xs:
                ax.plot(xs, [series[n][a] for n in xs], label=a, **_style(a, own))
        if reference_line is not None:
            ax.axhline(reference_line, color="black", lw=0.8, ls=":")
        ax.set_title(s)
        ax.set_xticks(sorted(series))
        ax.set_xlabel("agents")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(panels):]:
        ax.axis("off")
    handles, labels = [], []
    for ax in axes.ravel()[: len(panels)]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    order = _order(labels, own)
    fig.legend([handles[labels.index(a)] for a in order], order, loc="lower center", ncol=6, fontsize=8,
               bbox_to_anchor=(0.5, -0.02))
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def metric_plot(sets: dict, metric: str, path: str | Path, own: set[str], ylabel: str) -> bool:
    """``metric`` (cell mean) against the number of agents, one panel per set; False if nothing to draw."""
    panels = []
    for s, cells in sorted(sets.items()):
        series = {n: {a: float(np.mean([r[metric] for r in recs if metric in r]))
                      for a, recs in algos.items() if any(metric in r for r in recs)} for n, algos in cells.items()}
        series = {n: v for n, v in series.items() if v}
        if len(series) > 1:
            panels.append((s, series))
    if not panels:
        return False
    _series_plot(panels, path, own, ylabel)
    return True


def soc_vs_lacam_plot(sets: dict, path: str | Path, own: set[str]) -> bool:
    """SoC relative to LaCAM's (instances both solved) against the number of agents, one panel per set;
    False if no set has a LaCAM and a second algorithm."""
    panels = []
    for s, cells in sorted(sets.items()):
        ref = lacam_reference(a for c in cells.values() for a in c)
        if ref is None:
            continue
        rel = soc_vs_reference(cells, ref)
        if rel:
            panels.append((f"{s} (against {ref})", {n: {a: v[0] for a, v in algos.items()} for n, algos in rel.items()}))
    if not panels:
        return False
    _series_plot(panels, path, own, "SoC / LaCAM's SoC (both solved)", reference_line=1.0)
    return True


# ------------------------------------------------------------------------------------------ entry points


def read_folders(folders: Iterable[str | Path], names: Iterable[str | None] | None = None) -> list[dict]:
    """The results of one or more evaluation folders. ``names``: one label per folder (None: none) given to the
    runs of the learned policies there (records with a ``checkpoint``): ``railgun-shield`` becomes
    ``railgun-shield [LABEL]``, so two checkpoints share one report. Runs of one algorithm on one instance with
    the same seed in two folders are ambiguous: `ReportError` asking for labels."""
    folders = list(folders)
    names = [None] * len(folders) if names is None else list(names)
    if len(names) != len(folders):
        raise ReportError(f"{len(names)} name(s) for {len(folders)} results folder(s): give one per folder")
    records, seen = [], {}
    for folder, name in zip(folders, names):
        recs = read_results(Path(folder) / RESULTS_FILE)
        if not recs:
            raise ReportError(f"no results in {Path(folder) / RESULTS_FILE}")
        for r in recs:
            if name and "checkpoint" in r:
                r["algorithm"] = f"{r['algorithm']} [{name}]"
            key = (r["algorithm"], r.get("algo_seed"), r["mode"], instance_key(r))
            if seen.setdefault(key, folder) != folder:
                raise ReportError(f"{folder} and {seen[key]} both hold {r['algorithm']} (seed {r.get('algo_seed')}) "
                                  f"on {instance_key(r)}: label the folders' checkpoints apart with --name")
        records += recs
    return records


def write_report(out_dir: str | Path, published: str | Path | None = None, notes: Iterable[str] = (),
                 results_from: Iterable[str | Path] | None = None, names: Iterable[str | None] | None = None) -> dict:
    """Rebuild ``summary.md``, ``scores.json`` and the PNGs in ``out_dir`` from the ``results.jsonl`` of
    ``results_from`` (default: ``out_dir`` itself; ``names``: their labels, see `read_folders`) plus the
    published results under ``published`` for the modes present. Returns the scores per mode."""
    out_dir = Path(out_dir)
    own = read_folders([out_dir] if results_from is None else results_from, names)
    own_names = {r["algorithm"] for r in own}
    modes = sorted({r["mode"] for r in own}, key=lambda m: (m != "mapf", m))
    pub: list[dict] = []
    if published is not None:
        for mode in modes:
            pub += load_published(published, mode)
    records = combine(own, pub)
    scores = {mode: seeded_scores(records, mode, own_names) for mode in modes}
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "scores.json", json.dumps(scores, indent=2) + "\n")
    atomic_write_text(out_dir / "summary.md", summary_markdown(records, scores, own_names, notes))
    grouped = _group(records)
    for mode in modes:
        radar_plot(scores[mode], out_dir / f"radar_{mode}.png", f"POGEMA scores, {mode.upper()}", own_names)
        sets = grouped.get(mode, {})
        metric_plot(sets, "CSR", out_dir / f"{mode}_csr.png", own_names, "CSR")
        metric_plot(sets, "SoC", out_dir / f"{mode}_soc.png", own_names, "SoC")
        if mode == "mapf":
            soc_vs_lacam_plot(sets, out_dir / "mapf_soc_vs_lacam.png", own_names)
        if mode == "lmapf":
            metric_plot(sets, "avg_throughput", out_dir / "lmapf_throughput.png", own_names, "throughput")
    return scores


def add_report_arguments(ap: argparse.ArgumentParser) -> None:
    """Options of ``railgun report``."""
    ap.add_argument("--results", type=Path, nargs="+", required=True,
                    help="evaluation folder(s) holding results.jsonl: several share one report (one per seed, or one "
                         "per checkpoint with --name)")
    ap.add_argument("--name", nargs="+", default=None, metavar="LABEL",
                    help="one label per --results folder for its learned-policy runs (railgun-shield [LABEL]), so "
                         "runs of two checkpoints share one report")
    ap.add_argument("--out", type=Path, default=None, help="where to write the report (default: the first --results)")
    ap.add_argument("--published", type=Path, default=None,
                    help="published results folder (layout of ../shared/pogema/published; default: the one railgun "
                         "eval compared with, recorded in RESULTS/published.json)")
    ap.add_argument("--no-published", action="store_true", help="compare own algorithms only")


def report_main(args: argparse.Namespace) -> int:
    """Run ``railgun report``: rebuild summary.md, scores.json and plots of ``--results`` into ``--out``, with the
    published peers that ``railgun eval`` used for those folders (`published.remembered_published`) unless told
    otherwise."""
    from .published import PublishedFormatError, choose_published, remembered_published

    out = args.out if args.out is not None else args.results[0]
    try:
        if args.published is not None or args.no_published:
            published = choose_published("", args.published, args.no_published)
        else:
            choices = [remembered_published(folder) for folder in args.results]
            known = [c for c in choices if c[0]]
            published = known[0][1] if known else None
            if len(known) < len(choices):
                print(f"railgun report: warning: {', '.join(str(f) for f, c in zip(args.results, choices) if not c[0])} "
                      "does not record which published results its evaluation used (it predates published.json): "
                      + ("the report has no published peers" if not known else f"using {published}")
                      + "; pass --published PATH, or --no-published to silence this", file=sys.stderr)
            if len({c[1] for c in known}) > 1:
                print(f"railgun report: warning: the folders were compared with different published results; "
                      f"using {published}", file=sys.stderr)
            if published is not None and not published.is_dir():
                raise PublishedFormatError(f"the published results railgun eval used, {published}, are gone; "
                                           "pass --published PATH or --no-published")
        write_report(out, published, results_from=args.results, names=args.name)
    except (ReportError, PublishedFormatError) as exc:
        print(f"railgun report: {exc}", file=sys.stderr)
        return 2
    print(f"railgun report: wrote {out}/summary.md, scores.json and plots", file=sys.stderr)
    return 0
