"""Mean lifelong throughput per set and agent count: our runs (one or more ``railgun eval`` folders, each
column labelled ``LABEL=FOLDER`` or by algorithm) beside published algorithms on the same instances.

    python benchmarks/lifelong_table.py k1=/tmp/ll/k1 k4=/tmp/ll/k4 --published ../shared/pogema/published \
        --peers RHCR,Follower

Rows: (set, agents) with the number of instances joined over every column; the last row per set is the mean
over its agent counts. Only instances every column has are counted, so columns compare like with like.
A label given to several folders (``lns=/tmp/s0 lns=/tmp/s1 lns=/tmp/s2``, one algorithm seed each) pools them:
an instance's value is its mean over the folders' runs of it, and the ``runs`` column counts those runs.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from railgun_policy.evaluation.published import read_published_file
from railgun_policy.evaluation.results import RESULTS_FILE, read_results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+", help="LABEL=FOLDER (a column per algorithm in it, LABEL/algorithm) or FOLDER")
    ap.add_argument("--published", type=Path, help="published results root (holds lmapf/<set>/<Algo>.jsonl)")
    ap.add_argument("--peers", default="RHCR,Follower", help="published algorithms to show (default RHCR,Follower)")
    args = ap.parse_args()
    runs: dict[str, dict[tuple, list[float]]] = defaultdict(lambda: defaultdict(list))
    for spec in args.folders:
        label, _, folder = spec.rpartition("=")
        for r in read_results(Path(folder) / RESULTS_FILE):
            if r.get("mode") != "lmapf" or "avg_throughput" not in r:
                continue
            name = f"{label}/{r['algorithm']}" if label else r["algorithm"]
            runs[name][(r["set"], r["map_name"], r["num_agents"], r["seed"])].append(float(r["avg_throughput"]))
    # column -> (set, map, agents, instance seed) -> throughput (mean over the algorithm seeds pooled in it)
    columns: dict[str, dict[tuple, float]] = {c: {k: float(np.mean(v)) for k, v in col.items()} for c, col in runs.items()}
    runs_per_key: dict[tuple, int] = defaultdict(int)  # instance -> the most runs of it in one column
    for col in runs.values():
        for k, v in col.items():
            runs_per_key[k] = max(runs_per_key[k], len(v))
    sets = sorted({k[0] for col in columns.values() for k in col})
    if args.published is not None:
        for peer in args.peers.split(","):
            for s in sets:
                path = args.published / "lmapf" / s / f"{peer}.jsonl"
                if path.exists():
                    published = columns.setdefault(peer, {})
                    for r in read_published_file(path, s, "lmapf"):
                        published[(s, r["map_name"], r["num_agents"], r["seed"])] = float(r["avg_throughput"])
    names = list(columns)
    common = set.intersection(*(set(c) for c in columns.values()))
    print("| set | agents | n | runs | " + " | ".join(names) + " |")
    print("|---|---:|---:|---:|" + "---:|" * len(names))
    for s in sets:
        per_agents = defaultdict(list)
        for key in common:
            if key[0] == s:
                per_agents[key[2]].append(key)
        means = []
        for n in sorted(per_agents):
            keys = per_agents[n]
            row = [float(np.mean([columns[c][k] for k in keys])) for c in names]
            means.append(row)
            best = max(row)
            cells = [f"**{v:.3f}**" if v == best else f"{v:.3f}" for v in row]
            n_runs = sum(runs_per_key.get(k, 1) for k in keys)
            print(f"| {s} | {n} | {len(keys)} | {n_runs} | " + " | ".join(cells) + " |")
        if means:
            row = np.mean(means, axis=0)
            best = row.max()
            cells = [f"**{v:.3f}**" if v == best else f"{v:.3f}" for v in row]
            n_keys = [k for v in per_agents.values() for k in v]
            n_runs = sum(runs_per_key.get(k, 1) for k in n_keys)
            print(f"| {s} | mean | {len(n_keys)} | {n_runs} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
