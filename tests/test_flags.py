"""The command-line flags of ``railgun train``, ``railgun finetune``, ``railgun train-decentralized`` and
``railgun data dagger`` are generated from their config dataclasses (`railgun_policy.settings.add_arguments`):
every field has a flag with the field's default and help, a command line round-trips into the config, the flag names the docs use still
parse, bad values are refused naming the flag, and the two PPO configs share one declaration of their common
fields while their stored settings keep the flat shape older runs stored."""

from __future__ import annotations

import argparse
import dataclasses
import json

import pytest

from railgun_policy.data import dagger
from railgun_policy.rl import decentralized as dec
from railgun_policy.rl import finetune as ft
from railgun_policy.rl import group
from railgun_policy.rl.common import PPOConfig
from railgun_policy.rl.sb3_policy import RLConfigError
from railgun_policy.settings import from_arguments
from railgun_policy.train import TrainConfig
from railgun_policy.train import add_arguments as add_train_arguments

COMMANDS = {  # config class: (adds the command's flags, its required flags, the config they give)
    TrainConfig: (add_train_arguments, ["--data", "d", "--out", "o"], TrainConfig(data="d", out="o")),
    ft.FinetuneConfig: (ft.add_arguments, ["--out", "o"], ft.FinetuneConfig()),
    dec.DecentralizedConfig: (dec.add_arguments, ["--out", "o"], dec.DecentralizedConfig()),
    dagger.DaggerConfig: (dagger.add_arguments, ["--data", "d", "--out", "o"], dagger.DaggerConfig(data="d", out="o")),
    group.GroupConfig: (group.add_arguments, ["--out", "o"], group.GroupConfig(out="o")),
}
NOT_FLAGS = {"max_seconds"}  # given as --minutes


def _parser(cls) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="railgun", exit_on_error=False)
    COMMANDS[cls][0](p)
    return p


def _config(cls, argv: list[str]):
    args = _parser(cls).parse_args(COMMANDS[cls][1] + argv)
    if cls in (TrainConfig, dagger.DaggerConfig, group.GroupConfig):
        return from_arguments(cls, args)
    if cls is ft.FinetuneConfig:
        return ft.config_from_args(args)
    return dec.ppo_config_from_args(dec.DecentralizedConfig, args)


@pytest.mark.parametrize("cls", list(COMMANDS), ids=lambda c: c.__name__)
def test_every_field_has_a_flag_with_its_default_and_help(cls):
    actions: dict[str, argparse.Action] = {}
    for a in _parser(cls)._actions:
        actions.setdefault(a.dest, a)  # a field's own flag comes first (decentralized --lifelong: a shortcut)
    defaults = COMMANDS[cls][2]
    for f in dataclasses.fields(cls):
        if f.name in NOT_FLAGS:
            continue
        assert f.name in actions, f"{cls.__name__}.{f.name} has no flag"
        action = actions[f.name]
        assert f.metadata["help"] and action.help.startswith(f.metadata["help"]), f.name
        if action.required:
            assert f.default is dataclasses.MISSING
        elif isinstance(action, argparse._StoreFalseAction):
            assert getattr(defaults, f.name) is True and action.option_strings[0].startswith("--no-")
        else:
            assert action.default == getattr(defaults, f.name), f.name
    assert _config(cls, []) == defaults


def _changed(cls, f: dataclasses.Field, default):
    """A value of field ``f`` other than its default, and the command-line words that give it."""
    option = f.metadata.get("option") or "--" + f.name.replace("_", "-")
    if isinstance(default, bool):
        return (not default), [("--no-" + f.name.replace("_", "-")) if default else option]
    if "choices" in f.metadata:
        value = next(c for c in f.metadata["choices"] if c != default)
        return value, [option, str(value)]
    if isinstance(default, dict):
        return {"density": 0.2}, [option, json.dumps({"density": 0.2})]
    if isinstance(default, tuple):
        return ("a", "b"), [option, "a", "b"]
    if isinstance(default, float):
        return default * 2 + 0.5, [option, repr(default * 2 + 0.5)]
    if default is None and "float" in str(f.type):
        return 1.5, [option, "1.5"]
    if isinstance(default, int) or default is None and "int" in str(f.type):
        value = 3 if default is None else default + 1
        return value, [option, str(value)]
    return "other", [option, "other"]


@pytest.mark.parametrize("cls", list(COMMANDS), ids=lambda c: c.__name__)
def test_a_command_line_round_trips_into_the_config(cls):
    defaults = COMMANDS[cls][2]
    want, argv = {}, []
    for f in dataclasses.fields(cls):
        if f.name in NOT_FLAGS or f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            continue
        want[f.name], words = _changed(cls, f, getattr(defaults, f.name))
        argv += words
    got = _config(cls, argv)
    assert got == dataclasses.replace(defaults, **want)
    assert all(getattr(got, k) != getattr(defaults, k) for k in want)  # every flag changed its field
    stored = json.loads(json.dumps(dataclasses.asdict(got)))  # stored settings load back into the same run's
    assert dataclasses.asdict(cls(**stored)) == stored


def test_the_documented_flag_names_still_parse():
    cfg = _config(TrainConfig, ["--features", "railgun_v1", "--lr", "5e-4", "--no-bf16", "--no-channels-last",
                                "--no-augment", "--max-steps-per-epoch", "1800", "--init", "shipped", "--resume",
                                "--extra-data", "r1", "r2"])
    assert (cfg.feature_set, cfg.lr, cfg.bf16, cfg.channels_last, cfg.augment) == ("railgun_v1", 5e-4, False, False, False)
    assert (cfg.max_steps_per_epoch, cfg.init, cfg.resume, cfg.extra_data) == (1800, "shipped", True, ("r1", "r2"))
    args = _parser(TrainConfig).parse_args(["--data", "d", "--out", "o", "--plot", "--no-progress"])
    assert args.plot and not args.progress

    cfg = _config(ft.FinetuneConfig, ["--lr", "1e-3", "--target-kl", "0", "--minutes", "2", "--env", "lmapf",
                                      "--generator-kwargs", '{"density": 0.3}'])
    assert (cfg.learning_rate, cfg.target_kl, cfg.max_seconds, cfg.env) == (1e-3, None, 120.0, "lmapf")
    assert cfg.env_kwargs()["generator_kwargs"] == {"density": 0.3, "height": 16, "width": 16}
    assert _config(ft.FinetuneConfig, ["--target-kl", "-1"]).target_kl is None

    assert _config(dec.DecentralizedConfig, ["--lifelong"]).on_target == "restart"
    assert _config(dec.DecentralizedConfig, ["--on-target", "restart"]).on_target == "restart"
    cfg = _config(dec.DecentralizedConfig, ["--lr", "1e-3", "--minutes", "0.5"])
    assert (cfg.learning_rate, cfg.max_seconds, cfg.on_target) == (1e-3, 30.0, "nothing")


BAD = argparse.ArgumentError  # argparse's error names the flag: "argument --epochs: invalid int value: 'four'"


@pytest.mark.parametrize("cls, argv, error, message", [
    (TrainConfig, ["--epochs", "four"], BAD, "argument --epochs: invalid int value: 'four'"),
    (TrainConfig, ["--lr", "fast"], BAD, "argument --lr: invalid float value: 'fast'"),
    (ft.FinetuneConfig, ["--generator-kwargs", "[1, 2]"], BAD, "argument --generator-kwargs: must be a JSON object"),
    (ft.FinetuneConfig, ["--generator-kwargs", "{density: 1}"], BAD, "argument --generator-kwargs: not valid JSON"),
    (ft.FinetuneConfig, ["--env", "finish"], BAD, "argument --env: invalid choice: 'finish'"),
    (ft.FinetuneConfig, ["--target-kl", "small"], BAD, "argument --target-kl: not a number: 'small'"),
    (dec.DecentralizedConfig, ["--on-target", "finish"], BAD, "argument --on-target: invalid choice: 'finish'"),
    # in range: the config's own checks name the setting
    (ft.FinetuneConfig, ["--n-envs", "0"], RLConfigError, "n_envs must be >= 1, got 0"),
    (dec.DecentralizedConfig, ["--n-envs", "65"], RLConfigError, "n_envs must be <= 64, got 65"),
    (dec.DecentralizedConfig, ["--timesteps", "-1"], RLConfigError, "timesteps must be >= 0, got -1"),
    (dec.DecentralizedConfig, ["--obs-radius", "0"], RLConfigError, "obs_radius must be >= 1, got 0"),
    (ft.FinetuneConfig, ["--kl-coef", "-0.5"], RLConfigError, "kl_coef, ent_coef and critic_warmup must be >= 0"),
])
def test_a_bad_value_is_refused_naming_the_flag_or_setting(cls, argv, error, message):
    with pytest.raises(error) as err:
        _config(cls, argv)
    assert str(err.value).startswith(message)


def test_a_missing_required_flag_is_named(capsys):
    p = argparse.ArgumentParser(prog="railgun train")
    add_train_arguments(p)
    with pytest.raises(SystemExit):
        p.parse_args(["--out", "o"])
    assert "the following arguments are required: --data" in capsys.readouterr().err


def test_the_ppo_configs_share_one_declaration_of_their_common_fields():
    shared = {f.name: f for f in dataclasses.fields(PPOConfig)}
    for cls in (ft.FinetuneConfig, dec.DecentralizedConfig):
        assert issubclass(cls, PPOConfig)
        own = {f.name: f for f in dataclasses.fields(cls)}
        for name, f in shared.items():  # the same help and flag wherever a subclass sets its own default
            assert own[name].metadata == f.metadata and own[name].type == f.type, name
    # the decentralized defaults of the shared fields are its own, the fine-tuning ones PPOConfig's
    d, f = dec.DecentralizedConfig(), ft.FinetuneConfig()
    assert (d.map, d.num_agents, d.learning_rate, d.batch_size, d.gamma, d.ent_coef) == ("random", 8, 3e-4, 256, 0.97, 0.01)
    assert all(getattr(f, name) == getattr(PPOConfig(), name) for name in shared)


# the settings these configs stored (``dataclasses.asdict``) before PPOConfig held their common fields
STORED_FINETUNE = {
    "env": "mapf", "map": "maze", "num_agents": 16, "height": 16, "width": 16, "generator_kwargs": {},
    "episode_steps": 64, "n_envs": 4, "seed": 0, "timesteps": 20000, "max_seconds": None, "learning_rate": 3e-05,
    "n_steps": 64, "batch_size": 64, "n_epochs": 4, "gamma": 0.99, "gae_lambda": 0.95, "clip_range": 0.2,
    "ent_coef": 0.0, "vf_coef": 0.5, "max_grad_norm": 0.5, "target_kl": 0.05, "value_hidden": 128,
    "value_grad_to_unet": False, "value_lr_scale": 10.0, "joint_log_prob": False, "kl_coef": 0.1,
    "critic_warmup": 4096, "device": "cpu"}
STORED_DECENTRALIZED = {
    "map": "random", "num_agents": 8, "height": 12, "width": 12, "generator_kwargs": {}, "on_target": "nothing",
    "episode_steps": 48, "obs_radius": 3, "n_envs": 4, "seed": 0, "timesteps": 100000, "max_seconds": None,
    "learning_rate": 0.0003, "n_steps": 64, "batch_size": 256, "n_epochs": 4, "gamma": 0.97, "gae_lambda": 0.95,
    "ent_coef": 0.01, "features_dim": 128, "device": "cpu"}


def test_stored_settings_keep_their_flat_shape_and_old_ones_load():
    assert dataclasses.asdict(ft.FinetuneConfig()) == STORED_FINETUNE
    assert dataclasses.asdict(dec.DecentralizedConfig()) == STORED_DECENTRALIZED
    assert ft.FinetuneConfig(**STORED_FINETUNE) == ft.FinetuneConfig()
    assert dec.DecentralizedConfig(**{**STORED_DECENTRALIZED, "on_target": "restart"}).on_target == "restart"
