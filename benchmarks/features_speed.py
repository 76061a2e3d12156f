"""Feature-building speed: ms per call for each feature set.

Cases: 1,000 agents on a 256x256 random map (20% obstacles) and 128 agents on 32x32, with the distance fields
``(N, H, W)`` precomputed (their BFS cost is not counted; it is the distance module's), plus the same through a
`DistanceStore` (no ``(N, H, W)`` stack) and the neighbour-cost gather alone.

Run: ``.venv/bin/python benchmarks/features_speed.py``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from railgun_env.distance import DistanceStore, distance_fields
from railgun_policy.features import FEATURE_SETS, build_features, neighbour_costs


def random_state(h: int, w: int, n: int, density: float, seed: int):
    rng = np.random.default_rng(seed)
    obstacles = rng.random((h, w)) < density
    free = np.argwhere(~obstacles)
    pick = rng.choice(len(free), size=2 * n, replace=False)
    return obstacles, free[pick[:n]], free[pick[n:]]


def per_call_ms(fn, min_time: float = 0.5, max_calls: int = 200) -> float:
    fn()  # warm-up
    calls, t0 = 0, time.perf_counter()
    while calls < max_calls and (calls < 3 or time.perf_counter() - t0 < min_time):
        fn()
        calls += 1
    return (time.perf_counter() - t0) / calls * 1e3


def main() -> None:
    for h, w, n in ((256, 256, 1000), (32, 32, 128)):
        obstacles, positions, goals = random_state(h, w, n, 0.2, seed=0)
        fields = distance_fields(obstacles, goals)
        store = DistanceStore(obstacles)
        store.slots(store.flat(goals))  # compute the fields once
        print(f"{n} agents on {h}x{w}:")
        print(f"  neighbour_costs (fields)      {per_call_ms(lambda: neighbour_costs(fields, positions)):8.3f} ms")
        print(f"  neighbour_costs (store)       {per_call_ms(lambda: neighbour_costs(store, positions, goals)):8.3f} ms")
        for name, fs in FEATURE_SETS.items():
            out = np.empty((fs.num_channels, h, w), dtype=np.float32)
            t_fields = per_call_ms(lambda: build_features(obstacles, positions, goals, fields, name))
            t_out = per_call_ms(lambda: build_features(obstacles, positions, goals, fields, name, out=out))
            t_store = per_call_ms(lambda: build_features(obstacles, positions, goals, store, name, out=out))
            print(
                f"  {name:<12} ({fs.num_channels:2d} ch)  fields {t_fields:7.3f} ms   fields+out {t_out:7.3f} ms   "
                f"store+out {t_store:7.3f} ms"
            )


if __name__ == "__main__":
    main()
