"""Expert iteration for MAPF labels: the policy's own rollouts compete with the teacher's solution.

``railgun data generate --rival CKPT --rival-rollouts K`` on a MAPF preset: after the teacher (LaCAM*) solves an
instance, the shielded rival policy runs it ``K`` times (default shield and sampling, rollout ``k`` seeded from the
instance seed and ``k``), the ``K`` episodes in lock-step through one batched U-Net pass per step. The labels are
those of the rollout with the lowest sum of costs when it is strictly below the teacher's (or the teacher failed
and a rollout reached every goal); otherwise the teacher's. A rollout is stopped as soon as it cannot win: its
cost so far (`cost_lower_bound`) already reaches the teacher's sum of costs.

Every kept rollout is a collision-free plan that ends on the goals (checked by the independent validator), so the
shard format and the training loader are unchanged. Each map's per-instance statistics (teacher and best rollout
SoC, the label source) go to ``map-NNNNN.json`` beside its shard (`railgun_policy.data.generate.episodes_file`)
and the manifest sums them per agent count (`rival_summary`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from railgun_env import Instance, Simulator

from .shards import Trajectory


def cost_lower_bound(t: int, on_goal: np.ndarray, last_off: np.ndarray, to_go: np.ndarray) -> int:
    """A lower bound on the final POGEMA sum of costs of an episode after ``t`` steps: an agent off its goal
    costs at least ``t + to_go`` (its distance still to go), one on its goal at least ``last_off + 1`` (the
    position index at which it was last off the goal, -1 if never; `pogema_costs`' rule)."""
    on = np.asarray(on_goal, dtype=bool)
    return int(np.where(on, np.maximum(np.asarray(last_off) + 1, 1), t + np.asarray(to_go)).sum())


def policy_rollouts(policy, instance: Instance, rollouts: int, seed: int, max_steps: int,
                    stop_at: int | None = None) -> list[np.ndarray | None]:
    """``rollouts`` shielded episodes of ``policy`` on ``instance`` (seeds from ``(seed, k)``), in lock-step with
    one batched U-Net pass per step (`railgun_policy.lockstep.run_lockstep`), at most ``max_steps`` steps each.
    Returns each episode's positions ``(T+1, N, 2)`` if every agent ended on its goal, else None; an episode is
    dropped (None) once `cost_lower_bound` reaches ``stop_at``."""
    from ..lockstep import RunningEpisode, run_lockstep

    goals = instance.goals
    start_off = np.where((instance.starts == goals).all(axis=1), -1, 0).astype(np.int64)
    last_off = {k: start_off.copy() for k in range(rollouts)}

    def on_goals(ep: RunningEpisode) -> np.ndarray:
        return (ep.positions[-1] == goals).all(axis=1)

    def hopeless(ep: RunningEpisode) -> bool:
        """Updates the episode's last step off each goal; true once its cost bound reaches ``stop_at``."""
        pos, on, t = ep.positions[-1], on_goals(ep), len(ep.positions) - 1
        last_off[ep.key][~on] = t
        if stop_at is None or on.all():
            return False
        return cost_lower_bound(t, on, last_off[ep.key], instance.distances.distances(goals, pos)) >= stop_at

    def episode(k: int) -> RunningEpisode:
        ep_seed = int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, k]).generate_state(1)[0])
        sim = Simulator(instance, collision_system="soft", on_target="nothing", max_episode_steps=max_steps)
        return RunningEpisode(k, sim, policy.episode(True, seed=ep_seed), record=True)

    out: list[np.ndarray | None] = [None] * rollouts
    for ep in run_lockstep(policy, (episode(k) for k in range(rollouts)), stop=hopeless):
        if on_goals(ep).all():
            out[ep.key] = ep.trajectory()
    return out


def compete(instance: Instance, teacher: Trajectory, policy, rollouts: int, max_steps: int) -> tuple[Trajectory, dict]:
    """The labels of one instance under expert iteration's rule: the teacher's trajectory, or the best of
    ``rollouts`` policy rollouts where its sum of costs is strictly lower (or the teacher failed); and the
    instance's statistics (``teacher_soc``, ``rival_soc`` of the best solved rollout or None, ``rival_solved``,
    ``labels``, ``rival_seconds``)."""
    from railgun_policy.planners import actions_from_moves, pogema_costs, validate_solution

    t0 = time.perf_counter()
    stop_at = teacher.soc if teacher.solved else None
    best, best_soc, solved = None, None, 0
    for paths in policy_rollouts(policy, instance, rollouts, teacher.seed, max_steps, stop_at):
        if paths is None:
            continue
        solved += 1
        soc = int(pogema_costs(paths, instance.goals).sum())
        if best_soc is None or soc < best_soc:
            best, best_soc = paths, soc
    stats = {"num_agents": instance.num_agents, "seed": int(teacher.seed),
             "teacher_soc": int(teacher.soc) if teacher.solved else None, "rival_soc": best_soc,
             "rival_solved": solved, "labels": "teacher"}
    if best is not None and (not teacher.solved or best_soc < teacher.soc):
        validate_solution(instance, best)
        actions = actions_from_moves(best[:-1], best[1:]).astype(np.uint8)
        teacher = Trajectory(instance.starts.copy(), instance.goals.copy(), actions, True, best_soc,
                             teacher.lower_bound, teacher.solve_time, teacher.seed)
        stats["labels"] = "rival"
    stats["rival_seconds"] = time.perf_counter() - t0
    return teacher, stats


def rival_summary(stats_files: list[Path]) -> dict:
    """Per agent count over the maps' statistics files (those that exist): instances, the share labelled by the
    rival, and the sums of costs of the teacher and of the labels on the instances the teacher solved."""
    per: dict[int, list[dict]] = {}
    for path in stats_files:
        if path.exists():
            for row in json.loads(path.read_text())["episodes"]:
                per.setdefault(int(row["num_agents"]), []).append(row)
    out = {}
    for n, rows in sorted(per.items()):
        both = [r for r in rows if r["teacher_soc"] is not None]
        out[str(n)] = {
            "instances": len(rows),
            "rival_share": float(np.mean([r["labels"] == "rival" for r in rows])),
            "teacher_soc": int(sum(r["teacher_soc"] for r in both)),
            "labels_soc": int(sum(r["rival_soc"] if r["labels"] == "rival" else r["teacher_soc"] for r in both)),
        }
    return out
