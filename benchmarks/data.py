"""Expert data figures: generation time of a preset, size on disk, bytes per sample, loader samples/s.

    python benchmarks/data.py --preset paper --out data/paper --workers 2
    python benchmarks/data.py --preset paper --num-maps 8 --out /tmp/paper8     # a quick subset

Generation resumes if --out already holds part of the dataset (the time printed is then this run's).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from railgun_policy.data import generate_dataset, get_preset
from railgun_policy.data.dataset import ExpertDataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--num-maps", type=int, default=None, help="override the preset's number of maps")
    ap.add_argument("--out", required=True)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--loader-workers", type=int, default=2)
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--batches", type=int, default=60, help="batches per timing window")
    ap.add_argument("--windows", type=int, default=3)
    ap.add_argument("--feature-set", default=None)
    ap.add_argument("--loader-only", action="store_true", help="skip generation: measure the loader on --out as it is")
    args = ap.parse_args()
    if not args.loader_only:
        generation(args)
    loader(args)


def generation(args) -> None:
    preset = get_preset(args.preset, num_maps=args.num_maps)
    t0 = time.perf_counter()
    manifest = generate_dataset(preset, args.out, seed=args.seed, workers=args.workers)
    gen_s = time.perf_counter() - t0
    tot = manifest["totals"]
    print(f"## data preset `{preset.name}` ({preset.num_maps} maps, {preset.num_instances} instances)\n")
    print("| figure | value |\n|---|---|")
    print(f"| generation wall time this run ({args.workers} workers) | {gen_s:.1f} s |")
    print(f"| solved | {tot['solved']} / {tot['instances']} ({manifest['solve_rate']:.3f}) |")
    print(f"| SoC / lower bound (solved) | {manifest['soc_over_lower_bound']:.3f} |")
    print(f"| samples (timesteps) | {tot['samples']} |")
    print(f"| agent-samples | {tot['agent_samples']} |")
    print(f"| size on disk (shards) | {tot['bytes'] / 1e6:.2f} MB |")
    print(f"| bytes per sample | {manifest['bytes_per_sample']:.1f} |")
    for n, d in manifest["per_num_agents"].items():
        print(f"| {n} agents: solve rate, SoC/LB | {d['solve_rate']:.3f}, {d['soc_over_lower_bound']:.3f} |")
    print(json.dumps({"generation_s": gen_s, "bytes_per_sample": manifest["bytes_per_sample"]}))


def loader(args) -> None:
    print()
    print("| loader figure | value |\n|---|---|")
    t0 = time.perf_counter()
    ds = ExpertDataset(args.out, split="train", feature_set=args.feature_set, augment=True)
    print(f"| dataset load (train split, {len(ds)} samples) | {time.perf_counter() - t0:.1f} s |")
    loader = DataLoader(ds, batch_size=args.batch_size, shuffle=True, num_workers=args.loader_workers,
                        persistent_workers=args.loader_workers > 0, drop_last=True)
    it = iter(loader)
    next(it)  # worker start-up
    rates = []
    for _ in range(args.windows):  # several windows: other processes on a small machine make one window noisy
        n = 0
        t0 = time.perf_counter()
        for _ in range(args.batches):
            try:
                feats, _, _ = next(it)
            except StopIteration:
                it = iter(loader)
                feats, _, _ = next(it)
            n += feats.shape[0]
        rates.append(n / (time.perf_counter() - t0))
    print(f"| loader samples/s ({args.loader_workers} workers, batch {args.batch_size}, augment; median of "
          f"{args.windows} windows of {args.batches} batches) | {float(np.median(rates)):.0f} "
          f"({', '.join(f'{r:.0f}' for r in rates)}) |")

if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
