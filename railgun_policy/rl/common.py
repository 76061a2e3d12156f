"""What the two PPO trainers (`finetune`, `decentralized`) share: the settings of a PPO run on generated
instances (`PPOConfig`) and their command-line flags, the training instance-seed streams and the training
callback (episode statistics, a wall-clock stop, a progress bar)."""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from typing import Callable, TypeVar

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from ..settings import add_arguments, check_choices, from_arguments, setting
from .sb3_policy import RLConfigError

SEED_STRIDE = 100_000
"""Instance seeds per training env: env ``i`` plays ``train_instance_seed(s, i)``, ``+ 1``, ... ``+ SEED_STRIDE - 1``."""
TRAIN_SEED_BASE = 1_000_000
"""Training instance seeds start here; seeds below are held out for evaluation."""
MAX_TRAIN_ENVS = 64
"""At most this many training envs (env copies) per run."""


def train_instance_seed(seed: int, index: int) -> int:
    """First instance seed of training env ``index`` (< 64) of a run with seed ``seed``: 10**6 + (64 s + i) 10**5."""
    if not 0 <= index < MAX_TRAIN_ENVS:
        raise RLConfigError(f"at most {MAX_TRAIN_ENVS} training envs, got env index {index}")
    return TRAIN_SEED_BASE + (int(seed) * MAX_TRAIN_ENVS + index) * SEED_STRIDE


class TrainingProgress(BaseCallback):
    """Collects the episodes' ``returns`` (the monitor's ``info["episode"]["r"]``) and MAPF ``csr``
    (``info["metrics"]["CSR"]`` of every ``csr_stride``-th env slot: the decentralized trainer has one slot per
    agent), stops after ``max_seconds`` of wall-clock time (None: never), shows a tqdm bar of ``total`` steps
    when ``progress``; ``seconds``: the training time."""

    def __init__(self, total: int, max_seconds: float | None, progress: bool, desc: str, csr_stride: int = 1) -> None:
        super().__init__()
        self.total, self.max_seconds, self.progress, self.desc = total, max_seconds, progress, desc
        self.csr_stride = int(csr_stride)
        self.returns: list[float] = []
        self.csr: list[float] = []
        self.seconds = 0.0
        self.bar = None

    def _on_training_start(self) -> None:
        self.t0 = time.perf_counter()
        if self.progress:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.total, unit="step", desc=self.desc, mininterval=2.0)

    def _on_step(self) -> bool:
        for i, info in enumerate(self.locals.get("infos", [])):
            ep = info.get("episode")
            if ep is not None:
                self.returns.append(float(ep["r"]))
            m = info.get("metrics")
            if i % self.csr_stride == 0 and m is not None and "CSR" in m:  # MAPF only (lifelong: a throughput)
                self.csr.append(float(m["CSR"]))
        if self.bar is not None:
            self.bar.update(self.training_env.num_envs)
            if self.returns:
                self.bar.set_postfix(ep_return=f"{np.mean(self.returns[-20:]):.2f}", refresh=False)
        return self.max_seconds is None or time.perf_counter() - self.t0 < self.max_seconds

    def _on_training_end(self) -> None:
        self.seconds = time.perf_counter() - self.t0
        if self.bar is not None:
            self.bar.close()


@dataclass
class PPOConfig:
    """The settings both PPO trainers have: the training instances (a map kind or file, agents, episode length),
    the run's length and seed, and SB3 PPO's hyper-parameters. `railgun_policy.rl.finetune.FinetuneConfig` and
    `railgun_policy.rl.decentralized.DecentralizedConfig` add their own (and their own defaults).

    ``timesteps`` counts the vector env's slots: one per env for fine-tuning, one per agent of each env for the
    decentralized agent. ``max_seconds`` (None: no limit) also stops the run."""

    map: str = setting("maze", "generator kind (maze, random, warehouse, puzzle) or a map file")
    num_agents: int = setting(16, "agents per instance")
    height: int | None = setting(16, "generated map height (maze, random, puzzle)")
    width: int | None = setting(16, "generated map width (maze, random, puzzle)")
    generator_kwargs: dict = setting(default_factory=dict,
                                     help='extra generator arguments as JSON, e.g. \'{"density": 0.2}\'')
    episode_steps: int = setting(64, "steps per episode (its time limit)")
    n_envs: int = setting(4, f"envs played side by side, each its own instance stream (at most {MAX_TRAIN_ENVS})")
    seed: int = setting(0, "run seed: the training instance streams and the initialisation")
    timesteps: int = setting(20_000, "training steps, summed over the vector env's slots (one per env; "
                                     "decentralized: one per agent of each env)")
    max_seconds: float | None = setting(None, "also stop after this much wall-clock time, s")
    learning_rate: float = setting(3e-5, "PPO learning rate", option="--lr")
    n_steps: int = setting(64, "rollout length per env per PPO update")
    batch_size: int = setting(64, "PPO minibatch size")
    n_epochs: int = setting(4, "PPO epochs over each rollout")
    gamma: float = setting(0.99, "discount factor")
    gae_lambda: float = setting(0.95, "GAE lambda")
    ent_coef: float = setting(0.0, "weight of the entropy bonus")
    device: str = setting("cpu", "torch device")

    def __post_init__(self) -> None:
        check_choices(self, RLConfigError)
        for name in ("num_agents", "episode_steps", "n_envs", "n_steps", "batch_size", "n_epochs"):
            if int(getattr(self, name)) < 1:
                raise RLConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.n_envs > MAX_TRAIN_ENVS:
            raise RLConfigError(f"n_envs must be <= {MAX_TRAIN_ENVS}, got {self.n_envs}")
        if self.timesteps < 0:
            raise RLConfigError(f"timesteps must be >= 0, got {self.timesteps}")

    def generator_arguments(self) -> dict | None:
        """The generator keyword arguments of the envs: ``generator_kwargs`` with ``height`` and ``width`` for
        the generator kinds that take them (None: none)."""
        from railgun_env.envs import GENERATOR_KINDS

        gk = dict(self.generator_kwargs)
        if self.map in GENERATOR_KINDS and self.map != "warehouse":
            if self.height is not None:
                gk.setdefault("height", int(self.height))
            if self.width is not None:
                gk.setdefault("width", int(self.width))
        return gk or None


C = TypeVar("C", bound=PPOConfig)


def add_ppo_arguments(parser: argparse.ArgumentParser, cls: type[PPOConfig]) -> None:
    """The flags of a PPO command: one per field of ``cls`` (`railgun_policy.settings.add_arguments`; its
    ``max_seconds`` as ``--minutes``), ``--threads`` and ``--no-progress``."""
    add_arguments(parser, cls, skip=("max_seconds",))
    parser.add_argument("--minutes", type=float, default=None, help="also stop after this much wall-clock time")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_ppo_command(args: argparse.Namespace, train: Callable[[bool], dict]) -> int:
    """Run a PPO command: ``--threads`` torch CPU threads, then ``train(progress)``; prints its summary as JSON."""
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    print(json.dumps(train(not args.no_progress)))
    return 0


def ppo_config_from_args(cls: type[C], args: argparse.Namespace) -> C:
    """The ``cls`` config of arguments parsed with `add_ppo_arguments`."""
    return from_arguments(cls, args, max_seconds=None if args.minutes is None else 60.0 * args.minutes)
