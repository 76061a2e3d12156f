"""How much of a lifelong teacher's labelling is a function of the state a student sees?

On training maps of a lifelong preset (``--preset``, default ``lifelong-lns``), one teacher episode per map (the
map's middle agent count, 256 steps); at ``--states`` states per episode, per agent off its goal, the agreement of:

- ``executed ~ fresh``: the action the teacher executed in its own episode (the dataset's label; a warm-started
  teacher carries its plan over) with the first action of a fresh plan from that state (a DAgger label, with the
  true steps since each agent's last goal);
- ``fresh ~ other seed``: that fresh plan's first action with a fresh plan's from another teacher seed;
- ``fresh ~ clock 0``: with a fresh plan's whose steps-since-goal are all 0 (what a student without that
  feature could at best reproduce, up to the seed noise).

The first two bound the accuracy a student reading the state can reach on these labels.

    python benchmarks/label_consistency.py --maps 24 --states 8
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from railgun_env import Simulator
from railgun_policy.data.generate import map_for, map_kind_of, scenario_seeds
from railgun_policy.data.lifelong import lifelong_instance, make_teacher
from railgun_policy.data.presets import get_preset

STEPS = 256
PAIRS = ("executed ~ fresh", "fresh ~ other seed", "fresh ~ clock 0")


def episode_agreement(preset, map_index: int, states: int, rng: np.random.Generator) -> tuple[str, dict[str, list]]:
    """One teacher episode on a map; the agreement of each pair at the chosen states."""
    grid = map_for(preset, map_index, 0)
    kind = map_kind_of(preset, map_index, 0)
    counts = sorted({a for a, _ in scenario_seeds(preset, map_index, 0, grid)})
    n = counts[len(counts) // 2]
    inst = lifelong_instance(grid, kind, n, 1000 + map_index, STEPS)
    teacher = make_teacher(preset, 1)
    sim = Simulator(inst, collision_system="soft", on_target="restart", max_episode_steps=STEPS)
    chosen = set(rng.choice(np.arange(16, STEPS - 16), size=states, replace=False).tolist())
    since = np.zeros(n, dtype=np.int64)
    last_goals = np.asarray(sim.goal_cells).copy()
    out: dict[str, list] = defaultdict(list)
    for t in range(max(chosen) + 1):
        if t in chosen:
            live = np.asarray(sim.cells) != np.asarray(sim.goal_cells)
            fresh = make_teacher(preset, 1).first_action(sim, since)
            other = make_teacher(preset, 2).first_action(sim, since)
            clock0 = make_teacher(preset, 1).first_action(sim, np.zeros(n, dtype=np.int64))
        executed = teacher.act(sim)
        if t in chosen and live.any():
            for name, (x, y) in zip(PAIRS, ((executed, fresh), (fresh, other), (fresh, clock0))):
                out[name].append(float((x[live] == y[live]).mean()))
        sim.step(executed)
        goals = np.asarray(sim.goal_cells)
        since = np.where(goals != last_goals, 0, since + 1)
        last_goals = goals.copy()
    return kind, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="lifelong-lns")
    ap.add_argument("--maps", type=int, default=24, help="maps 0, 4, 8, ... (every 4th)")
    ap.add_argument("--states", type=int, default=8, help="states compared per episode")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    preset = get_preset(args.preset)
    rng = np.random.default_rng(args.seed)
    per_kind: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for m in range(0, 4 * args.maps, 4):
        kind, agreement = episode_agreement(preset, m, args.states, rng)
        for name, values in agreement.items():
            per_kind[kind][name] += values
            per_kind["all"][name] += values
    print(f"| kind | states | {' | '.join(PAIRS)} |")
    print("|---|---:|" + "---:|" * len(PAIRS))
    for kind in sorted(per_kind, key=lambda k: (k == "all", k)):
        row = per_kind[kind]
        print(f"| {kind} | {len(row[PAIRS[0]])} | " + " | ".join(f"{np.mean(row[p]):.3f}" for p in PAIRS) + " |")


if __name__ == "__main__":
    main()
