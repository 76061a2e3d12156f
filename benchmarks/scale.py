"""Scale: peak memory and per-step time of the learned policy (U-Net + features + shield) and PIBT with many agents.

Cases (`CASES`; each runs in its own process, so each peak RSS is its own):

  1k-256     1,000 agents on a 256x256 random map (obstacle density 0.2), MAPF
  4k-256     4,096 agents on 256x256
  10k-512    10,000 agents on 512x512
  100k-1024  100,000 agents on a warehouse-like map of about 1024x1024, lifelong, goals from 4,096 shelf cells
  100k-2048  the same on about 2048x2048 (distance budget 8 GiB: 4,096 fields of 1 MiB)

Per case: the setup (instance, simulator, policy) and then ``--steps`` steps of ``RailgunPolicy.act`` (the shipped
weights, shielded, the shield's defaults) and ``Simulator.step``, each step split into U-Net, features, shield (the
per-agent gather, preferences and PIBT) and simulator seconds; the first step (all BFS fields of the goals, inside
"features": their count and seconds are reported) is shown on its own. Then PIBT (`PIBTPolicy`) on the same
instance. Process CPU seconds (all threads) stand beside the wall seconds, and the load average (1 minute) at the
start and the end of each case is printed: other processes may share the cores. Lifelong (``on_target="restart"``):
throughput = goals reached per step. ``--map warehouse``: a warehouse-like map (`warehouse_grid` scaled up), goals
next to shelves; ``--goal-pool K`` draws the lifelong goals from K of those cells (the distance store holds one
field per distinct goal, 2 bits per cell: K fields of H*W/4 bytes each must fit ``--budget-gib``).
``--bfs-threads 1`` computes the fields serially (default: numba's thread count).

Usage: ``nice -n 10 python benchmarks/scale.py --quick`` (1k-256, 3 steps) or
``python benchmarks/scale.py --cases 1k-256,10k-512 --steps 5 [--lifelong] [--map warehouse] [--no-pibt]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

CASES = {
    "1k-256": {"agents": 1_000, "size": 256},
    "4k-256": {"agents": 4_096, "size": 256},
    "10k-512": {"agents": 10_000, "size": 512},
    "100k-1024": {"agents": 100_000, "size": 1024, "lifelong": True, "map": "warehouse", "goal_pool": 4096},
    "100k-2048": {"agents": 100_000, "size": 2048, "lifelong": True, "map": "warehouse", "goal_pool": 4096,
                  "budget_gib": 8.0},
}


def peak_rss_gib() -> float:
    """Peak resident set size of this process so far, GiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def warehouse_like(size: int):
    """`warehouse_grid` scaled to about ``size`` x ``size``: shelves of 10 cells, one-cell gaps, 3-row aisles."""
    from railgun_env.generators import warehouse_grid, warehouse_zones

    kw = dict(shelf_rows=max(1, (size - 4 + 3) // 4), shelves_per_row=max(1, (size - 14 + 1) // 11), shelf_length=10,
              shelf_gap=1, aisle_rows=3, margin_rows=2, side_width=7)
    return warehouse_grid(**kw), warehouse_zones(**kw)[1]


def make_instance(agents: int, size: int, kind: str, lifelong: bool, goal_pool: int | None, steps: int, seed: int):
    from railgun_env import Instance
    from railgun_env.generators import random_grid, sample_starts_goals
    from railgun_env.simulator import generate_goal_sequences

    rng = np.random.default_rng([seed, 1])
    if kind == "warehouse":
        grid, goal_zone = warehouse_like(size)
    else:
        grid, goal_zone = random_grid(size, size, density=0.2, seed=seed), None
    starts, goals = sample_starts_goals(grid, agents, rng, goal_mask=goal_zone)
    inst = Instance(grid, starts, goals, name=f"{kind}-{grid.height}x{grid.width}", seed=seed, max_episode_steps=steps)
    if not lifelong:
        return inst
    labels = grid.components()
    reachable = labels == labels[starts[0, 0], starts[0, 1]]  # sample_starts_goals keeps to one component
    pool = np.argwhere(reachable & (goal_zone if goal_zone is not None else True))
    if goal_pool is not None and goal_pool < len(pool):
        pool = pool[rng.choice(len(pool), goal_pool, replace=False)]
        goals = pool[rng.integers(len(pool), size=agents)]
        inst = Instance(grid, starts, goals, name=inst.name, seed=seed, max_episode_steps=steps)
    inst.goal_sequences = generate_goal_sequences(inst, steps + 1, seed, cells=pool)
    return inst


def run_case(args: argparse.Namespace) -> dict:
    """One case in this process: setup, learned-policy steps, PIBT steps; returns the figures."""
    import torch

    from railgun_env import Simulator
    from railgun_env import distance as distance_module
    from railgun_policy.planners import PIBTPolicy
    from railgun_policy.policy import RailgunPolicy
    from railgun_policy.settings import ShieldConfig

    spec = CASES[args.run_case]
    lifelong = args.lifelong or spec.get("lifelong", False)
    kind = args.map or spec.get("map", "random")
    budget = args.budget_gib if args.budget_gib is not None else spec.get("budget_gib", 2.0)
    distance_module.distance_store.budget_bytes = int(budget * 2**30)
    distance_module.distance_store.threads = args.bfs_threads
    goal_pool = args.goal_pool if args.goal_pool is not None else spec.get("goal_pool")
    on_target = "restart" if lifelong else "nothing"
    load_start = os.getloadavg()[0]
    t0 = time.perf_counter()
    inst = make_instance(spec["agents"], spec["size"], kind, lifelong, goal_pool, args.steps, args.seed)
    policy = RailgunPolicy.from_pretrained(device="cpu", precision=args.precision, band_rows=args.band_rows)
    shield = ShieldConfig().resolved(lifelong=lifelong)  # (the defaults of the kind of run)
    sim = Simulator(inst, on_target=on_target, validate=False)
    out = {"case": args.run_case, "map": inst.name, "agents": inst.num_agents, "mode": on_target,
           "torch_threads": torch.get_num_threads(), "setup_s": time.perf_counter() - t0, "rss_setup_gib": peak_rss_gib()}
    parts = {"unet": [], "features": [], "shield": [], "simulator": []}
    cpu = {k: [] for k in parts}  # process CPU seconds (all threads): the work, whatever else shares the machine
    arrivals0 = sim.arrivals if lifelong else 0
    bfs0 = (inst.distances.bfs_count, inst.distances.bfs_seconds)
    clock = lambda: (time.perf_counter(), time.process_time())  # noqa: E731
    for _ in range(args.steps):
        a = clock()
        feats = policy.features(sim)
        b = clock()
        with torch.no_grad():
            logits = policy._forward([feats])[0]
        c = clock()
        actions = policy.act(sim, shield=shield, logits=logits)
        d = clock()
        sim.step(actions)
        e = clock()
        for k, (x, y) in zip(parts, ((b, c), (a, b), (c, d), (d, e))):
            parts[k].append(y[0] - x[0])
            cpu[k].append(y[1] - x[1])
        if len(parts["unet"]) == 1:
            bfs_first = (inst.distances.bfs_count - bfs0[0], inst.distances.bfs_seconds - bfs0[1])
        if sim.done:
            break
    steps = len(parts["unet"])
    first = {k: v[0] for k, v in parts.items()}
    later = {k: float(np.mean(v[1:])) if steps > 1 else float("nan") for k, v in parts.items()}
    out.update(first_step_cpu={k: v[0] for k, v in cpu.items()},
               later_step_cpu={k: float(np.mean(v[1:])) if steps > 1 else float("nan") for k, v in cpu.items()})
    out.update(steps=steps, first_step=first, later_step=later, first_step_s=sum(first.values()),
               later_step_s=sum(later.values()), rss_policy_gib=peak_rss_gib(),
               distance_fields=len(inst.distances), distance_mib=inst.distances.nbytes / 2**20,
               bfs=inst.distances.bfs_count, first_step_bfs=bfs_first[0], first_step_bfs_s=bfs_first[1])
    m = sim.metrics()
    out["policy_metrics"] = {k: m[k] for k in ("ISR", "CSR", "a_collisions") if k in m}
    if lifelong:
        out["policy_throughput"] = (sim.arrivals - arrivals0) / steps
    if not args.no_pibt:
        sim = Simulator(inst, on_target=on_target, validate=False)
        pibt = PIBTPolicy(seed=args.seed)
        times, cpus = [], []
        for _ in range(steps):
            a = clock()
            sim.step(pibt.act(sim))
            b = clock()
            times.append(b[0] - a[0])
            cpus.append(b[1] - a[1])
            if sim.done:
                break
        out["pibt_first_step_s"], out["pibt_first_step_cpu"] = times[0], cpus[0]
        out["pibt_later_step_s"] = float(np.mean(times[1:])) if len(times) > 1 else float("nan")
        out["pibt_later_step_cpu"] = float(np.mean(cpus[1:])) if len(cpus) > 1 else float("nan")
        m = sim.metrics()
        out["pibt_metrics"] = {k: m[k] for k in ("ISR", "CSR", "a_collisions") if k in m}
        if lifelong:
            out["pibt_throughput"] = sim.arrivals / len(times)
    out["rss_peak_gib"] = peak_rss_gib()
    out["load_avg"] = [load_start, os.getloadavg()[0]]
    out["process_cpu_s"] = time.process_time()
    return out


def report(r: dict) -> None:
    print(f"\n{r['case']}: {r['agents']:,} agents on {r['map']} ({r['mode']}), {r['steps']} steps, "
          f"torch threads {r['torch_threads']}")
    print(f"  setup {r['setup_s']:.1f} s; distance store: {r['distance_fields']:,} fields, {r['distance_mib']:.0f} MiB, "
          f"{r['bfs']:,} BFS ({r['first_step_bfs']:,} of them in the first step: {r['first_step_bfs_s']:.2f} s)")
    print("  wall seconds (process CPU seconds, all threads)")
    for label in ("first_step", "later_step"):
        p, q = r[label], r[label + "_cpu"]
        print(f"  railgun-shield {label.replace('_', ' '):<10s} {sum(p.values()):6.2f} ({sum(q.values()):.2f}) = "
              + " + ".join(f"{k} {p[k]:.2f} ({q[k]:.2f})" for k in p))
    if "pibt_first_step_s" in r:
        print(f"  pibt           first step {r['pibt_first_step_s']:6.2f} ({r['pibt_first_step_cpu']:.2f}), "
              f"later steps {r['pibt_later_step_s']:.2f} ({r['pibt_later_step_cpu']:.2f})")
    for who in ("policy", "pibt"):
        if f"{who}_throughput" in r:
            print(f"  {who} throughput {r[f'{who}_throughput']:.1f} goals/step")
    print(f"  load average {r['load_avg'][0]:.2f} at the start, {r['load_avg'][1]:.2f} at the end; process CPU "
          f"{r['process_cpu_s']:.0f} s in all")
    print(f"  peak RSS: {r['rss_setup_gib']:.2f} GiB after setup, {r['rss_policy_gib']:.2f} GiB after the policy's "
          f"steps, {r['rss_peak_gib']:.2f} GiB at the end")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="1k-256,10k-512", help=f"comma-separated, from {','.join(CASES)}")
    ap.add_argument("--quick", action="store_true", help="1k-256 only, 3 steps")
    ap.add_argument("--steps", type=int, default=5, help="steps per run (default 5)")
    ap.add_argument("--lifelong", action="store_true", help="lifelong MAPF (on_target='restart') for every case")
    ap.add_argument("--map", choices=("random", "warehouse"), default=None, help="map kind (default: the case's)")
    ap.add_argument("--goal-pool", type=int, default=None, help="lifelong: goals drawn from this many cells")
    ap.add_argument("--budget-gib", type=float, default=None, help="distance store budget, GiB (default: the case's, else 2)")
    ap.add_argument("--precision", choices=("fp32", "bf16"), default="bf16", help="U-Net arithmetic (default bf16)")
    ap.add_argument("--band-rows", type=int, default=None, help="U-Net row bands (default: automatic)")
    ap.add_argument("--bfs-threads", type=int, default=None, help="threads of the BFS batches (default: numba's)")
    ap.add_argument("--no-pibt", action="store_true", help="skip PIBT")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="append one JSON line per case here")
    ap.add_argument("--run-case", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.run_case:
        print(json.dumps(run_case(args)))
        return 0
    cases = ["1k-256"] if args.quick else args.cases.split(",")
    if args.quick:
        args.steps = 3
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        ap.error(f"unknown cases {unknown}; choose from {list(CASES)}")
    for case in cases:
        cmd = [sys.executable, __file__, "--run-case", case, "--steps", str(args.steps), "--precision", args.precision,
               "--seed", str(args.seed)]
        for flag, value in (("--map", args.map), ("--goal-pool", args.goal_pool), ("--band-rows", args.band_rows),
                            ("--budget-gib", args.budget_gib), ("--bfs-threads", args.bfs_threads)):
            if value is not None:
                cmd += [flag, str(value)]
        cmd += ["--lifelong"] * args.lifelong + ["--no-pibt"] * args.no_pibt
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"\n{case}: failed (exit {proc.returncode})\n{proc.stderr[-2000:]}")
            continue
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        report(r)
        if args.json:
            with open(args.json, "a") as f:
                f.write(json.dumps(r) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
