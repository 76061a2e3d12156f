"""LNS refinement speed: rounds per second with and without the round bound (`lns_round`'s ``bounded``).

Both refiners start from LaCAM's first solution of each instance and run the same rounds from the same random
stream (so they keep the same paths; the bound only ends doomed re-plans sooner). Run from the repository root:

    .venv/bin/python benchmarks/lns_speed.py --set 02-mazes --agents 64 --limit 8 --rounds 300
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from railgun_env import load_pogema_instances  # noqa: E402
from railgun_policy.planners.pibt import neighbor_table  # noqa: E402
from railgun_policy.planners.lacam import LaCAM  # noqa: E402
from railgun_policy.planners.lns import LNSRefiner  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pogema", default=str(ROOT.parent / "shared" / "pogema"), help="POGEMA data folder")
    ap.add_argument("--set", default="02-mazes")
    ap.add_argument("--agents", type=int, default=64)
    ap.add_argument("--limit", type=int, default=8, help="instances")
    ap.add_argument("--rounds", type=int, default=300)
    args = ap.parse_args(argv)
    path = Path(args.pogema) / "mapf" / f"{args.set}.jsonl"
    if not path.exists():
        print(f"{path} not found: pass --pogema DIR", file=sys.stderr)
        return 2
    insts = [i for i in load_pogema_instances(path) if i.num_agents == args.agents][: args.limit]
    print(f"## LNS rounds/s, {args.set}, {args.agents} agents, {len(insts)} instances, {args.rounds} rounds each\n")
    print("| instance | rounds/s bounded | rounds/s unbounded | speed-up | kept | same paths |\n|---|---:|---:|---:|---:|---|")
    totals = {True: 0.0, False: 0.0}
    for inst in insts:
        sol = LaCAM(anytime=False).plan(inst, time_limit=10.0, seed=0)
        if sol.paths is None:
            continue
        w = inst.grid.width
        dist = np.ascontiguousarray(inst.distances.fields(inst.goals).reshape(inst.num_agents, -1))
        goal_cell = (inst.goals[:, 0] * w + inst.goals[:, 1]).astype(np.int32)
        nbr = neighbor_table(inst.grid.obstacles)
        cells = sol.paths[..., 0] * w + sol.paths[..., 1]
        secs, refs = {}, {}
        for bounded in (True, False):
            ref = LNSRefiner(cells, dist, goal_cell, nbr, w, np.random.default_rng(0),
                             deadline_step=inst.max_episode_steps, bounded=bounded)
            ref.step(2)  # compile / warm up
            t0 = time.perf_counter()
            ref.step(args.rounds)
            secs[bounded] = time.perf_counter() - t0
            totals[bounded] += secs[bounded]
            refs[bounded] = ref
        same = np.array_equal(refs[True].paths(), refs[False].paths())
        print(f"| {inst.map_name}-{inst.seed} | {args.rounds / secs[True]:.0f} | {args.rounds / secs[False]:.0f} | "
              f"{secs[False] / secs[True]:.2f}x | {refs[True].accepted} | {same} |")
    n = len(insts) * args.rounds
    print(f"\nall: {n / totals[True]:.0f} rounds/s bounded, {n / totals[False]:.0f} unbounded "
          f"({totals[False] / totals[True]:.2f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
