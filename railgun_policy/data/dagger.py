"""On-policy expert data (DAgger; MAPF-GPT-DDG's "delta data"): the expert's actions at states the policy visits.

One round: on the training maps of a source dataset (`ExpertDataset`'s map split, so validation maps stay
unseen), the current policy runs episodes on fresh instances of the preset's agent counts, alternately
shielded and unshielded. Every visited step gets a trouble score: agents off their goals that stall (stand
still) or oscillate (A, B, A, B), plus the growth of the policy's lag behind the expert's plan of the same
instance (summed distance-to-go of the policy at step t minus the expert's at step t). States are drawn
with probability proportional to 1 + score, so mostly where the policy goes wrong; from each drawn state
LaCAM* (the source preset's budget) re-solves and the expert's plan from that state to the goals is stored
as a trajectory, in the ordinary shard format (`railgun_policy.data.shards`).

From a lifelong dataset (``railgun data generate --preset lifelong``) a round runs lifelong episodes instead
(`lifelong_dagger_shard`): states are drawn by stalls and oscillations, and each gets the lifelong teacher's
first joint action from a fresh plan at that state (a one-step, partial trajectory).

The output folder is a dataset that `ExpertDataset` reads beside its source (``extra_roots``, ``railgun
train --extra-data``). Like ``railgun data generate`` a round is resumable (one shard per map, written
atomically; shards on disk are skipped) and ``settings.json`` records the round, the model (path and
SHA-256 of its weights), the source and every setting; ``manifest.json`` (written last) adds the counts and
the rollouts' CSR per mode.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from railgun_env import Instance, Simulator
from railgun_env.files import file_sha256
from railgun_env.generators import sample_starts_goals
from railgun_env.instance import atomic_write_text

from .generate import (DAGGER_FORMAT, MANIFEST_FILE, SETTINGS_FILE, DatasetError, _check_settings, episodes_file, map_for,
                       map_kind_of, scenario_seeds, shard_name)
from ..settings import add_arguments as add_settings_arguments
from ..settings import from_arguments, setting
from ..workers import worker_pool
from .presets import DatasetPreset
from .shards import Shard, Trajectory



@dataclass(frozen=True)
class DaggerConfig:
    """One DAgger round (the flags of ``railgun data dagger`` are generated from these fields). The source
    dataset's preset and seed give the maps, its budget the expert; the round number is recorded and is part of
    every seed."""

    data: str = setting(help="source expert dataset (made by `railgun data generate`)")
    out: str = setting(help="this round's folder (created; an unfinished one is resumed)")
    model: str | None = setting(None, "policy checkpoint folder (default: the shipped weights)")
    round: int = setting(1, "round number (recorded, and part of every seed)")
    max_maps: int | None = setting(None, "only the first maps of the training split")
    episodes_per_map: int = setting(2, "rollouts per map, shielded first then alternating")
    states_per_episode: int = setting(4, "states re-solved by the expert per rollout")
    max_steps: int = setting(128, "rollout length cap")
    val_fraction: float = setting(0.1, "the source's validation fraction (as `railgun train`'s): its training maps "
                                       "are rolled out")
    seed: int = setting(0, "the stream of instances, rollouts and state draws")

    def __post_init__(self) -> None:
        for name in ("round", "episodes_per_map", "states_per_episode", "max_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.max_maps is not None and self.max_maps < 1:
            raise ValueError(f"max_maps must be >= 1, got {self.max_maps}")


def trouble_scores(positions: np.ndarray, goals: np.ndarray, dist_to_go: np.ndarray, expert_to_go: np.ndarray) -> np.ndarray:
    """``(T,)`` trouble score of the states ``0..T-1`` of a rollout ``positions`` ``(T+1, N, 2)``.

    ``goals``: ``(N, 2)``, or ``(T+1, N, 2)`` the goals at each step (lifelong). Score of state t: agents off their goals at t that stand still over t-1 -> t -> t+1 or oscillate
    (cell at t+1 equals cell at t-1, and differs from the cell at t), plus the growth over t -> t+1 of the lag
    ``dist_to_go - expert_to_go`` (``(T+1,)`` summed distance-to-go of the policy and of the expert's plan at
    each step).
    """
    T = positions.shape[0] - 1
    off = (positions != (goals if goals.ndim == 3 else goals[None])).any(axis=2)  # (T+1, N)
    score = np.zeros(T, dtype=np.float64)
    if T >= 1:
        prev = np.concatenate([positions[:1], positions[:-2]])  # cell at t-1 (t=0: itself)
        now, nxt = positions[:-1], positions[1:]
        same_prev = (prev == now).all(axis=2)
        same_next = (nxt == now).all(axis=2)
        back = (nxt == prev).all(axis=2) & ~same_next
        score += (((same_prev & same_next) | back) & off[:-1]).sum(axis=1)
        lag = dist_to_go.astype(np.float64) - expert_to_go.astype(np.float64)
        score += np.maximum(lag[1:] - lag[:-1], 0.0)
    return score


def choose_states(score: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """``k`` distinct step indices (at most all), drawn with probability proportional to ``1 + score``; sorted."""
    if len(score) == 0:
        return np.zeros(0, dtype=np.int64)
    p = 1.0 + np.asarray(score, dtype=np.float64)
    k = min(int(k), len(score))
    return np.sort(rng.choice(len(score), size=k, replace=False, p=p / p.sum()))


def _to_go(instance: Instance, positions: np.ndarray) -> np.ndarray:
    """``(T+1,)`` summed distance-to-go of ``positions`` ``(T+1, N, 2)``."""
    n = instance.num_agents
    goals = np.repeat(instance.goals[None], len(positions), axis=0).reshape(-1, 2)
    d = instance.distances.distances(goals, positions.reshape(-1, 2)).reshape(len(positions), n)
    return d.sum(axis=1)


def _expert(instance: Instance, preset: DatasetPreset, seed: int):
    from railgun_policy.planners.lacam import plan

    return plan(instance, time_limit=preset.time_limit, seed=seed, node_limit=preset.node_limit, **preset.expert_options)


def rollout(policy, instance: Instance, shield: bool, seed: int, max_steps: int) -> np.ndarray:
    """Positions ``(T+1, N, 2)`` of one episode of ``policy`` (a `RailgunPolicy`) under POGEMA's soft collisions."""
    from ..lockstep import RunningEpisode, run_lockstep

    episode = policy.episode(shield=True if shield else None, seed=seed)  # the default shield and sampling
    sim = Simulator(instance, collision_system="soft", max_episode_steps=max_steps)
    (done,) = run_lockstep(policy, [RunningEpisode(0, sim, episode, record=True)])
    return done.trajectory()


def steps_since_goal(goals: np.ndarray) -> np.ndarray:
    """``(T+1, N)``: at each step of goals ``(T+1, N, 2)``, the steps since each agent's goal last changed
    (0 at the start and on the step a new goal appears), the lifelong teacher's priority counter."""
    out = np.zeros(goals.shape[:2], dtype=np.int64)
    for t in range(1, len(goals)):
        changed = (goals[t] != goals[t - 1]).any(axis=1)
        out[t] = np.where(changed, 0, out[t - 1] + 1)
    return out


def _episode_draws(cfg: DaggerConfig, preset: DatasetPreset, source_seed: int, map_index: int, grid,
                   rng: np.random.Generator):
    """``(k, num_agents, instance seed)`` of each rollout of one map's round: the agent count drawn from ``rng``
    among the map's scenario counts, the seed from ``(seed, round, map, k)``. A generator: each draw is taken when
    its episode starts, so ``rng``'s later draws (the states) keep their order."""
    counts = [a for a, _ in scenario_seeds(preset, map_index, source_seed, grid)]
    for k in range(cfg.episodes_per_map):
        n = int(counts[int(rng.integers(len(counts)))])
        yield k, n, int(np.random.SeedSequence([cfg.seed, cfg.round, map_index, k]).generate_state(1)[0])


def lifelong_dagger_shard(cfg: DaggerConfig, preset: DatasetPreset, source_seed: int, map_index: int, policy) -> dict:
    """The lifelong round of one map: the policy's lifelong episodes (alternately shielded and unshielded);
    at the states drawn by trouble (stalls, oscillations), the lifelong teacher's first joint action from a fresh
    plan there (the preset's teacher's ``first_action``, priorities from the steps since each agent's last
    goal), stored as partial one-step trajectories; returns the rollout statistics."""
    from .lifelong import arrivals, lifelong_instance, lifelong_rollout, make_teacher, replay_states

    grid = map_for(preset, map_index, source_seed)
    kind = map_kind_of(preset, map_index, source_seed)
    rng = np.random.default_rng([cfg.seed, cfg.round, map_index])
    trajs: list[Trajectory] = []
    episodes = []
    for k, n, inst_seed in _episode_draws(cfg, preset, source_seed, map_index, grid, rng):
        steps = min(cfg.max_steps, preset.episode_steps)
        inst = lifelong_instance(grid, kind, n, inst_seed, steps)
        shield = k % 2 == 0
        pos, goals, acts = lifelong_rollout(policy, inst, shield, inst_seed, steps)
        zero = np.zeros(len(pos))
        score = trouble_scores(pos, goals, zero, zero)
        chosen = choose_states(score, cfg.states_per_episode, rng)
        since = steps_since_goal(goals)
        teacher = make_teacher(preset, inst_seed)
        for t, replay in replay_states(inst, acts, chosen, steps):
            label = teacher.first_action(replay, since[t])
            lower = int(inst.distances.distances(goals[t], pos[t]).sum())
            trajs.append(Trajectory(pos[t].copy(), goals[t].copy(), label.astype(np.uint8)[None], True, 0, lower, 0.0,
                                    inst_seed + t, partial=True))
        throughput = float(arrivals(pos, goals).sum()) / steps
        episodes.append({"num_agents": n, "shield": shield, "solved": None, "throughput": throughput,
                         "steps": int(len(pos) - 1), "states": chosen.tolist(), "trouble": float(score.sum())})
    return _write_round_shard(cfg, grid, map_index, trajs, episodes)


def _write_round_shard(cfg: DaggerConfig, grid, map_index: int, trajs: list[Trajectory], episodes: list[dict]) -> dict:
    out = Path(cfg.out)
    stats = {"map_index": map_index, "episodes": episodes}
    atomic_write_text(episodes_file(out, map_index), json.dumps(stats) + "\n")
    Shard(grid, trajs).save(out / shard_name(map_index))  # the shard last: its presence marks the map done
    return stats


def dagger_shard(cfg: DaggerConfig, preset: DatasetPreset, source_seed: int, map_index: int, policy) -> dict:
    """Roll out, choose states, re-solve and write the shard of one map; returns its rollout statistics."""
    from railgun_policy.planners import actions_from_moves, pogema_costs, validate_solution

    if preset.mode == "lifelong":
        return lifelong_dagger_shard(cfg, preset, source_seed, map_index, policy)
    grid = map_for(preset, map_index, source_seed)
    rng = np.random.default_rng([cfg.seed, cfg.round, map_index])
    trajs: list[Trajectory] = []
    episodes = []
    for k, n, inst_seed in _episode_draws(cfg, preset, source_seed, map_index, grid, rng):
        starts, goals = sample_starts_goals(grid, n, np.random.default_rng(inst_seed))
        inst = Instance(grid, starts, goals, name=grid.name, seed=inst_seed)
        shield = k % 2 == 0
        pos = rollout(policy, inst, shield, inst_seed, cfg.max_steps)
        solved = bool((pos[-1] == goals).all())
        plan = _expert(inst, preset, inst_seed)
        if plan.status == "solved":
            ep = plan.paths
            idx = np.minimum(np.arange(len(pos)), len(ep) - 1)
            expert_to_go = _to_go(inst, ep[idx])
        else:  # no plan to compare with: the stall and oscillation counts alone
            expert_to_go = _to_go(inst, pos)
        score = trouble_scores(pos, goals, _to_go(inst, pos), expert_to_go)
        # states with every agent on its goal teach nothing; the first state is the source dataset's own
        useful = np.flatnonzero((pos[:-1] != goals[None]).any(axis=(1, 2)))
        useful = useful[useful > 0] if len(useful) > 1 else useful
        chosen = useful[choose_states(score[useful], cfg.states_per_episode, rng)] if len(useful) else useful
        for t in chosen.tolist():
            state = Instance(grid, pos[t].copy(), goals, name=grid.name, seed=inst_seed)
            sol = _expert(state, preset, inst_seed + t)
            lower = state.lower_bound_soc()
            if sol.status == "solved" and sol.paths.shape[0] - 1 <= preset.max_horizon:
                validate_solution(state, sol.paths)
                actions = actions_from_moves(sol.paths[:-1], sol.paths[1:]).astype(np.uint8)
                soc = int(pogema_costs(sol.paths, goals).sum())
                trajs.append(Trajectory(pos[t].copy(), goals.copy(), actions, True, soc, lower, float(sol.runtime), inst_seed + t))
            else:
                trajs.append(Trajectory(pos[t].copy(), goals.copy(), np.zeros((0, n), np.uint8), False, -1, lower,
                                        float(sol.runtime), inst_seed + t))
        episodes.append({"num_agents": n, "shield": shield, "solved": solved, "steps": int(len(pos) - 1),
                         "states": chosen.tolist(), "trouble": float(score.sum())})
    return _write_round_shard(cfg, grid, map_index, trajs, episodes)


_WORKER_POLICY: dict = {}


def _load_worker_policy(model: str | None, device: str | None) -> None:
    """Per-process set-up of a round's pool: one numba and one torch thread per worker process, the policy
    loaded once."""
    import numba
    import torch

    from railgun_policy.policy import RailgunPolicy

    numba.set_num_threads(1)
    torch.set_num_threads(1)
    _WORKER_POLICY["policy"] = RailgunPolicy.from_pretrained(model, device=device)


def _worker_shard(cfg: DaggerConfig, preset: DatasetPreset, source_seed: int, map_index: int) -> dict:
    return dagger_shard(cfg, preset, source_seed, map_index, _WORKER_POLICY["policy"])


def run_dagger(cfg: DaggerConfig, progress: bool = True, device: str | None = "cpu", workers: int = 1) -> dict:
    """Run (or finish) one DAgger round into ``cfg.out``; returns the manifest.

    ``workers`` > 1 runs maps in that many processes (each loads the policy once and runs numba and torch on
    one thread); every map's shard depends only on the round's settings and the map, so any count gives the same
    round (up to the rounding differences torch may show between thread counts)."""
    from tqdm.auto import tqdm

    from railgun_policy.policy import SHIPPED_WEIGHTS, RailgunPolicy

    from .dataset import split_maps

    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    source = Path(cfg.data)
    if not (source / SETTINGS_FILE).exists():
        raise DatasetError(f"{source} has no {SETTINGS_FILE}: not a dataset made by `railgun data generate`")
    src = json.loads((source / SETTINGS_FILE).read_text())
    if src.get("format") != "railgun-dataset-v1":
        raise DatasetError(f"{source}: DAgger needs an expert dataset as its source, found format {src.get('format')!r}")
    preset = DatasetPreset.from_json(src["preset"])
    model_dir = Path(cfg.model) if cfg.model is not None else SHIPPED_WEIGHTS
    policy = RailgunPolicy.from_pretrained(cfg.model, device=device)  # also checks the checkpoint before any work
    train_maps, _ = split_maps(preset.num_maps, cfg.val_fraction, 0)
    maps = [int(m) for m in train_maps][: cfg.max_maps]
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {"format": DAGGER_FORMAT, "round": cfg.round, "config": asdict(cfg),
                "model": {"path": str(model_dir), "sha256": file_sha256(model_dir / "model.safetensors")},
                "source": {"path": str(source), "preset": src["preset"], "seed": src["seed"]},
                "expert": src["expert"], "split": {"val_fraction": cfg.val_fraction, "split_seed": 0}}
    _check_settings(out, settings)
    for stale in out.glob(".map-*.tmp"):
        stale.unlink()
    todo = [m for m in maps if not (out / shard_name(m)).exists()]
    seed = int(src["seed"])
    t0 = time.perf_counter()
    with tqdm(total=len(maps), initial=len(maps) - len(todo), unit="map", desc=f"dagger round {cfg.round}",
              disable=not progress) as bar:
        if workers == 1 or len(todo) <= 1:
            for m in todo:
                dagger_shard(cfg, preset, seed, m, policy)
                bar.update(1)
        else:
            with worker_pool(workers, _load_worker_policy, (cfg.model, device)) as pool:
                for f in as_completed([pool.submit(_worker_shard, cfg, preset, seed, m) for m in todo]):
                    f.result()
                    bar.update(1)
    return write_dagger_manifest(out, settings, maps, elapsed=time.perf_counter() - t0)


def write_dagger_manifest(out: Path, settings: dict, maps: list[int], elapsed: float | None = None) -> dict:
    """Read every shard and its rollout statistics and write ``manifest.json`` (atomically)."""
    totals = {"instances": 0, "solved": 0, "samples": 0, "agent_samples": 0}
    rollouts = {"shielded": {"episodes": 0, "solved": 0}, "unshielded": {"episodes": 0, "solved": 0}}
    for m in maps:
        shard = Shard.load(out / shard_name(m))
        for t in shard.trajectories:
            totals["instances"] += 1
            totals["solved"] += int(t.solved)
            totals["samples"] += t.horizon
            totals["agent_samples"] += t.horizon * t.num_agents
        stats = json.loads(episodes_file(out, m).read_text())
        for ep in stats["episodes"]:
            r = rollouts["shielded" if ep["shield"] else "unshielded"]
            r["episodes"] += 1
            if "throughput" in ep:  # a lifelong round
                r["throughput"] = r.get("throughput", 0.0) + ep["throughput"]
            else:
                r["solved"] += int(ep["solved"])
    for r in rollouts.values():
        if "throughput" in r:
            r["throughput"] /= r["episodes"]
            r["CSR"] = None
        else:
            r["CSR"] = r["solved"] / r["episodes"] if r["episodes"] else None
    manifest = {**settings, "shards": [shard_name(m) for m in maps], "map_indices": maps, "totals": totals,
                "rollouts": rollouts}
    if elapsed is not None:
        manifest["last_run_seconds"] = elapsed
    atomic_write_text(out / MANIFEST_FILE, json.dumps(manifest, indent=2) + "\n")
    return manifest


# ------------------------------------------------------------------------------------------ command line


def add_arguments(ap) -> None:
    """Arguments of ``railgun data dagger``: the `DaggerConfig` fields', ``--device`` and ``--workers``."""
    add_settings_arguments(ap, DaggerConfig)
    ap.add_argument("--device", default="cpu", help="device of the policy's U-Net")
    ap.add_argument("--workers", type=int, default=1, help="worker processes (maps in parallel; same round for any count)")


def main(args) -> int:
    """``railgun data dagger``."""
    cfg = from_arguments(DaggerConfig, args)
    manifest = run_dagger(cfg, device=args.device, workers=args.workers)
    t, r = manifest["totals"], manifest["rollouts"]
    what = "throughput" if "throughput" in r["shielded"] else "CSR"
    print(f"{cfg.out}: round {cfg.round}, {t['solved']}/{t['instances']} states labelled, {t['samples']} samples; "
          f"rollout {what} shielded {r['shielded'].get(what)}, unshielded {r['unshielded'].get(what)}")
    return 0
