"""The algorithms of ``railgun eval``: name -> how one episode (or a batch of episodes) is run.

Every run follows POGEMA's episode rules: ``soft`` collisions, ``max_episode_steps`` from the instance,
``on_target="nothing"`` (MAPF: the episode ends after the first step with every agent on its goal) or
``"restart"`` (lifelong MAPF: the instance's ``goal_sequences``, always ``max_episode_steps`` steps).

Algorithms (`ALGORITHMS`):

- ``railgun-shield``: the U-Net policy, actions sampled from its softmax and passed through the CS-PIBT shield
  (`RailgunPolicy.act(shield=True)`); collision-free.
- ``railgun``: the same policy unshielded; conflicts are resolved by POGEMA's soft collision system, as in
  the RAILGUN paper.
- ``pibt``: PIBT with distance preferences, step-wise (`PIBTPolicy`), in both modes.
- ``pibt-aside``: the same with the shield's step-aside rule (pushed agents step off their pusher's way), to
  tell what the rule gives from what the learned preferences give.
- ``lacam``: LaCAM* planned once within ``lacam_time`` seconds, its paths replayed in the simulator (a
  solution longer than ``max_episode_steps`` is truncated there, as POGEMA scores it; no solution found:
  the agents wait). MAPF only: for lifelong MAPF it is not applicable and skipped.
- ``greedy``: each agent steps along its shortest path, ignoring the others (`GreedyPolicy`).

The learned policy runs many episodes in lock-step: at every step the features of all running episodes of
one padded map size are stacked and go through the U-Net in one forward pass (exactly what the U-Net
computes for each alone: it pads every map the same way), then each episode's own `RailgunPolicy.act`
turns its slice of the logits into actions. An episode's ``runtime`` is its own work (action choice, shield,
simulator step) plus an equal share of its batches' feature building and forward passes.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from railgun_env import Instance, Simulator

from ..policy import ACTION_MODES, SYMMETRY_ENSEMBLES, resolve_act_settings

ALGORITHMS = ("railgun-shield", "railgun", "pibt", "pibt-aside", "lacam", "greedy", "ppo-decentralized")
LEARNED = ("railgun-shield", "railgun")
MAPF_ONLY = ("lacam",)

PRECISIONS = ("bf16", "fp32")

MAPF_KEYS = ("CSR", "ISR", "SoC", "makespan", "ep_length")
LMAPF_KEYS = ("avg_throughput",)


class AlgorithmError(ValueError):
    """An unknown algorithm name or an algorithm that cannot run under the asked rules."""


@dataclass(frozen=True)
class AlgoConfig:
    """Settings shared by all algorithms of one evaluation.

    ``checkpoint``: folder of a policy checkpoint for the learned algorithms (None: the shipped weights);
    ``lacam_time``: LaCAM's planning time limit per instance in seconds; ``seed``: algorithm seed (mixed with
    the instance's identity, so every episode has its own reproducible stream); ``batch_size``: episodes per
    U-Net forward pass; ``action_mode``: how the learned policy picks actions, ``"sample"`` (from its softmax; the
    shield's preference order sampled without replacement) or ``"argmax"`` (most likely action; preferences sorted
    by probability); ``temperature``: softmax temperature of the learned policy; ``patience``: the shield's progress
    fallback (0: off); ``distance_weight``, ``swap_pause``, ``step_aside``: the shield's distance bias, swap pause
    and step-aside rule (see
    `RailgunPolicy.act`); None: `RailgunPolicy.act`'s defaults (`railgun_policy.policy.resolve_act_settings`);
    ``swap``: the shield's corridor swap rule; ``precision``: the U-Net's
    arithmetic, ``"bf16"`` (bfloat16 autocast with channels-last tensors: 2-3x faster on CPUs with AMX / AVX-512
    BF16, logits rounded to bfloat16) or ``"fp32"``; ``device``: torch device of the policy in the workers
    (None: CUDA when available, else CPU); ``ppo_model``: the SB3 zip of ``ppo-decentralized``
    (`railgun_policy.rl.decentralized`); ``symmetries``: the learned policy's test-time symmetry ensemble (1: off,
    4 or 8; `railgun_policy.policy.RailgunPolicy`).
    """

    checkpoint: str | None = None
    lacam_time: float = 0.5
    seed: int = 0
    batch_size: int = 16
    action_mode: str | None = None
    temperature: float | None = None
    patience: int | None = None
    swap: bool = True
    distance_weight: float | None = None
    swap_pause: int | None = None
    step_aside: bool | None = None
    precision: str = "bf16"
    device: str | None = None
    ppo_model: str | None = None
    symmetries: int = 1

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise AlgorithmError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.action_mode is not None and self.action_mode not in ACTION_MODES:  # (named as the config names it)
            raise AlgorithmError(f"action_mode must be one of {ACTION_MODES}, got {self.action_mode!r}")
        try:  # the policy's own checks of its other settings (their errors name the setting)
            resolve_act_settings(True, **self.act_settings())
        except ValueError as exc:
            raise AlgorithmError(str(exc)) from None
        if self.lacam_time <= 0:
            raise AlgorithmError(f"lacam_time must be > 0, got {self.lacam_time}")
        if self.batch_size < 1:
            raise AlgorithmError(f"batch_size must be >= 1, got {self.batch_size}")
        if self.symmetries not in SYMMETRY_ENSEMBLES:
            raise AlgorithmError(f"symmetries must be one of {SYMMETRY_ENSEMBLES}, got {self.symmetries!r}")

    def act_settings(self) -> dict:
        """The learned policy's `RailgunPolicy.act` settings of this config (None: the policy's default)."""
        return {"mode": self.action_mode, "temperature": self.temperature, "patience": self.patience,
                "distance_weight": self.distance_weight, "swap_pause": self.swap_pause, "step_aside": self.step_aside}


def check_algorithms(names: Iterable[str]) -> list[str]:
    """The names, validated against `ALGORITHMS` (`AlgorithmError` naming the unknown one)."""
    out = []
    for name in names:
        name = name.strip()
        if not name:
            continue
        if name not in ALGORITHMS:
            raise AlgorithmError(f"unknown algorithm {name!r}; choose from {', '.join(ALGORITHMS)}")
        if name not in out:
            out.append(name)
    if not out:
        raise AlgorithmError("no algorithm given")
    return out


def on_target_of(instance: Instance) -> str:
    """POGEMA's rule for an instance: ``"restart"`` when it carries goal sequences, else ``"nothing"``."""
    return "restart" if instance.goal_sequences is not None else "nothing"


def episode_seed(instance: Instance, seed: int) -> int:
    """A reproducible 63-bit seed of (algorithm seed, map name, agent count, instance seed)."""
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(instance.map_name.encode()), instance.num_agents,
                                 int(instance.seed) & 0xFFFFFFFF])
    return int(ss.generate_state(2, dtype=np.uint64)[0] >> np.uint64(1))


def make_simulator(instance: Instance) -> Simulator:
    """The simulator under POGEMA's rules for this instance (soft collisions, its steps and on_target)."""
    return Simulator(instance, collision_system="soft", on_target=on_target_of(instance),
                     max_episode_steps=instance.max_episode_steps)


def record(instance: Instance, algorithm: str, mode: str, sim: Simulator, runtime: float, **extra) -> dict:
    """One result line: the instance's identity, POGEMA's metric keys of the finished episode, collision
    counts, ``runtime`` (seconds per episode), ``algorithm``, ``set``, ``mode`` and ``max_episode_steps``."""
    m = sim.metrics()
    rec = {"algorithm": algorithm, "mode": mode, "set": instance.set_name, "map_name": instance.map_name,
           "num_agents": instance.num_agents, "seed": int(instance.seed), "max_episode_steps": sim.max_episode_steps}
    keys = LMAPF_KEYS if sim.on_target == "restart" else MAPF_KEYS
    rec.update({k: m[k] for k in keys})
    rec.update(a_collisions=int(m["a_collisions"]), o_collisions=int(m["o_collisions"]), runtime=float(runtime),
               steps=int(sim.t))
    rec.update(extra)
    return rec


# ------------------------------------------------------------------------------------------ classical runs


def run_stepwise(instance: Instance, policy, algorithm: str, mode: str, seed: int = 0) -> dict:
    """One episode of a step-wise policy (``policy.act(sim) -> (N,)``, ``policy.reset(seed)``)."""
    sim = make_simulator(instance)
    t0 = time.perf_counter()
    policy.reset(seed=episode_seed(instance, seed))
    while not sim.done:
        sim.step(policy.act(sim))
    return record(instance, algorithm, mode, sim, time.perf_counter() - t0)


def run_lacam(instance: Instance, mode: str, time_limit: float, seed: int = 0) -> dict:
    """LaCAM* within ``time_limit`` s; its paths (or waiting, if none was found) replayed in the simulator."""
    from ..planners.lacam import LaCAM
    from ..planners.pibt import actions_from_moves

    if on_target_of(instance) != "nothing":
        raise AlgorithmError("lacam is a one-shot MAPF planner; it does not run lifelong (restart) instances")
    t0 = time.perf_counter()
    sol = LaCAM().plan(instance, time_limit=time_limit, seed=episode_seed(instance, seed))
    runtime = time.perf_counter() - t0
    sim = make_simulator(instance)
    if sol.solved:
        paths = sol.paths
        for t in range(len(paths) - 1):
            if sim.done:
                break
            sim.step(actions_from_moves(paths[t], paths[t + 1]))
    while not sim.done:  # no solution, or one shorter than the episode that left agents off their goals
        sim.step(np.zeros(instance.num_agents, dtype=np.int64))
    return record(instance, "lacam", mode, sim, runtime, status=sol.status)


def run_classical(instance: Instance, algorithm: str, mode: str, config: AlgoConfig) -> dict:
    """One episode of ``pibt``, ``pibt-aside``, ``greedy``, ``lacam`` or ``ppo-decentralized``."""
    if algorithm == "lacam":
        return run_lacam(instance, mode, config.lacam_time, config.seed)
    if algorithm in ("pibt", "pibt-aside"):
        from ..planners.pibt import PIBTPolicy

        policy = PIBTPolicy(config.seed, aside=algorithm == "pibt-aside")
        return run_stepwise(instance, policy, algorithm, mode, config.seed)
    if algorithm == "greedy":
        from railgun_env.baselines import GreedyPolicy

        return run_stepwise(instance, GreedyPolicy(config.seed), algorithm, mode, config.seed)
    if algorithm == "ppo-decentralized":
        if config.ppo_model is None:
            raise AlgorithmError("ppo-decentralized needs --ppo-model PATH.zip (train one with railgun train-decentralized)")
        from ..rl.decentralized import DecentralizedPPOPolicy

        return run_stepwise(instance, DecentralizedPPOPolicy(config.ppo_model, seed=config.seed), algorithm, mode,
                            config.seed)
    raise AlgorithmError(f"{algorithm!r} is not a classical algorithm")


# ------------------------------------------------------------------------------------------ learned runs


def load_policy(checkpoint: str | None, device: str | None = "cpu", precision: str = "fp32", symmetries: int = 1):
    """`RailgunPolicy.from_pretrained(checkpoint)` (None: the shipped weights) on ``device`` (None: CUDA if
    available), running the U-Net at ``precision`` with the test-time ensemble of ``symmetries``."""
    from ..policy import CheckpointError, RailgunPolicy

    try:
        return RailgunPolicy.from_pretrained(checkpoint, device=device, precision=precision, symmetries=symmetries)
    except CheckpointError as exc:
        raise AlgorithmError(f"the learned algorithms need a policy checkpoint: {exc}") from None


def run_learned(instances: list[Instance], policy, algorithm: str, mode: str, config: AlgoConfig) -> list[dict]:
    """Episodes of ``railgun-shield`` / ``railgun`` for ``instances``, ``config.batch_size`` at a time in
    lock-step (finished episodes are replaced by waiting ones). Returns one record per instance, in order."""
    from ..policy import padded_shape

    if algorithm not in LEARNED:
        raise AlgorithmError(f"{algorithm!r} is not a learned algorithm")
    shield = algorithm == "railgun-shield"
    multiple = policy.model.config.multiple
    pending = list(enumerate(instances))[::-1]
    slots: list[dict] = []
    out: list[dict | None] = [None] * len(instances)
    batch = max(1, int(config.batch_size))
    while pending or slots:
        while pending and len(slots) < batch:
            i, inst = pending.pop()
            view = policy.fork(seed=episode_seed(inst, config.seed))
            slots.append({"i": i, "inst": inst, "sim": make_simulator(inst), "view": view, "time": 0.0})
        groups: dict[tuple[int, int], list[dict]] = {}
        for ep in slots:
            groups.setdefault(padded_shape(ep["inst"].grid.shape, multiple), []).append(ep)
        for eps in groups.values():
            t0 = time.perf_counter()
            logits = policy.logits([ep["sim"] for ep in eps])
            share = (time.perf_counter() - t0) / len(eps)
            for ep, lg in zip(eps, logits):
                t0 = time.perf_counter()
                actions = ep["view"].act(ep["sim"], shield=shield, logits=lg, swap=config.swap, **config.act_settings())
                ep["sim"].step(actions)
                ep["time"] += time.perf_counter() - t0 + share
        still = []
        for ep in slots:
            if ep["sim"].done:
                out[ep["i"]] = record(ep["inst"], algorithm, mode, ep["sim"], ep["time"])
            else:
                still.append(ep)
        slots = still
    return out  # type: ignore[return-value]

