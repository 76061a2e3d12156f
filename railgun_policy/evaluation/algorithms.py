"""The algorithms of ``railgun eval`` and ``railgun solve`` (one registry, `ALGORITHMS`), their settings
(`AlgoConfig`) and how one episode (or a batch of episodes) of each is run.

Every run follows POGEMA's episode rules: ``soft`` collisions, ``max_episode_steps`` from the instance,
``on_target="nothing"`` (MAPF: the episode ends after the first step with every agent on its goal) or
``"restart"`` (lifelong MAPF: the instance's ``goal_sequences``, always ``max_episode_steps`` steps).

Algorithms (`ALGORITHMS`):

- ``railgun-shield``: the U-Net policy, actions sampled from its softmax and passed through the CS-PIBT shield
  (`railgun_policy.settings.ShieldConfig`); collision-free.
- ``railgun``: the same policy unshielded; conflicts are resolved by POGEMA's soft collision system, as in
  the RAILGUN paper.
- ``pibt``: PIBT with distance preferences, step-wise (`PIBTPolicy`), in both modes.
- ``pibt-aside``: the same with the shield's step-aside rule (pushed agents step off their pusher's way), to
  tell what the rule gives from what the learned preferences give.
- ``pibt-priced``: ``pibt-aside`` whose move orders come from the shield's push prices (``push_cost``,
  ``push_radius`` of the shield settings; `railgun_policy.planners.push_cost`) instead of distances: the shield's
  routing without the U-Net, to tell what the prices give from what the policy gives. MAPF; needs push_cost > 0.
- ``lacam``: LaCAM* planned once within ``lacam_time`` seconds, its paths replayed in the simulator (a
  solution longer than ``max_episode_steps`` is truncated there, as POGEMA scores it; no solution found:
  the agents wait). MAPF only: for lifelong MAPF it is not applicable and skipped.
- ``railgun-lacam``: LaCAM* whose configuration generator takes the U-Net's preference orders
  (`railgun_policy.guide.railgun_lacam`), planned once within ``lacam_time`` seconds and replayed like ``lacam``;
  MAPF only.
- ``lacam-lifelong``: the lifelong teacher, LaCAM re-planned every k steps toward the current goals
  (`railgun_policy.planners.lifelong.LifelongLaCAM`, settings `railgun_policy.settings.LifelongLaCAMConfig`);
  collision-free, in both modes.
- ``pibt-lns``: rolling-horizon planning, a PIBT window refined by windowed LNS and re-planned every step
  (`railgun_policy.planners.lifelong.WindowLNS`, settings `railgun_policy.settings.WindowLNSConfig`);
  collision-free, in both modes (built for lifelong runs).
- ``railgun-lns``: ``pibt-lns`` whose plans are proposed by the U-Net: the warm start's extension step comes
  from PIBT on the policy's preference orders (`railgun_policy.guide.PolicyGuide` toward the current goals, one
  U-Net pass per step) before LNS refines the window; same settings as ``pibt-lns`` plus the checkpoint's.
- ``greedy``: each agent steps along its shortest path, ignoring the others (`GreedyPolicy`).

The learned policy runs many episodes in lock-step: at every step the features of all running episodes of
one padded map size are stacked and go through the U-Net in one forward pass (exactly what the U-Net
computes for each alone: it pads every map the same way), then each episode's own `RailgunPolicy.act`
turns its slice of the logits into actions. An episode's ``runtime`` is its own work (action choice, shield,
simulator step) plus an equal share of its batches' feature building and forward passes.
"""

from __future__ import annotations

import dataclasses
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from railgun_env import Instance, Simulator

from ..policy import PRECISIONS, SYMMETRY_ENSEMBLES, resolve_precision
from ..settings import LifelongLaCAMConfig, SamplingConfig, ShieldConfig, WindowLNSConfig, check_choices, setting

ALGORITHMS = ("railgun-shield", "railgun", "pibt", "pibt-aside", "pibt-priced", "lacam", "railgun-lacam", "lacam-lifelong", "pibt-lns",
              "railgun-lns", "greedy", "ppo-decentralized")
LEARNED = ("railgun-shield", "railgun")
"""Step-wise learned policies: episodes batched in lock-step (`run_learned`)."""
GUIDED = ("railgun-lacam", "railgun-lns")
"""Planners guided by the policy, one instance at a time (`run_guided`)."""
RESCUE_FIELDS = ("rescue_patience", "rescue_deadline", "rescue_fit", "rescue_nodes", "rescue_refine_turns",
                 "rescue_max_agents")
"""The `ShieldConfig` fields of the rescue plans, which the shield and pibt-lns / railgun-lns share."""
NEEDS_POLICY = LEARNED + GUIDED
"""The algorithms that load the policy checkpoint."""
MAPF_ONLY = ("lacam", "railgun-lacam")

MAPF_KEYS = ("CSR", "ISR", "SoC", "makespan", "ep_length")
LMAPF_KEYS = ("avg_throughput",)

PathsHook = Callable[[Instance, dict, "np.ndarray | None"], None]
"""Called after each episode with ``(instance, record, paths)``: the agents' positions ``(T+1, N, 2)`` (LaCAM:
its solution, None when it found none)."""


class AlgorithmError(ValueError):
    """An unknown algorithm name, a setting out of range, or an algorithm that cannot run under the asked rules."""


@dataclass(frozen=True)
class AlgoConfig:
    """Settings shared by all algorithms of one run (``railgun eval`` or ``railgun solve``).

    The learned algorithms use ``shield`` (``railgun-shield`` only) and ``sampling``; the stored settings of a
    run (`run_settings`) are the `dataclasses.asdict` of the parts that change its results.
    """

    checkpoint: str | None = setting(None, "policy checkpoint folder of the learned algorithms, or 'shipped' / "
                                     "'shipped-lifelong' (default: the shipped weights; lifelong runs: the shipped "
                                     "lifelong model)")
    ppo_model: str | None = setting(None,
        "SB3 zip of the ppo-decentralized agent; PPO.load unpickles it, so a crafted file can run code: load only "
        "files you trust")
    lacam_time: float = setting(0.5, "lacam's and railgun-lacam's planning time limit per instance, s",
                                flags=("--time-limit",))
    seed: int = setting(0,
        "algorithm seed, mixed with the instance's identity so every episode has its own reproducible stream "
        "(`episode_seed`)")
    batch_size: int = setting(16, "episodes per U-Net forward pass")
    precision: str = setting("auto",
        "U-Net arithmetic: bf16 (bfloat16 autocast, channels-last; faster on CPUs with AMX / AVX-512 BF16 and "
        "on GPUs, far slower on other CPUs; logits rounded to bfloat16), fp32, or auto: bf16 where the device "
        "computes it natively, else fp32 (result lines store the resolved one)", choices=PRECISIONS)
    device: str | None = setting(None, "torch device of the policy in the workers (default: cuda if available, "
                                 "else cpu)")
    symmetries: int = setting(1,
        "learned policy: average its log-probabilities over this many symmetries of the square (a test-time "
        "ensemble; 1: off)", choices=SYMMETRY_ENSEMBLES)
    sampling: SamplingConfig = SamplingConfig()
    shield: ShieldConfig = ShieldConfig()
    lifelong: LifelongLaCAMConfig = LifelongLaCAMConfig()
    window_lns: WindowLNSConfig = WindowLNSConfig()

    def __post_init__(self) -> None:
        check_choices(self, AlgorithmError)
        if not self.lacam_time > 0:
            raise AlgorithmError(f"lacam_time must be > 0, got {self.lacam_time}")
        if self.batch_size < 1:
            raise AlgorithmError(f"batch_size must be >= 1, got {self.batch_size}")
        if not isinstance(self.sampling, SamplingConfig) or not isinstance(self.shield, ShieldConfig):
            raise AlgorithmError("sampling and shield must be a SamplingConfig and a ShieldConfig")
        if not isinstance(self.lifelong, LifelongLaCAMConfig):
            raise AlgorithmError("lifelong must be a LifelongLaCAMConfig")
        if not isinstance(self.window_lns, WindowLNSConfig):
            raise AlgorithmError("window_lns must be a WindowLNSConfig")

    def resolved_precision(self) -> str:
        """``precision`` with ``"auto"`` resolved for ``device`` on this machine (`resolve_precision`)."""
        return resolve_precision(self.precision, self.device)

    def shield_in(self, mode: str = "mapf") -> ShieldConfig:
        """``shield`` with its per-run defaults resolved for ``mode`` (``"lmapf"``: lifelong; `ShieldConfig.resolved`)."""
        return self.shield.resolved(lifelong=mode == "lmapf")

    def shield_of(self, algorithm: str, mode: str = "mapf") -> ShieldConfig | None:
        """The resolved shield ``algorithm`` runs with in ``mode`` (None: unshielded)."""
        return self.shield_in(mode) if algorithm == "railgun-shield" else None

    def sampling_of(self, algorithm: str, mode: str) -> SamplingConfig:
        """The resolved `SamplingConfig` of a learned ``algorithm`` in ``mode`` (``"lmapf"``: lifelong defaults)."""
        return self.sampling.resolved(self.shield_of(algorithm) is not None, lifelong=mode == "lmapf")

    def run_settings(self, algorithm: str, mode: str = "mapf") -> dict:
        """The settings that change ``algorithm``'s results, stored in each of its records: ``algo_seed``;
        learned: ``checkpoint`` (``"shipped"`` for the packaged weights), ``precision``, the resolved
        `SamplingConfig` fields, ``symmetries`` (when not 1) and, shielded, the `ShieldConfig` fields;
        ``lacam_time`` (lacam, railgun-lacam; railgun-lacam also ``checkpoint``, ``precision``, ``symmetries``
        when not 1); the `LifelongLaCAMConfig` fields (lacam-lifelong); the `WindowLNSConfig` fields (pibt-lns,
        railgun-lns, which also stores ``checkpoint``, ``precision``, ``symmetries`` as railgun-lacam) and, in
        one-shot MAPF, the rescue settings (`RESCUE_FIELDS`);
        ``ppo_model`` (ppo-decentralized). ``mode`` resolves the learned algorithms' sampling defaults
        (`sampling_of`)."""
        out: dict = {"algo_seed": self.seed}
        if algorithm in GUIDED:
            out["checkpoint"] = _checkpoint_label(self.checkpoint)
            out["precision"] = self.resolved_precision()
            if self.symmetries != 1:
                out["symmetries"] = self.symmetries
        if algorithm in LEARNED:
            shield = self.shield_of(algorithm, mode)
            out["checkpoint"] = _checkpoint_label(self.checkpoint)
            out["precision"] = self.resolved_precision()
            out.update(dataclasses.asdict(self.sampling_of(algorithm, mode)))
            if self.symmetries != 1:  # (not stored when off, so folders from before the option stay comparable)
                out["symmetries"] = self.symmetries
            if shield is not None:
                out.update(dataclasses.asdict(shield))
                if shield.push_cost == 0:  # off: not stored, so folders from before push prices stay comparable
                    del out["push_cost"], out["push_radius"]
                if shield.team_patience == 0:  # (likewise: folders from before the team handoff)
                    del out["team_patience"]
                for k in RESCUE_FIELDS:  # stored as `rescue_settings` says (likewise: older folders)
                    del out[k]
                out.update(rescue_settings(shield))
        if algorithm == "pibt-priced":
            priced = self.shield_in(mode)
            out.update(push_cost=priced.push_cost, push_radius=priced.push_radius)
        if algorithm in MAPF_ONLY:
            out["lacam_time"] = self.lacam_time
        if algorithm == "lacam-lifelong":
            out.update(dataclasses.asdict(self.lifelong))
        if algorithm in ("pibt-lns", "railgun-lns"):
            out.update(dataclasses.asdict(self.window_lns))
            out.update(rescue_settings(self.shield_in(mode)))  # (none in lifelong runs, which have no rescues)
        if algorithm == "ppo-decentralized":
            out["ppo_model"] = str(Path(self.ppo_model).resolve()) if self.ppo_model else None
        return out


def rescue_settings(shield: ShieldConfig) -> dict:
    """The rescue settings (`RESCUE_FIELDS`) a result line stores for a resolved ``shield``: none when rescues are
    off, and neither a deadline of 0 nor a fit that is off, so that folders from before these options stay
    comparable."""
    if shield.rescue_patience == 0:
        return {}
    off = {"rescue_deadline": shield.rescue_deadline == 0, "rescue_fit": not shield.rescue_fit}
    return {k: getattr(shield, k) for k in RESCUE_FIELDS if not off.get(k, False)}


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
    """One result record (`railgun_policy.evaluation.results`): the instance's identity, POGEMA's metric keys
    of the finished episode, collision counts, ``runtime`` (seconds per episode), ``algorithm``, ``set``,
    ``mode``, ``max_episode_steps`` and ``steps``; under MAPF rules also ``status`` (``"solved"`` when every
    agent arrived, else ``"timeout"``, unless ``extra`` says otherwise)."""
    m = sim.metrics()
    rec = {"algorithm": algorithm, "mode": mode, "set": instance.set_name, "map_name": instance.map_name,
           "num_agents": instance.num_agents, "seed": int(instance.seed), "max_episode_steps": sim.max_episode_steps}
    mapf = sim.on_target != "restart"
    rec.update({k: m[k] for k in (MAPF_KEYS if mapf else LMAPF_KEYS)})
    rec.update(a_collisions=int(m["a_collisions"]), o_collisions=int(m["o_collisions"]), runtime=float(runtime),
               steps=int(sim.t))
    if mapf:
        rec["status"] = "solved" if m["CSR"] == 1.0 else "timeout"
    rec.update(extra)
    return rec


# ------------------------------------------------------------------------------------------ classical runs


def run_stepwise(instance: Instance, policy, algorithm: str, mode: str, seed: int = 0,
                 on_paths: PathsHook | None = None) -> dict:
    """One episode of a step-wise policy (``policy.act(sim) -> (N,)``, ``policy.reset(seed)``)."""
    sim = make_simulator(instance)
    traj = [sim.positions] if on_paths is not None else None
    t0 = time.perf_counter()
    policy.reset(seed=episode_seed(instance, seed))
    while not sim.done:
        sim.step(policy.act(sim))
        if traj is not None:
            traj.append(sim.positions)
    rec = record(instance, algorithm, mode, sim, time.perf_counter() - t0)
    if on_paths is not None:
        on_paths(instance, rec, np.stack(traj))
    return rec


def run_lacam(instance: Instance, mode: str, time_limit: float, seed: int = 0, planner=None,
              node_limit: int | None = None, on_paths: PathsHook | None = None, policy=None) -> dict:
    """LaCAM* (``planner``, default `LaCAM()`) within ``time_limit`` s and ``node_limit`` high-level nodes, or
    ``railgun-lacam`` when a ``policy`` guides it (`railgun_policy.guide.railgun_lacam`); its paths (or waiting,
    if none was found) replayed in the simulator. Beside the episode's metrics the record has the planner's
    ``status``, ``time_to_first_solution``, ``first_soc`` (the first solution's SoC), ``nodes``, the solution's
    own ``solution_soc`` / ``solution_makespan`` (None without one; longer than the episode when the replay
    truncated it) and, guided, ``guide_calls`` and ``guide_time`` (s)."""
    from ..planners.lacam import LaCAM
    from ..planners.pibt import actions_from_moves

    algorithm = "lacam" if policy is None else "railgun-lacam"
    if on_target_of(instance) != "nothing":
        raise AlgorithmError(f"{algorithm} is a one-shot MAPF planner; it does not run lifelong (restart) instances")
    t0 = time.perf_counter()
    if policy is None:
        sol = (planner or LaCAM()).plan(instance, time_limit=time_limit, seed=episode_seed(instance, seed),
                                        node_limit=node_limit)
    else:
        from ..guide import railgun_lacam

        sol = railgun_lacam(policy, instance, time_limit=time_limit, seed=episode_seed(instance, seed),
                            node_limit=node_limit)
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
    guide = {k: sol.info[k] for k in ("guide_calls", "guide_time") if k in sol.info}
    rec = record(instance, algorithm, mode, sim, runtime, status=sol.status, time_to_first_solution=sol.time_to_first_solution,
                 first_soc=sol.first_soc, solution_soc=sol.soc if sol.solved else None,
                 solution_makespan=sol.makespan if sol.solved else None, nodes=sol.nodes, **guide)
    if on_paths is not None:
        on_paths(instance, rec, sol.paths if sol.solved else None)
    return rec


def run_classical(instance: Instance, algorithm: str, mode: str, config: AlgoConfig,
                  on_paths: PathsHook | None = None) -> dict:
    """One episode of ``pibt``, ``pibt-aside``, ``pibt-priced``, ``greedy``, ``lacam``, ``lacam-lifelong``, ``pibt-lns`` or
    ``ppo-decentralized``."""
    if algorithm == "lacam":
        return run_lacam(instance, mode, config.lacam_time, config.seed, on_paths=on_paths)
    if algorithm in ("pibt", "pibt-aside", "pibt-priced"):
        from ..planners.pibt import PIBTPolicy

        priced = algorithm == "pibt-priced"
        shield = config.shield_in(mode)
        if priced and shield.push_cost <= 0:
            raise AlgorithmError("pibt-priced needs push prices: pass --push-cost > 0")
        policy = PIBTPolicy(config.seed, aside=algorithm != "pibt", push_cost=shield.push_cost if priced else 0.0,
                            push_radius=shield.push_radius)
        return run_stepwise(instance, policy, algorithm, mode, config.seed, on_paths)
    if algorithm == "lacam-lifelong":
        from ..planners.lifelong import LifelongLaCAM

        return run_stepwise(instance, LifelongLaCAM(**dataclasses.asdict(config.lifelong), seed=config.seed), algorithm,
                            mode, config.seed,
                            on_paths)
    if algorithm == "pibt-lns":
        planner = window_lns(config, mode)
        return _with_rescues(run_stepwise(instance, planner, algorithm, mode, config.seed, on_paths), planner)
    if algorithm == "greedy":
        from railgun_env.baselines import GreedyPolicy

        return run_stepwise(instance, GreedyPolicy(config.seed), algorithm, mode, config.seed, on_paths)
    if algorithm == "ppo-decentralized":
        if config.ppo_model is None:
            raise AlgorithmError("ppo-decentralized needs --ppo-model PATH.zip (train one with railgun train-decentralized)")
        from ..rl.decentralized import DecentralizedPPOPolicy

        return run_stepwise(instance, DecentralizedPPOPolicy(config.ppo_model, seed=config.seed), algorithm, mode,
                            config.seed, on_paths)
    raise AlgorithmError(f"{algorithm!r} is not a classical algorithm")


def window_lns(config: AlgoConfig, mode: str, guide=None):
    """``pibt-lns`` (or with a ``guide`` ``railgun-lns``): `WindowLNS` with ``config.window_lns`` and the rescue
    settings of the shield resolved for ``mode`` (rescue plans in one-shot MAPF only, as the shield's)."""
    from ..planners.lifelong import WindowLNS

    shield = config.shield_in(mode)
    return WindowLNS(**config.window_lns.policy_arguments(), seed=config.seed, guide=guide,
                     rescue_patience=shield.rescue_patience, rescue_deadline=shield.rescue_deadline,
                     rescue_fit=shield.rescue_fit, rescue_nodes=shield.rescue_nodes,
                     rescue_refine_turns=shield.rescue_refine_turns, rescue_max_agents=shield.rescue_max_agents)


def _with_rescues(rec: dict, planner) -> dict:
    """``rec`` with the rescue counts of a `WindowLNS` episode (``rescues``, ``rescue_steps``) when it could rescue
    (one-shot MAPF with ``rescue_patience`` > 0), as the shield's records have them."""
    if planner.rescue_patience > 0 and rec["mode"] == "mapf":
        rec.update(rescues=planner.stats["rescues"], rescue_steps=planner.stats["rescue_steps"])
    return rec


def run_guided(instance: Instance, algorithm: str, mode: str, config: AlgoConfig, policy,
               on_paths: PathsHook | None = None) -> dict:
    """One episode of a planner guided by ``policy``: ``railgun-lacam`` (`run_lacam`) or ``railgun-lns``
    (`WindowLNS` with the policy's `PolicyGuide`; its record adds ``guide_calls`` and ``guide_time``, s, and in
    one-shot MAPF the rescue counts)."""
    if algorithm == "railgun-lacam":
        return run_lacam(instance, mode, config.lacam_time, config.seed, on_paths=on_paths, policy=policy)
    if algorithm != "railgun-lns":
        raise AlgorithmError(f"{algorithm!r} is not a guided planner")
    from ..guide import PolicyGuide

    planner = window_lns(config, mode, PolicyGuide(policy, instance))
    rec = _with_rescues(run_stepwise(instance, planner, algorithm, mode, config.seed, on_paths), planner)
    rec.update(guide_calls=planner.stats["guide_calls"], guide_time=planner.stats["guide_time"])
    return rec


# ------------------------------------------------------------------------------------------ learned runs


def _checkpoint_label(checkpoint: str | None) -> str:
    from ..policy import checkpoint_label  # (the learned algorithms' settings only: they load torch anyway)

    return checkpoint_label(checkpoint)


def load_policy(checkpoint: str | None, device: str | None = "cpu", precision: str = "fp32", symmetries: int = 1):
    """`RailgunPolicy.from_pretrained(checkpoint)` (None: the shipped weights) on ``device`` (None: CUDA if
    available), running the U-Net at ``precision`` with the test-time ensemble of ``symmetries``."""
    from ..policy import CheckpointError, RailgunPolicy

    try:
        return RailgunPolicy.from_pretrained(checkpoint, device=device, precision=precision, symmetries=symmetries)
    except CheckpointError as exc:
        raise AlgorithmError(f"the learned algorithms need a policy checkpoint: {exc}") from None


def run_learned(instances: list[Instance], policy, algorithm: str, mode: str, config: AlgoConfig,
                on_paths: PathsHook | None = None) -> list[dict]:
    """Episodes of ``railgun-shield`` / ``railgun`` for ``instances``, ``config.batch_size`` at a time in
    lock-step (`railgun_policy.lockstep.run_lockstep`; finished episodes are replaced by waiting ones). Returns one
    record per instance, in order."""
    from ..lockstep import RunningEpisode, run_lockstep

    if algorithm not in LEARNED:
        raise AlgorithmError(f"{algorithm!r} is not a learned algorithm")
    shield = config.shield_of(algorithm, mode)
    sampling = config.sampling_of(algorithm, mode)
    waiting = (RunningEpisode(i, make_simulator(inst), policy.episode(shield=shield, sampling=sampling,
                                                                      seed=episode_seed(inst, config.seed)),
                              record=on_paths is not None)
               for i, inst in enumerate(instances))
    out: list[dict | None] = [None] * len(instances)
    for ep in run_lockstep(policy, waiting, config.batch_size):
        inst = instances[ep.key]
        out[ep.key] = rec = record(inst, algorithm, mode, ep.sim, ep.seconds)
        if shield is not None and shield.rescue_patience > 0:  # how much of the episode the rescue plans moved
            rec.update(rescues=ep.episode.rescues, rescue_steps=ep.episode.rescue_steps)
        if on_paths is not None:
            on_paths(inst, rec, ep.trajectory())
    return out  # type: ignore[return-value]
