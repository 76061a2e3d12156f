"""Habits a teacher's labels teach: how often an agent standing on its goal is told to step off it (to let another
pass), and how often an agent off its goal is told to wait, per agent density.

A student copies these rates. Labels where agents on their goals never move teach a policy that leaves a parked
agent in a corridor another agent must cross; without the shield (PIBT pushes the parked agent aside) the crossing
agent then never arrives. With ``--checkpoint`` the same rate is measured on the model's side: the mean predicted
probability of any move for the agents on their goals at the labelled states (``--max-samples`` states per
dataset, no augmentation), beside the labels' rate there.

    python benchmarks/label_habits.py /work/data/mix-2turn /work/data/mix --checkpoint shipped runs/ft/best

Prints one markdown table; density levels are agents over the free cells of the map, rounded to the `mix`
preset's levels (2, 5, 10, 15, 20%).
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from railgun_policy.data.shards import Shard

LEVELS = np.array([0.02, 0.05, 0.10, 0.15, 0.20])


def level_of(num_agents: int, free_cells: int) -> str:
    """The nearest preset level of a density, as a percentage label."""
    return f"{100 * LEVELS[np.abs(LEVELS - num_agents / max(free_cells, 1)).argmin()]:.0f}%"


def label_habits(root: Path) -> dict[str, dict[str, int]]:
    """Per density level: on-goal agent-steps, those labelled with a move, off-goal agent-steps, those labelled
    'stay', over every trajectory of every shard of the dataset ``root``."""
    out: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    shards = sorted(root.glob("map-*.npz"))
    if not shards:
        raise SystemExit(f"{root}: no map-*.npz shards")
    for path in shards:
        shard = Shard.load(path)
        free = int((~shard.grid.obstacles).sum())
        for traj in shard.trajectories:
            pos = traj.positions()
            on_goal = (pos[:-1] == traj.goals[None]).all(-1)
            moves = traj.actions != 0
            row = out[level_of(traj.num_agents, free)]
            row["on_goal"] += int(on_goal.sum())
            row["on_goal_moves"] += int((on_goal & moves).sum())
            row["off_goal"] += int((~on_goal).sum())
            row["off_goal_stays"] += int((~on_goal & ~moves).sum())
    return out


def model_move_off(checkpoint: str, root: Path, max_samples: int, seed: int) -> tuple[float, float, int]:
    """The mean predicted probability of a move for on-goal agents at up to ``max_samples`` of ``root``'s
    states, the labels' move rate at the same cells, and the number of such cells."""
    import torch
    import torch.nn.functional as F

    from railgun_policy.data.dataset import ExpertDataset
    from railgun_policy.policy import RailgunPolicy

    policy = RailgunPolicy.from_pretrained(checkpoint)
    ds = ExpertDataset(root, "train", policy.feature_set.name, augment=False, val_fraction=0.0)
    pick = np.random.default_rng(seed).permutation(len(ds))[:max_samples]
    if "at_goal" not in policy.feature_set.channels:
        raise SystemExit(f"feature set {policy.feature_set.name!r} has no 'at_goal' channel to find the agents on "
                         "their goals")
    at_goal = policy.feature_set.channels.index("at_goal")
    p_sum = label_sum = 0.0
    cells = 0
    model = policy.model.eval()
    with torch.no_grad():
        for start in range(0, len(pick), 64):
            x, y, m = (torch.stack(t) for t in zip(*ds.__getitems__(pick[start:start + 64].tolist())))
            on_goal = m & (x[:, at_goal] > 0.5)
            p_move = 1.0 - F.softmax(model(x).float(), dim=1)[:, 0]
            p_sum += float(p_move[on_goal].sum())
            label_sum += float((y[on_goal] != 0).sum())
            cells += int(on_goal.sum())
    return p_sum / max(cells, 1), label_sum / max(cells, 1), cells


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("datasets", nargs="+", type=Path, help="dataset folders (`railgun data generate` / `dagger`)")
    ap.add_argument("--checkpoint", nargs="*", default=[], help="models whose on-goal move probability to measure")
    ap.add_argument("--max-samples", type=int, default=2048)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print("| dataset | level | on-goal agent-steps | labelled to move off | off-goal agent-steps | labelled to wait |")
    print("|---|---|---|---|---|---|")
    for root in args.datasets:
        habits = label_habits(root)
        total: dict[str, int] = defaultdict(int)
        for level in sorted(habits, key=lambda s: float(s[:-1])):
            row = habits[level]
            for k, v in row.items():
                total[k] += v
            print(f"| {root.name} | {level} | {row['on_goal']:,} | {row['on_goal_moves'] / max(row['on_goal'], 1):.3%} | "
                  f"{row['off_goal']:,} | {row['off_goal_stays'] / max(row['off_goal'], 1):.2%} |")
        print(f"| {root.name} | all | {total['on_goal']:,} | {total['on_goal_moves'] / max(total['on_goal'], 1):.3%} | "
              f"{total['off_goal']:,} | {total['off_goal_stays'] / max(total['off_goal'], 1):.2%} |")
    if args.checkpoint:
        print("\n| model | dataset | on-goal agent cells | labels: move | model: mean P(move) |")
        print("|---|---|---|---|---|")
        for ckpt in args.checkpoint:
            for root in args.datasets:
                p, lab, n = model_move_off(ckpt, root, args.max_samples, args.seed)
                print(f"| {ckpt} | {root.name} | {n:,} | {lab:.3%} | {p:.3%} |")


if __name__ == "__main__":
    main()
