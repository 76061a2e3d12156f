"""Time and memory of BFS distance fields: 1,000 agents with distinct goals on a 256x256 random map.

Prints the wall time of `distance_fields` (dense int32 fields, one numba call for all goals) and of the compact
`DistanceStore` (cold: one BFS per goal into 2-bit codes; then the per-step queries: exact distances of the agents
from a walk down the codes (first time) or from the remembered ones (agents moved one cell), and the (N, 5)
neighbour costs), serially and on numba's threads, with the bytes of the results and of the store, and the peak traced
allocation of each call.

    .venv/bin/python benchmarks/distance_speed.py [--agents 1000] [--size 256] [--density 0.3] [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import time
import tracemalloc
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from railgun_env.distance import DistanceStore, distance_fields
from railgun_env.generators import make_instance


def timed(fn, repeat: int) -> tuple[float, object, int]:
    """Best wall time over ``repeat`` runs, the last result, and the peak traced bytes of one run."""
    best = float("inf")
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return best, out, peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=1000)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--density", type=float, default=0.3)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    inst = make_instance("random", num_agents=args.agents, seed=args.seed, height=args.size, width=args.size,
                         density=args.density)
    obstacles, goals = inst.grid.obstacles, inst.goals
    free = int((~obstacles).sum())
    print(f"map {args.size}x{args.size} random density {args.density} ({free} free cells), "
          f"{args.agents} agents with distinct goals")
    distance_fields(obstacles, goals[:1])  # load / compile the numba kernel outside the timing

    t, fields, peak = timed(lambda: distance_fields(obstacles, goals), args.repeat)
    print(f"distance_fields:            {t * 1e3:9.1f} ms  ({t / args.agents * 1e6:.0f} us/agent)  "
          f"result {fields.nbytes:,} bytes  peak {peak:,} bytes")

    w = obstacles.shape[1]
    goal_cells = goals[:, 0] * w + goals[:, 1]
    cells = inst.starts[:, 0] * w + inst.starts[:, 1]
    dense_here = fields.reshape(args.agents, -1)[np.arange(args.agents), cells]

    def cold(threads: int | None):
        store = DistanceStore(obstacles, threads=threads)
        store.slots(goal_cells)
        return store

    for threads, label in ((1, "serial"), (None, f"{numba.get_num_threads()} threads")):
        c0 = time.process_time()
        t, store, peak = timed(lambda: cold(threads), args.repeat)
        cpu = (time.process_time() - c0) / (args.repeat + 1)
        print(f"DistanceStore BFS cold:     {t * 1e3:9.1f} ms  {label}, {cpu * 1e3:.0f} CPU-ms per batch; store "
              f"{store.nbytes:,} bytes ({len(store)} fields)  peak {peak:,} bytes")
    start = time.perf_counter()
    d = store.cell_distances(goal_cells, cells)
    t_walk = time.perf_counter() - start
    assert np.array_equal(d, dense_here)
    print(f"DistanceStore walks:        {t_walk * 1e3:9.1f} ms  (exact distances of {args.agents} agents, first time)")
    t, d, _ = timed(lambda: store.cell_distances(goal_cells, cells), args.repeat)
    print(f"DistanceStore tracked:      {t * 1e3:9.1f} ms  (the same agents again)")
    t, costs, peak = timed(lambda: store.neighbour_costs(goal_cells, cells), args.repeat)
    print(f"DistanceStore neighbours:   {t * 1e3:9.1f} ms  result {costs.nbytes:,} bytes  peak {peak:,} bytes")


if __name__ == "__main__":
    main()
