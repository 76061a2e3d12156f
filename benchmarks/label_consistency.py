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

from railgun_policy.data.dagger import steps_since_goal
from railgun_policy.data.generate import map_for, map_kind_of, scenario_seeds
from railgun_policy.data.lifelong import lifelong_instance, make_teacher, replay_states, run_lifelong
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
    chosen = rng.choice(np.arange(16, STEPS - 16), size=states, replace=False)
    pos, goals, executed, _ = run_lifelong(make_teacher(preset, 1).act, inst, STEPS)
    since = steps_since_goal(goals)
    teacher, other_seed = make_teacher(preset, 1), make_teacher(preset, 2)  # (first_action starts each anew)
    out: dict[str, list] = defaultdict(list)
    for t, sim in replay_states(inst, executed, chosen, STEPS):
        live = (pos[t] != goals[t]).any(axis=1)
        if not live.any():
            continue
        fresh = teacher.first_action(sim, since[t])
        other = other_seed.first_action(sim, since[t])
        clock0 = teacher.first_action(sim, np.zeros(n, dtype=np.int64))
        for name, (x, y) in zip(PAIRS, ((executed[t], fresh), (fresh, other), (fresh, clock0))):
            out[name].append(float((x[live] == y[live]).mean()))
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
