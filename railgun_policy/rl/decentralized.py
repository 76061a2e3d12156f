"""Decentralized baseline: one parameter-shared PPO agent acting on each agent's local field of view.

Training runs SB3 PPO on the PettingZoo `railgun_env.RailgunParallelEnv` turned into an SB3 ``VecEnv`` by
SuperSuit (``pettingzoo_env_to_vec_env_v1``: each agent of an env is one vector-env slot; ``concat_vec_envs_v1``:
``n_envs`` copies of that side by side), so every agent's transition is one sample of the same policy. The
observation is the env's ``(4, 2r+1, 2r+1)`` window (obstacles, other agents, own goal or its direction, own
cost-to-go relative to the centre), the action ``Discrete(5)``, the reward the env's per-agent reward (MAPF:
+1 on reaching the goal, -1 on leaving it, -0.01 per step off it).

Two thin ParallelEnv wrappers make SuperSuit's conversion right for this env:
- `SeedStreams`: SuperSuit copies the env with cloudpickle (all copies identical) and seeds copy ``i`` with
  ``seed + i``; the wrapper maps that seed ``k`` to instance seed ``k * SEED_STRIDE`` and moves on by one per episode,
  so the copies play distinct, reproducible instance streams instead of overlapping ones.
- `TruncationInfo`: SuperSuit's SB3 wrapper merges terminations and truncations into ``dones``; the wrapper adds
  ``"TimeLimit.truncated"`` to the agents' infos at a time-limit end, which SB3 reads to bootstrap from the final
  observation instead of treating the episode limit as a terminal state.

`DecentralizedPPOPolicy` wraps a saved model as a step-wise joint policy (``act(state) -> (N,)``) for
`railgun_env.baselines.run_episode`, the simulator, and ``railgun solve`` / ``railgun eval``.
"""

from __future__ import annotations

import argparse
import functools
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
from gymnasium import spaces
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from railgun_env.baselines import SeededPolicy, as_agent_state
from railgun_env.envs.observations import FovBuilder
from railgun_env.grid import NUM_ACTIONS

from ..settings import setting, with_default
from .common import (SEED_STRIDE, PPOConfig, TrainingProgress, add_ppo_arguments, ppo_config_from_args,
                     run_ppo_command, train_instance_seed)
from .sb3_policy import RLConfigError

__all__ = ["ON_TARGET", "DecentralizedConfig", "DecentralizedPPOPolicy", "FovCNN", "SeedStreams", "TruncationInfo",
           "add_arguments", "main", "make_parallel_env", "make_vec_env", "sub_envs", "train_decentralized"]

class SeedStreams(BaseParallelWrapper):
    """Reset with seed ``k`` plays instance seed ``k * SEED_STRIDE``; a reset without a seed the next one."""

    def __init__(self, env) -> None:
        super().__init__(env)
        self.next_seed: int | None = None

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.next_seed = int(seed) * SEED_STRIDE
        elif self.next_seed is not None:
            self.next_seed += 1
        return self.env.reset(seed=self.next_seed, options=options)


class TruncationInfo(BaseParallelWrapper):
    """Adds ``info["TimeLimit.truncated"] = truncated and not terminated`` for every agent (what SB3 reads)."""

    def step(self, actions):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        for a, info in infos.items():
            info["TimeLimit.truncated"] = bool(truncs.get(a, False)) and not bool(terms.get(a, False))
        return obs, rewards, terms, truncs, infos


class FovCNN(BaseFeaturesExtractor):
    """Small CNN over the ``(4, S, S)`` field of view: two 3x3 convs (same padding), flatten, linear -> ``features_dim``."""

    def __init__(self, observation_space: spaces.Box, features_dim: int = 128, channels: int = 32) -> None:
        super().__init__(observation_space, features_dim)
        c, h, w = observation_space.shape
        self.net = nn.Sequential(
            nn.Conv2d(c, channels, 3, padding=1), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=1), nn.ReLU(),
            nn.Flatten(), nn.Linear(channels * h * w, features_dim), nn.ReLU(),
        )

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return self.net(observations)


ON_TARGET = ("nothing", "restart")
"""The decentralized agent's tasks: MAPF (``"nothing"``: agents stay on their goals) or lifelong MAPF
(``"restart"``: a new goal on arrival)."""


@dataclass
class DecentralizedConfig(PPOConfig):
    """Settings of a decentralized PPO run (defaults: small random maps, trainable in minutes on one CPU core);
    the flags of ``railgun train-decentralized`` are generated from these fields."""

    map: str = with_default(PPOConfig, "map", "random")
    num_agents: int = with_default(PPOConfig, "num_agents", 8)
    height: int | None = with_default(PPOConfig, "height", 12)
    width: int | None = with_default(PPOConfig, "width", 12)
    episode_steps: int = with_default(PPOConfig, "episode_steps", 48)
    timesteps: int = with_default(PPOConfig, "timesteps", 100_000)
    learning_rate: float = with_default(PPOConfig, "learning_rate", 3e-4)
    batch_size: int = with_default(PPOConfig, "batch_size", 256)
    gamma: float = with_default(PPOConfig, "gamma", 0.97)
    ent_coef: float = with_default(PPOConfig, "ent_coef", 0.01)
    on_target: str = setting("nothing", "nothing: MAPF, restart: lifelong MAPF (a new goal on arrival)",
                             choices=ON_TARGET)
    obs_radius: int = setting(3, "field-of-view radius r: each agent sees a (2r+1) x (2r+1) window")
    features_dim: int = setting(128, "features of the CNN over the field of view")

    def __post_init__(self) -> None:
        super().__post_init__()
        if int(self.obs_radius) < 1:
            raise RLConfigError(f"obs_radius must be >= 1, got {self.obs_radius}")

    def env_kwargs(self) -> dict:
        """Keyword arguments of `railgun_env.parallel_env` (seed excluded)."""
        return {"map": self.map, "num_agents": int(self.num_agents), "max_episode_steps": int(self.episode_steps),
                "on_target": self.on_target, "obs_radius": int(self.obs_radius),
                "generator_kwargs": self.generator_arguments()}


def make_parallel_env(cfg: DecentralizedConfig):
    """The wrapped ParallelEnv one vector-env copy runs (`SeedStreams` over `TruncationInfo` over the env)."""
    from railgun_env import parallel_env

    return SeedStreams(TruncationInfo(parallel_env(seed=0, **cfg.env_kwargs())))


def make_vec_env(cfg: DecentralizedConfig):
    """SB3 ``VecEnv`` of ``n_envs * num_agents`` slots (SuperSuit), reset once so copy ``i`` plays instance
    seeds ``train_instance_seed(seed, i), + 1, ...`` (as the fine-tuning envs), wrapped in ``VecMonitor``
    (per-agent episode returns)."""
    import supersuit as ss
    from stable_baselines3.common.vec_env import VecMonitor

    venv = ss.pettingzoo_env_to_vec_env_v1(make_parallel_env(cfg))
    venv = ss.concat_vec_envs_v1(venv, cfg.n_envs, num_cpus=0, base_class="stable_baselines3")
    # SuperSuit's ConcatVecEnv seeds copy i with seed + i; SeedStreams multiplies by SEED_STRIDE
    venv.venv.reset(seed=train_instance_seed(cfg.seed, 0) // SEED_STRIDE)
    with warnings.catch_warnings():  # SuperSuit's wrapper answers render_mode in a form SB3 warns about; unused
        warnings.filterwarnings("ignore", message="The `render_mode` attribute is not defined")
        return VecMonitor(venv)


def sub_envs(vec_env) -> list:
    """The `RailgunParallelEnv` of each copy inside a `make_vec_env` result (for inspection)."""
    inner = vec_env
    while not hasattr(inner, "vec_envs"):
        inner = inner.venv
    return [v.par_env.unwrapped for v in inner.vec_envs]


def train_decentralized(cfg: DecentralizedConfig, out: str | Path, progress: bool = True) -> dict:
    """Train the shared PPO agent and save it as an SB3 zip at ``out`` (``.zip`` added if missing).

    Returns a summary: timesteps (agent-steps), updates, seconds, mean per-agent episode return and
    MAPF CSR of the first / last 20 episodes, and the saved path.
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import set_random_seed

    set_random_seed(cfg.seed)
    vec_env = make_vec_env(cfg)
    model = PPO("CnnPolicy", vec_env, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
                n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, ent_coef=cfg.ent_coef,
                policy_kwargs={"features_extractor_class": FovCNN,
                               "features_extractor_kwargs": {"features_dim": cfg.features_dim},
                               "normalize_images": False},
                device=cfg.device, verbose=0)  # no seed=: SuperSuit's ConcatVecEnv has no seed(); seeded above
    n_agents = cfg.num_agents
    run = TrainingProgress(cfg.timesteps, cfg.max_seconds, progress, "ppo-decentralized", csr_stride=n_agents)
    if cfg.timesteps > 0:
        model.learn(total_timesteps=cfg.timesteps, callback=run)
    vec_env.close()
    out = Path(out)
    if out.suffix != ".zip":
        out = out.with_name(out.name + ".zip")
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(str(out))
    r, c = run.returns, run.csr
    summary = {
        "timesteps": int(model.num_timesteps), "updates": int(model._n_updates), "seconds": round(run.seconds, 2),
        "episodes": len(c),
        "first_return": float(np.mean(r[: 20 * n_agents])) if r else None,
        "last_return": float(np.mean(r[-20 * n_agents:])) if r else None,
        "first_csr": float(np.mean(c[:20])) if c else None, "last_csr": float(np.mean(c[-20:])) if c else None,
        "config": asdict(cfg), "out": str(out),
    }
    return summary


@functools.lru_cache(maxsize=4)
def _load_model(path: str, mtime_ns: int, device: str):
    """``PPO.load`` once per (file, version, device) and process: policies built per episode share the model
    (inference only; each policy keeps its own sampling stream)."""
    from stable_baselines3 import PPO

    return PPO.load(path, device=device)


class DecentralizedPPOPolicy(SeededPolicy):
    """A saved decentralized PPO model as a joint policy: ``act(state) -> (N,)`` int64 actions.

    ``state`` is anything `railgun_env.baselines.as_agent_state` reads (a `Simulator`, a Railgun env, a
    Gymnasium observation dict, ``(obstacles, positions, goals)``). Each agent's field of view is built with the
    env's own `FovBuilder` (the radius is read from the model's observation space) and all agents are evaluated
    in one batch (models are loaded once per process and shared). ``deterministic=False`` (default) samples from
    the action probabilities with a seeded numpy stream (`reset(seed)` restarts it), ``True`` takes the most
    likely action. Agents no longer active
    (``on_target="finish"``) wait.

    The model is read with ``PPO.load``, which unpickles parts of the ``.zip``: a crafted file can run code.
    Load only models you made or trust.
    """

    def __init__(self, path: str | Path, deterministic: bool = False, seed: int = 0, device: str = "cpu") -> None:
        path = Path(path)
        if not path.exists() and path.with_name(path.name + ".zip").exists():
            path = path.with_name(path.name + ".zip")
        if not path.exists():
            raise RLConfigError(f"no decentralized PPO model at {path}")
        path = path.resolve()
        self.model = _load_model(str(path), path.stat().st_mtime_ns, device)
        space = self.model.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) != 3 or space.shape[1] != space.shape[2] \
                or space.shape[1] % 2 != 1 or self.model.action_space != spaces.Discrete(NUM_ACTIONS):
            raise RLConfigError(f"{path} is not a decentralized Railgun PPO model (observation {space}, "
                                f"action {self.model.action_space})")
        self.radius = (space.shape[1] - 1) // 2
        self.deterministic = bool(deterministic)
        super().__init__(int(seed))
        self._builders: dict[tuple, FovBuilder] = {}

    def _builder(self, obstacles: np.ndarray, n: int) -> FovBuilder:
        key = (obstacles.shape, obstacles.tobytes(), n)
        b = self._builders.get(key)
        if b is None:
            if len(self._builders) >= 16:
                self._builders.pop(next(iter(self._builders)))
            b = self._builders[key] = FovBuilder(obstacles, n, self.radius)
        return b

    def observations(self, state) -> np.ndarray:
        """``(N, 4, S, S)`` float32 fields of view of all agents of ``state``."""
        s = as_agent_state(state)
        obstacles = np.ascontiguousarray(s.obstacles, dtype=bool)
        cells = np.asarray(s.cells, dtype=np.int64)
        return self._builder(obstacles, len(cells)).build(cells, np.asarray(s.goal_cells, dtype=np.int64), s.active)

    @torch.no_grad()
    def probabilities(self, state) -> np.ndarray:
        """``(N, 5)`` action probabilities of every agent."""
        obs = torch.as_tensor(self.observations(state), device=self.model.device)
        dist = self.model.policy.get_distribution(obs)
        return dist.distribution.probs.double().cpu().numpy()

    def act(self, state) -> np.ndarray:
        """Joint action ``(N,)`` int64."""
        s = as_agent_state(state)
        p = self.probabilities(s)
        if self.deterministic:
            a = p.argmax(axis=1)
        else:
            u = self.rng.random((len(p), 1))
            a = np.minimum((np.cumsum(p, axis=1) < u * p.sum(axis=1, keepdims=True)).sum(axis=1), NUM_ACTIONS - 1)
        a = a.astype(np.int64)
        if s.active is not None:
            a[~np.asarray(s.active, dtype=bool)] = 0
        return a


# ---------------------------------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of a ``railgun`` subcommand that trains the decentralized PPO baseline: ``--out``, the
    `DecentralizedConfig` fields' (`add_ppo_arguments`) and ``--lifelong`` (``--on-target restart``)."""
    parser.add_argument("--out", required=True, help="SB3 zip to write")
    add_ppo_arguments(parser, DecentralizedConfig)
    parser.add_argument("--lifelong", dest="on_target", action="store_const", const="restart",
                        default=argparse.SUPPRESS, help="lifelong MAPF (the same as --on-target restart)")


def main(args: argparse.Namespace) -> int:
    """Train and save the decentralized baseline; prints the run summary (without the config) as JSON."""
    def run(progress: bool) -> dict:
        summary = train_decentralized(ppo_config_from_args(DecentralizedConfig, args), args.out, progress=progress)
        summary.pop("config")
        return summary

    return run_ppo_command(args, run)


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="railgun train-decentralized", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(_p)
    raise SystemExit(main(_p.parse_args()))
