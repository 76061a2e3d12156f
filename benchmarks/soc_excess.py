"""Where the shielded policy's sum of costs goes beyond LaCAM's, agent by agent.

For every instance both solve, each agent's cost (POGEMA's: the step after which it stays on its goal) is split at
its first arrival: the excess over LaCAM* up to the first arrival (a slower way there) and the cost after it (the
agent reached its goal, was moved off it, and came back later: its cost runs to the last return). Beside these:
how often an agent on its goal leaves it, the share of those leaves where another agent entered the cell at the
same step (a push: PIBT moves a low-priority agent out of a higher one's way), the share of the off-goal
agent-steps that the shield planned on the progress fallback's distance order (`Episode.last_step`, read after each step through
`run_lockstep`'s ``on_step``) rather than
on the policy's preferences, and the detours: off-goal steps on which an agent waits or moves away from its goal
(LaCAM*'s beside them), with the share of the shield's that PIBT forced (the executed action is not the head of
the agent's preference order: it was blocked or pushed). Every per-agent sum is checked against the simulator's SoC.

Prints one markdown table per set and agent count. Run from the repository root:

    .venv/bin/python benchmarks/soc_excess.py --sets 01-random,02-mazes,03-warehouse --per-cell 4

Results: docs/results.md ("Where the shield's SoC goes").
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from railgun_policy.evaluation.algorithms import episode_seed, load_policy, make_simulator, run_lacam
from railgun_policy.evaluation.suite import discover_suite, load_suite
from railgun_policy.lockstep import RunningEpisode, run_lockstep
from railgun_policy.planners import pogema_costs
from railgun_policy.planners.pibt import actions_from_moves
from railgun_policy.settings import ShieldConfig

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SUITE = ROOT.parent / "shared" / "pogema" / "mapf"


def costs_and_first_arrivals(trajectory: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per agent of a ``(T+1, N, 2)`` trajectory: POGEMA's cost (`pogema_costs`) and the cost up to its first
    arrival (the first step index on its goal, at most the cost)."""
    cost = pogema_costs(trajectory, goals)
    on = (trajectory == goals[None]).all(axis=2)
    first = np.where(on.any(axis=0), np.argmax(on, axis=0), len(trajectory))
    return cost, np.minimum(first, cost)


def detour_steps(instance, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: the agents off their goals at ``before`` that wait or move away from their goals by ``after``."""
    d_before = instance.distances.distances(instance.goals, before)
    d_after = instance.distances.distances(instance.goals, after)
    return (d_before > 0) & (d_after >= d_before)


def shield_episode(policy, instance, shield: ShieldConfig, seed: int) -> dict:
    """One shielded episode (`run_lockstep`) with its trajectory, goal leaves, pushes, fallback agent-steps and
    detours (all, and those PIBT forced against the agent's first choice)."""
    goals = np.asarray(instance.goals, dtype=np.int64)
    counts = dict(leaves=0, pushes=0, off_goal_steps=0, fallback_steps=0, detours=0, forced_detours=0)

    def observe(ep: RunningEpisode) -> None:
        before, after = ep.positions[-2], ep.positions[-1]
        on_before = (before == goals).all(axis=1)
        counts["off_goal_steps"] += int((~on_before).sum())
        counts["fallback_steps"] += int((ep.episode.last_step.on_fallback & ~on_before).sum())
        detour = detour_steps(instance, before, after)
        executed = actions_from_moves(before, after)
        counts["detours"] += int(detour.sum())
        counts["forced_detours"] += int((detour & (executed != ep.episode.last_step.first_choice)).sum())
        left = np.flatnonzero(on_before & ~(after == goals).all(axis=1))
        counts["leaves"] += len(left)
        if len(left):
            taken = {tuple(p) for p in after}
            counts["pushes"] += sum(tuple(goals[i]) in taken for i in left)

    start = RunningEpisode(0, make_simulator(instance), policy.episode(shield=shield, seed=episode_seed(instance, seed)),
                           record=True)
    (ep,) = run_lockstep(policy, [start], on_step=observe)
    return dict(trajectory=ep.trajectory(), metrics=ep.sim.metrics(), **counts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", type=Path, default=DEFAULT_SUITE, help="POGEMA MAPF folder (default: ../shared/pogema/mapf)")
    ap.add_argument("--sets", default="02-mazes,03-warehouse", help="comma-separated set names")
    ap.add_argument("--per-cell", type=int, default=4, help="first instances per set and agent count (0: all)")
    ap.add_argument("--weights", default=None, help="policy checkpoint (default: the shipped weights)")
    ap.add_argument("--lacam-time", type=float, default=1.0, help="LaCAM* time limit per instance, s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--push-cost", type=float, default=None, help="the shield's push_cost (default: its default)")
    ap.add_argument("--precision", default="fp32")
    args = ap.parse_args()
    if not args.suite.exists():
        raise SystemExit(f"{args.suite}: no such folder (pass the POGEMA MAPF folder with --suite)")
    wanted = {s.strip() for s in args.sets.split(",") if s.strip()}
    files = [f for f in discover_suite([args.suite], "mapf") if f.set_name in wanted]
    if not files:
        raise SystemExit(f"none of the sets {sorted(wanted)} in {args.suite}")
    instances = load_suite(files, limit_per_cell=args.per_cell or None)
    policy = load_policy(args.weights, precision=args.precision)
    shield = ShieldConfig() if args.push_cost is None else ShieldConfig(push_cost=args.push_cost)
    cells: dict[tuple[str, int], dict] = defaultdict(lambda: defaultdict(float))
    t0 = time.perf_counter()
    for inst in instances:
        ep = shield_episode(policy, inst, shield, args.seed)
        lacam_paths: list = []
        run_lacam(inst, "mapf", args.lacam_time, args.seed, on_paths=lambda i, r, p: lacam_paths.append(p))
        row = cells[(inst.set_name, inst.num_agents)]
        row["instances"] += 1
        if ep["metrics"]["CSR"] < 1.0 or lacam_paths[0] is None:
            continue
        goals = np.asarray(inst.goals, dtype=np.int64)
        cost, first = costs_and_first_arrivals(ep["trajectory"], goals)
        if int(cost.sum()) != ep["metrics"]["SoC"]:
            raise AssertionError(f"{inst.map_name}: per-agent costs sum to {cost.sum()}, the simulator's SoC is "
                                 f"{ep['metrics']['SoC']}")
        lacam_cost, lacam_first = costs_and_first_arrivals(np.asarray(lacam_paths[0]), goals)
        row["both"] += 1
        row["agents"] += len(goals)
        row["soc"] += cost.sum()
        row["lacam_soc"] += lacam_cost.sum()
        row["first"] += first.sum()
        row["lacam_first"] += lacam_first.sum()
        row["after"] += (cost - first).sum()
        row["lacam_after"] += (lacam_cost - lacam_first).sum()
        lacam_traj = np.asarray(lacam_paths[0])
        row["lacam_detours"] += sum(int(detour_steps(inst, lacam_traj[t], lacam_traj[t + 1]).sum())
                                    for t in range(len(lacam_traj) - 1))
        for key in ("leaves", "pushes", "off_goal_steps", "fallback_steps", "detours", "forced_detours"):
            row[key] += ep[key]
    print(f"{len(instances)} instances in {time.perf_counter() - t0:.0f} s; shield {shield}, seed {args.seed}, "
          f"LaCAM* {args.lacam_time:g} s\n")
    print("| set | agents | both solved / run | SoC / LaCAM | excess per agent: to first arrival | after it "
          "(LaCAM's) | goal leaves per agent | pushes / leaves | fallback share of off-goal agent-steps | "
          "detours per agent (LaCAM's) | forced / detours |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for (set_name, n), r in sorted(cells.items()):
        if not r["both"]:
            print(f"| {set_name} | {n} | 0 / {r['instances']:.0f} | - | - | - | - | - | - | - | - |")
            continue
        a = r["agents"]
        print(f"| {set_name} | {n} | {r['both']:.0f} / {r['instances']:.0f} | {r['soc'] / r['lacam_soc']:.3f} | "
              f"{(r['first'] - r['lacam_first']) / a:.2f} | {r['after'] / a:.2f} ({r['lacam_after'] / a:.2f}) | "
              f"{r['leaves'] / a:.2f} | {r['pushes'] / max(r['leaves'], 1):.2f} | "
              f"{r['fallback_steps'] / max(r['off_goal_steps'], 1):.2f} | "
              f"{r['detours'] / a:.2f} ({r['lacam_detours'] / a:.2f}) | {r['forced_detours'] / max(r['detours'], 1):.2f} |")


if __name__ == "__main__":
    main()
