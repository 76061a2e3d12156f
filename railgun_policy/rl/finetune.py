"""RL fine-tuning of a supervised U-Net checkpoint with stable-baselines3 PPO on ``RailgunMAPF-v0`` /
``RailgunLMAPF-v0`` (the engine of ``railgun finetune``).

Training envs are a ``DummyVecEnv`` of ``n_envs`` Gymnasium envs built on a generator map kind (``maze``,
``random``, ``warehouse``, ``puzzle``) or a map file: every reset draws a new instance (a new map for the
generator kinds, new starts and goals always). Env ``i`` of run seed ``s`` starts at instance seed
``train_instance_seed(s, i)`` (>= 10**6) and moves on by one per episode, so training never meets the held-out
instances of seeds ``0 .. 10**6 - 1`` that `benchmarks/finetune.py` evaluates on.

Reward: the env's team reward divided by the number of agents (MAPF: minus the fraction of agents off their goal
per step; lifelong: goals reached per agent per step), then SB3's ``VecNormalize`` reward scaling (divided by a
running standard deviation of the discounted return; observations untouched), so the critic's targets have about
unit scale whether the policy is good (returns near 0) or poor. ``Monitor`` records the raw team reward. The
critic learns ``value_lr_scale`` (default 10) times faster than the U-Net (`RailgunPPO`).

Keeping the supervised policy (a high learning rate on the whole U-Net with a cold critic destroys it): the
U-Net's learning rate is low (3e-5), the actor is frozen for the first
``critic_warmup`` env steps while the new value head learns, and the loss carries ``kl_coef`` (default 0.1) times
the KL divergence to the supervised policy (`RailgunActorCriticPolicy.anchor`).

The result is a checkpoint folder in `railgun_policy.policy`'s format (``model.safetensors`` + ``config.json``,
loadable by `RailgunPolicy.from_pretrained`), plus ``value_head.safetensors`` (the critic, reloaded when the
folder is used as ``--init`` again) and a ``"finetune"`` entry in ``config.json`` describing the run.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO

from ..settings import setting
from .common import (PPOConfig, TrainingProgress, add_ppo_arguments, ppo_config_from_args, run_ppo_command,
                     train_instance_seed)
from .sb3_policy import VALUE_HEAD_FILE, RailgunActorCriticPolicy, RLConfigError, load_unet_weights, policy_kwargs_from_checkpoint

__all__ = ["ENV_IDS", "FinetuneConfig", "RailgunPPO", "add_arguments", "build_ppo", "config_from_args", "finetune", "main",
           "make_env", "make_vec_env", "train_instance_seed"]

ENV_IDS = {"mapf": "RailgunMAPF-v0", "lmapf": "RailgunLMAPF-v0"}


def _kl_limit(text: str) -> float | None:
    """``--target-kl``: a KL limit, or None (never stop early) for a value <= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    return value if value > 0 else None


@dataclass
class FinetuneConfig(PPOConfig):
    """Settings of one fine-tuning run (defaults: a small maze MAPF setting that runs on a laptop CPU); the
    flags of ``railgun finetune`` are generated from these fields."""

    env: str = setting("mapf", "mapf: RailgunMAPF-v0, lmapf: RailgunLMAPF-v0", choices=tuple(sorted(ENV_IDS)))
    clip_range: float = setting(0.2, "PPO clip range of the probability ratio")
    vf_coef: float = setting(0.5, "weight of the value loss")
    max_grad_norm: float = setting(0.5, "gradient norm clipping")
    target_kl: float | None = setting(0.05, "stop an update's epochs early above this KL (<= 0: never)",
                                      type=_kl_limit)
    value_hidden: int = setting(128, "width of the value head's hidden layer")
    value_grad_to_unet: bool = setting(False, "let the value loss train the U-Net too")
    value_lr_scale: float = setting(10.0, "the value head's learning rate over the U-Net's")
    joint_log_prob: bool = setting(False, "PPO ratio of the joint action (sum over agents) instead of the agents' "
                                          "geometric mean")
    kl_coef: float = setting(0.1, "weight of the KL divergence to the initial policy")
    critic_warmup: int = setting(4096, "env steps with the U-Net frozen while the value head learns")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.kl_coef < 0 or self.ent_coef < 0 or self.critic_warmup < 0:
            raise RLConfigError(f"kl_coef, ent_coef and critic_warmup must be >= 0, got {self.kl_coef}, "
                                f"{self.ent_coef}, {self.critic_warmup}")

    def env_kwargs(self) -> dict:
        """Keyword arguments of ``gym.make`` for this run's env (seed excluded)."""
        return {"map": self.map, "num_agents": int(self.num_agents), "episode_steps": int(self.episode_steps),
                "generator_kwargs": self.generator_arguments()}


class _ScaledReward(gym.RewardWrapper):
    """Multiply the team reward by ``scale``."""

    def __init__(self, env: gym.Env, scale: float) -> None:
        super().__init__(env)
        self.scale = float(scale)

    def reward(self, reward: float) -> float:
        return reward * self.scale


def make_env(cfg: FinetuneConfig, index: int = 0, instance_seed: int | None = None) -> gym.Env:
    """One training env: ``gym.make`` of the config's id, ``Monitor`` (raw team reward), reward divided by the
    number of agents."""
    from stable_baselines3.common.monitor import Monitor

    import railgun_env  # noqa: F401  (registers the env ids)

    seed = train_instance_seed(cfg.seed, index) if instance_seed is None else int(instance_seed)
    env = gym.make(ENV_IDS[cfg.env], seed=seed, **cfg.env_kwargs())
    return _ScaledReward(Monitor(env), 1.0 / cfg.num_agents)


def make_vec_env(cfg: FinetuneConfig):
    """``DummyVecEnv`` of ``cfg.n_envs`` training envs with distinct instance streams, in ``VecNormalize``
    (rewards only)."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = DummyVecEnv([(lambda i=i: make_env(cfg, i)) for i in range(cfg.n_envs)])
    return VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=cfg.gamma)


class RailgunPPO(PPO):
    """SB3 PPO that keeps each optimizer parameter group's ``"lr_scale"`` under the learning-rate schedule
    (plain SB3 sets every group to the same rate) and holds the U-Net's group (``"role": "actor"``) at rate 0
    for the first ``critic_warmup`` env steps."""

    def __init__(self, *args, critic_warmup: int = 0, **kwargs) -> None:
        self.critic_warmup = int(critic_warmup)
        super().__init__(*args, **kwargs)

    def _update_learning_rate(self, optimizers) -> None:
        lr = self.lr_schedule(self._current_progress_remaining)
        self.logger.record("train/learning_rate", lr)
        warming = self.num_timesteps <= self.critic_warmup  # updates on rollouts inside the warm-up
        for opt in optimizers if isinstance(optimizers, list) else [optimizers]:
            for group in opt.param_groups:
                frozen = warming and group.get("role") == "actor"
                group["lr"] = 0.0 if frozen else lr * group.get("lr_scale", 1.0)


def build_ppo(init: str | Path | None, vec_env, cfg: FinetuneConfig):
    """`RailgunPPO` with a `RailgunActorCriticPolicy` initialised from the checkpoint folder ``init``
    (None: the shipped weights); the critic too when the folder has one."""
    from stable_baselines3.common.utils import set_random_seed

    set_random_seed(cfg.seed)
    kwargs = policy_kwargs_from_checkpoint(init)
    kwargs.update(value_hidden=cfg.value_hidden, value_grad_to_unet=cfg.value_grad_to_unet,
                  value_lr_scale=cfg.value_lr_scale, joint_log_prob=cfg.joint_log_prob, entropy_coef=cfg.ent_coef,
                  kl_coef=cfg.kl_coef)
    # ent_coef=1: the policy returns the whole regulariser (entropy bonus and KL penalty) in the entropy slot
    model = RailgunPPO(RailgunActorCriticPolicy, vec_env, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps,
                       batch_size=cfg.batch_size, n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda,
                       clip_range=cfg.clip_range, ent_coef=1.0, vf_coef=cfg.vf_coef,
                       max_grad_norm=cfg.max_grad_norm, target_kl=cfg.target_kl, policy_kwargs=kwargs,
                       device=cfg.device, verbose=0, critic_warmup=cfg.critic_warmup)
    load_unet_weights(model.policy, init)
    model.policy.anchor()
    return model


def finetune(init: str | Path | None, out: str | Path, cfg: FinetuneConfig | None = None, progress: bool = True) -> dict:
    """Fine-tune the U-Net of checkpoint ``init`` with PPO and write the result to the checkpoint folder ``out``.

    Stops after ``cfg.timesteps`` env steps (SB3 rounds up to whole rollouts of ``n_steps * n_envs``) or
    ``cfg.max_seconds``. Returns a summary: timesteps, updates (SB3's ``n_updates``: epochs over rollouts), seconds, and the mean raw team episode reward
    (and MAPF CSR) of the first and last 20 training episodes.
    """
    from ..policy import load_checkpoint, save_checkpoint

    cfg = cfg or FinetuneConfig()
    init_cfg, _ = load_checkpoint(Path(init)) if init is not None else (None, None)
    vec_env = make_vec_env(cfg)
    model = build_ppo(init, vec_env, cfg)
    run = TrainingProgress(cfg.timesteps, cfg.max_seconds, progress, "finetune")
    if cfg.timesteps > 0:
        model.learn(total_timesteps=cfg.timesteps, callback=run)
    vec_env.close()
    rewards, csr = run.returns, run.csr
    summary = {
        "init": str(init) if init is not None else "shipped",
        "timesteps": int(model.num_timesteps),
        "updates": int(model._n_updates),
        "seconds": round(float(run.seconds), 2),
        "episodes": len(rewards),
        "first_episode_reward": float(np.mean(rewards[:20])) if rewards else None,
        "last_episode_reward": float(np.mean(rewards[-20:])) if rewards else None,
        "first_csr": float(np.mean(csr[:20])) if csr else None,
        "last_csr": float(np.mean(csr[-20:])) if csr else None,
    }
    meta = {k: v for k, v in (init_cfg or {}).items() if k not in ("format", "railgun_version", "model", "feature_set")}
    if "finetune" in meta:
        meta.setdefault("finetune_history", []).append(meta.pop("finetune"))
    meta["finetune"] = {"config": asdict(cfg), **summary}
    folder = save_checkpoint(out, model.policy.unet, model.policy.feature_set_obj.name, meta)
    from safetensors.torch import save_file

    from railgun_env.files import atomic_write

    vstate = {k: v.detach().cpu().contiguous() for k, v in model.policy.value_net.state_dict().items()}
    atomic_write(folder / VALUE_HEAD_FILE, lambda tmp: save_file(vstate, str(tmp)))
    summary["out"] = str(folder)
    return summary


# ---------------------------------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``railgun finetune``: ``--init``, ``--out`` and the `FinetuneConfig` fields' (`add_ppo_arguments`)."""
    parser.add_argument("--init", default=None, help="supervised checkpoint folder to start from (default: shipped weights)")
    parser.add_argument("--out", required=True, help="checkpoint folder to write")
    add_ppo_arguments(parser, FinetuneConfig)


def config_from_args(args: argparse.Namespace) -> FinetuneConfig:
    """The `FinetuneConfig` of parsed ``railgun finetune`` arguments."""
    return ppo_config_from_args(FinetuneConfig, args)


def main(args: argparse.Namespace) -> int:
    """Run ``railgun finetune``; prints the run summary as JSON."""
    return run_ppo_command(args, lambda progress: finetune(args.init, args.out, config_from_args(args), progress))


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="railgun finetune", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(_p)
    raise SystemExit(main(_p.parse_args()))
