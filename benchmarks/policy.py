"""Policy inference cost: network forward vs shield (PIBT) per step, on several map sizes and agent counts.

    python benchmarks/policy.py [--checkpoint DIR] [--precision fp32|bf16] [--repeats 5]

The U-Net's cost depends on the map size only; the shield's and the features' grow with the agents. Timed after
one step of the episode (the shield keeps per-episode state: priorities, progress, the agents' distance fields).
The last two columns time the shield on a state where about half of the agents sit on their goals, without push
prices (``push_cost=0``) and with the given ``--push-cost`` (the priced local cost-to-go runs for every agent
with a settled agent next to it, or nearer its goal than itself, within ``push_radius`` steps).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from railgun_env import Simulator, make_instance
from railgun_policy.policy import PRECISIONS, RailgunPolicy
from railgun_policy.settings import ShieldConfig

CASES = [(32, 16), (32, 128), (64, 64), (64, 512), (256, 128), (256, 1024)]


def best_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000 * min(times)


def half_settled_ms(policy: RailgunPolicy, inst, shield: ShieldConfig, logits: np.ndarray, repeats: int) -> float:
    """Shielded act on the instance's starts with every other agent moved onto its goal (where no one stands)."""
    positions = inst.starts.copy()
    taken = {tuple(p) for p in positions}
    for i in range(0, len(positions), 2):
        if tuple(inst.goals[i]) not in taken:
            taken.discard(tuple(positions[i]))
            positions[i] = inst.goals[i]
            taken.add(tuple(positions[i]))
    state = (inst.grid.obstacles, positions, inst.goals)
    episode = policy.episode(shield, seed=0)
    episode.act(state, logits=logits)  # the episode's state exists, the settled agents' clocks started
    return best_ms(lambda: episode.act(state, logits=logits), repeats)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the shipped weights)")
    ap.add_argument("--precision", default="fp32", choices=PRECISIONS)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--push-cost", type=float, default=0.5, help="push_cost of the last column (default 0.5)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    policy = RailgunPolicy.from_pretrained(args.checkpoint, device="cpu", precision=args.precision)
    print(f"model: {policy.meta.get('preset')} ({sum(p.numel() for p in policy.model.parameters()):,} parameters), "
          f"{args.precision}, {args.threads} threads\n")
    print("| map | agents | features ms | network ms | shield ms (probabilities + PIBT) | unshielded act ms | "
          f"half settled: shield ms, push_cost 0 | push_cost {args.push_cost:g} |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for size, n in CASES:
        inst = make_instance("random", num_agents=n, seed=0, height=size, width=size, density=0.2)
        sim = Simulator(inst)
        inst.distances.slots(inst.goals[:, 0] * size + inst.goals[:, 1])  # fields are per goal, not per step
        policy.reset(seed=0)
        sim.step(policy.act(sim))  # past the first step: the shield's per-episode state exists, as in a rollout
        logits = policy.logits(sim)
        feats = best_ms(lambda: policy.features(sim), args.repeats)
        net = best_ms(lambda: policy.logits(sim), args.repeats) - feats
        shield = best_ms(lambda: policy.act(sim, shield=True, logits=logits), args.repeats)
        raw = best_ms(lambda: policy.act(sim, shield=False, logits=logits), args.repeats)
        settled = [half_settled_ms(policy, inst, ShieldConfig(push_cost=c), logits, args.repeats)
                   for c in (0.0, args.push_cost)]
        print(f"| {size}x{size} | {n} | {feats:.2f} | {net:.2f} | {shield:.2f} | {raw:.2f} | {settled[0]:.2f} | "
              f"{settled[1]:.2f} |")


if __name__ == "__main__":
    main()
