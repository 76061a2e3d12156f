"""Lifelong expert labels: the lifelong teacher's next joint action at the states of lifelong episodes.

A lifelong preset (``DatasetPreset(mode="lifelong")``) turns every scenario of a map into one episode under
POGEMA's lifelong rule (``on_target="restart"``, soft collisions): starts as ``railgun data generate`` draws
them, goal streams as POGEMA's (each next goal uniform over the agent's connected component; on warehouse-like
maps over the cells beside the shelves, `railgun_env.generators.shelf_side_cells`). The preset's teacher
(``lacam-lifelong`` or ``pibt-lns``, `make_teacher`) drives the episode, and every ``label_stride``-th state is
stored with the teacher's joint action there.

Storage is the ordinary shard format (`railgun_policy.data.shards`), one trajectory per labelled state:
``starts`` are the agents' positions, ``goals`` their current goals (lifelong goals may be shared),
``actions`` the teacher's joint action ``(1, N)`` (status 2, partial); ``soc`` is the number of goals reached by that step,
``lower_bound`` the state's summed distance to the goals, ``solve_time`` the teacher's time for the step and
``seed`` the scenario's seed. So `railgun_policy.data.dataset.ExpertDataset` trains on it unchanged (one
sample per state). With a rival policy (``railgun data generate --rival``) each scenario is also run by the shielded
policy and the labels come from whichever episode reached more goals (`lifelong_episodes`). Each map's episodes (throughput, steps, the teacher's re-plan counts) are written to
``map-NNNNN.json`` before its shard (`railgun_policy.data.generate.episodes_file`), and the manifest's ``teacher_throughput`` sums them per agent count.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from railgun_env import Instance, Simulator
from railgun_env.generators import sample_starts_goals, shelf_side_cells
from railgun_env.grid import Grid
from railgun_env.simulator import generate_goal_sequences

from .presets import DatasetPreset
from .shards import Trajectory


def goal_pool(grid: Grid, kind: str) -> np.ndarray | None:
    """``(K, 2)`` cells lifelong goals are drawn from on a map of generator ``kind``: the cells beside the
    shelves of a warehouse-like map (None where it has none), else None (the agent's component)."""
    if kind != "warehouse":
        return None
    cells = np.argwhere(shelf_side_cells(grid.obstacles))
    return cells if len(cells) else None


def lifelong_instance(grid: Grid, kind: str, num_agents: int, seed: int, steps: int) -> Instance:
    """A lifelong instance: distinct starts in the largest component, ``steps + 1`` goals per agent.

    On a map with a goal pool (`goal_pool`) the goals are drawn from the pool cells of the starts' component,
    with repetition across agents (as POGEMA's warehouse), none on the agent's own start; elsewhere the first
    goals are `sample_starts_goals`'s and the later ones uniform over the component.
    """
    rng = np.random.default_rng(seed)
    starts, goals = sample_starts_goals(grid, num_agents, rng)
    pool = goal_pool(grid, kind)
    if pool is not None:
        labels = grid.components()
        pool = pool[labels[pool[:, 0], pool[:, 1]] == labels[starts[0, 0], starts[0, 1]]]
    if pool is not None and len(pool) >= 2:
        for i in range(num_agents):
            while True:
                goals[i] = pool[rng.integers(len(pool))]
                if (goals[i] != starts[i]).any():
                    break
    else:
        pool = None
    inst = Instance(grid, starts, goals, name=grid.name, seed=seed, max_episode_steps=steps)
    inst.goal_sequences = generate_goal_sequences(inst, steps + 1, seed, cells=pool)
    return inst


def run_lifelong(act, instance: Instance, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One lifelong episode of ``steps`` steps under POGEMA's rules (soft collisions, ``on_target="restart"``),
    ``act(sim) -> (N,)`` choosing each joint action: positions ``(T+1, N, 2)``, the goals at each step
    ``(T+1, N, 2)``, the joint actions ``(T, N)`` and the seconds ``act`` took at each step ``(T,)``."""
    sim = Simulator(instance, collision_system="soft", on_target="restart", max_episode_steps=steps)
    pos, goals, acts, seconds = [sim.positions.copy()], [sim.goals.copy()], [], []
    while not sim.done:
        t0 = time.perf_counter()
        a = np.asarray(act(sim), dtype=np.int64)
        seconds.append(time.perf_counter() - t0)
        sim.step(a)
        acts.append(a)
        pos.append(sim.positions.copy())
        goals.append(sim.goals.copy())
    return (np.stack(pos).astype(np.int64), np.stack(goals).astype(np.int64), np.stack(acts),
            np.asarray(seconds, dtype=np.float64))


def replay_states(instance: Instance, actions: np.ndarray, times, steps: int):
    """Replay an episode's joint actions ``(T, N)`` under `run_lifelong`'s rules; yields ``(t, sim)`` for each
    step ``t`` of ``times``, in ascending order, with ``sim`` in the state before step ``t``'s action (one
    simulator, stepped on after each yield: use it before the next)."""
    wanted = sorted({int(t) for t in times})
    sim = Simulator(instance, collision_system="soft", on_target="restart", max_episode_steps=steps)
    for t in range(wanted[-1] + 1 if wanted else 0):
        if t == wanted[0]:
            wanted.pop(0)
            yield t, sim
            if not wanted:
                return
        sim.step(actions[t])


def lifelong_rollout(policy, instance: Instance, shield: bool, seed: int, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One lifelong episode of ``policy`` (a `railgun_policy.policy.RailgunPolicy`: shielded or not, default
    sampling seeded with ``seed``): `run_lifelong`'s positions, goals and actions."""
    episode = policy.episode(shield=True if shield else None, seed=seed)
    return run_lifelong(episode.act, instance, steps)[:3]


def arrived(positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """``(T, N)`` bool: agent ``i`` reached a goal at step ``t`` of an episode (positions and goals ``(T+1, N, 2)``):
    it stands after the step on the goal it had before it, the lifelong rule."""
    return (positions[1:] == goals[:-1]).all(axis=2)


def arrivals(positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """``(T,)`` goals reached by each step of an episode (`arrived` summed over the agents)."""
    return arrived(positions, goals).sum(axis=1)


def labelled_states(instance: Instance, positions: np.ndarray, goals: np.ndarray, actions: np.ndarray, stride: int,
                    seed: int, seconds: np.ndarray | None = None) -> list[Trajectory]:
    """Every ``stride``-th state of an episode (from step 0) with its joint action, as partial one-step
    trajectories (``soc``: the goals reached by that step; ``lower_bound``: the state's summed distance to its
    goals; ``solve_time``: ``seconds`` of that step, or 0)."""
    store = instance.distances
    reached = arrivals(positions, goals)
    return [Trajectory(positions[t].copy(), goals[t].copy(), actions[t].astype(np.uint8)[None], True, int(reached[t]),
                       int(store.distances(goals[t], positions[t]).sum()),
                       0.0 if seconds is None else float(seconds[t]), int(seed), partial=True)
            for t in range(0, len(actions), stride)]


def make_teacher(preset: DatasetPreset, seed: int):
    """A lifelong preset's teacher, seeded: `railgun_policy.planners.lifelong.LifelongLaCAM` or `WindowLNS`
    (``preset.teacher_algo``), with the preset's settings."""
    from railgun_policy.planners.lifelong import LifelongLaCAM, WindowLNS

    config = preset.teacher()
    if preset.teacher_algo == "pibt-lns":
        return WindowLNS(**config.policy_arguments(), seed=seed)
    return LifelongLaCAM(**asdict(config), seed=seed)


def teacher_episode(instance: Instance, preset: DatasetPreset, seed: int) -> tuple[list[Trajectory], dict]:
    """Run the teacher on ``instance`` for the preset's ``episode_steps``; returns the labelled states (every
    ``label_stride``-th, from step 0) and the episode's statistics."""
    teacher = make_teacher(preset, seed)
    t0 = time.perf_counter()
    pos, goals, acts, seconds = run_lifelong(teacher.act, instance, preset.episode_steps)
    trajs = labelled_states(instance, pos, goals, acts, preset.label_stride, seed, seconds)
    stats = {"num_agents": instance.num_agents, "seed": int(seed), "steps": len(acts),
             "throughput": float(arrivals(pos, goals).sum()) / preset.episode_steps, "labelled": len(trajs),
             "seconds": time.perf_counter() - t0, **{k: int(v) for k, v in teacher.stats.items()}}
    return trajs, stats


def rival_episode(instance: Instance, preset: DatasetPreset, seed: int, policy) -> tuple[list[Trajectory], dict]:
    """The shielded ``policy`` (a `railgun_policy.policy.RailgunPolicy`, default sampling seeded with ``seed``)
    on ``instance`` for ``episode_steps``: its own states and actions, stored as `teacher_episode` stores the
    teacher's, and the episode's statistics."""
    t0 = time.perf_counter()
    pos, goals, acts = lifelong_rollout(policy, instance, True, seed, preset.episode_steps)
    trajs = labelled_states(instance, pos, goals, acts, preset.label_stride, seed)
    return trajs, {"throughput": float(arrivals(pos, goals).sum()) / preset.episode_steps,
                   "seconds": time.perf_counter() - t0}


def lifelong_episodes(preset: DatasetPreset, grid: Grid, kind: str, scenarios: list[tuple[int, int]],
                      rival=None) -> tuple[list[Trajectory], list[dict]]:
    """The labelled states of every scenario ``(num_agents, seed)`` of one map of generator ``kind``, in
    order, and each episode's statistics. With a ``rival`` policy (best of two, expert iteration's rule) the
    shielded rival also runs each scenario, and the labels are those of the episode with the higher throughput
    (the teacher's on a tie); the statistics name the source (``labels``) and both throughputs."""
    trajs: list[Trajectory] = []
    episodes = []
    for agents, inst_seed in scenarios:
        inst = lifelong_instance(grid, kind, agents, inst_seed, preset.episode_steps)
        labelled, stats = teacher_episode(inst, preset, inst_seed)
        stats["labels"] = "teacher"
        if rival is not None:
            own, rival_stats = rival_episode(inst, preset, inst_seed, rival)
            stats["rival_throughput"] = rival_stats["throughput"]
            if rival_stats["throughput"] > stats["throughput"]:
                labelled, stats["labels"] = own, "rival"
        trajs += labelled
        episodes.append({"kind": kind, **stats})
    return trajs, episodes


def teacher_throughput(stats_files: list[Path]) -> dict:
    """Per map kind over the maps' episode statistics files (those that exist): the episodes, the teacher's
    mean throughput, and with a rival its mean throughput, the mean of the labelled (better) episodes and the
    share of episodes labelled by the rival."""
    per: dict[str, list[dict]] = {}
    for path in stats_files:
        if path.exists():
            for ep in json.loads(path.read_text())["episodes"]:
                per.setdefault(ep["kind"], []).append(ep)
    out = {}
    for kind, eps in sorted(per.items()):
        row = {"episodes": len(eps), "mean": float(np.mean([e["throughput"] for e in eps]))}
        if all("rival_throughput" in e for e in eps):
            row["rival_mean"] = float(np.mean([e["rival_throughput"] for e in eps]))
            row["labelled_mean"] = float(np.mean([max(e["throughput"], e["rival_throughput"]) for e in eps]))
            row["rival_share"] = float(np.mean([e["labels"] == "rival" for e in eps]))
        out[kind] = row
    return out


_RIVALS: dict[str, object] = {}


def load_rival(path: str):
    """The rival policy of a worker process (loaded once per path, on the CPU, one thread's worth of work)."""
    if path not in _RIVALS:
        import torch

        from railgun_policy.policy import RailgunPolicy

        torch.set_num_threads(1)  # one worker process per core
        _RIVALS[path] = RailgunPolicy.from_pretrained(path, device="cpu")
    return _RIVALS[path]
