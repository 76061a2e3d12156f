"""The ``railgun`` command line end to end through `railgun_policy.cli.main` (the console script's entry point):
``demo`` in a short mode, ``data generate``, ``train`` (with ``--init shipped``), ``finetune`` and
``train-decentralized``, each checked against the library run it dispatches to or a hand-worked result; and the
weights shipped with the package (`RailgunPolicy.from_pretrained()` without a path). ``eval`` and ``report`` go
through it in test_evaluation.py, ``solve`` in test_solve_cli.py."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from railgun_env import Simulator, make_instance, run_episode
from railgun_policy.cli import main
from railgun_policy.data import Shard, generate_dataset, get_preset
from railgun_policy.data.generate import shard_name
from railgun_policy.planners import PIBTPolicy
from railgun_policy.policy import SHIPPED_WEIGHTS, RailgunPolicy, load_checkpoint
from railgun_policy.settings import ShieldConfig


# ------------------------------------------------------------------------------------------ shipped weights
def test_from_pretrained_default_is_the_shipped_checkpoint():
    policy = RailgunPolicy.from_pretrained(device="cpu")
    on_disk = load_file(str(SHIPPED_WEIGHTS / "model.safetensors"))
    state = policy.model.state_dict()
    assert set(state) == set(on_disk) and all(torch.equal(state[k], on_disk[k]) for k in on_disk)
    config = json.loads((SHIPPED_WEIGHTS / "config.json").read_text())
    assert policy.feature_set.spec() == config["feature_set"]
    assert policy.model.config.base_channels == config["model"]["base_channels"]
    # trained weights: shielded, they solve a small instance an untrained network of the same preset does not
    inst = make_instance("random", num_agents=8, seed=2, height=12, width=12, density=0.2, max_episode_steps=64)
    # no walking home by the shield's fallbacks, its team handoff or its rescue plans
    policy_only = ShieldConfig(patience=0, distance_weight=0.0, team_patience=0, rescue_patience=0)
    shipped = run_episode(Simulator(inst, collision_system="strict"), policy.episode(shield=policy_only, seed=0))
    untrained = RailgunPolicy.from_preset(config["preset"], device="cpu", seed=0)
    fresh = run_episode(Simulator(inst, collision_system="strict"), untrained.episode(shield=policy_only, seed=0))
    assert shipped["CSR"] == 1.0 and fresh["CSR"] < 1.0


# ------------------------------------------------------------------------------------------ demo
def test_demo_short_mode(tmp_path, capsys):
    """``railgun demo`` on a small warehouse instance: every algorithm's row, the shipped shielded policy's
    metrics equal an episode run here, and the SVG animation is well-formed. (LaCAM*'s row depends on its time
    limit, so only its presence is checked.)"""
    out = tmp_path / "demo.svg"
    assert main(["demo", "--num-agents", "6", "--max-episode-steps", "24", "--lacam-time", "0.5",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in text.splitlines() if line.startswith("| ") and not line.startswith("| algorithm")}
    assert set(rows) == {"railgun-shield", "railgun", "greedy", "pibt", "lacam"}
    inst = make_instance("warehouse", num_agents=6, seed=0)
    for name, policy in (("railgun-shield", RailgunPolicy.from_pretrained().episode(shield=True, seed=0)),
                         ("pibt", PIBTPolicy(0))):
        m = run_episode(Simulator(inst, max_episode_steps=24), policy)
        assert rows[name][:4] == [f"{m['CSR']:.2f}", f"{m['ISR']:.3f}", str(m["SoC"]), str(m["makespan"])], name
    assert "animation of railgun-shield" in text
    root = ET.parse(out).getroot()
    assert root.tag.endswith("svg")


# ------------------------------------------------------------------------------------------ data, train
@pytest.fixture(scope="module")
def cli_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "data"
    assert main(["data", "generate", "--preset", "tiny", "--out", str(out), "--workers", "1", "--num-maps", "3",
                 "--size", "10x10", "--scenarios", "4:2", "--seed", "2"]) == 0
    return out


def test_data_generate_gives_the_library_dataset(cli_dataset, tmp_path):
    reference = tmp_path / "ref"
    generate_dataset(get_preset("tiny", num_maps=3, height=10, width=10, scenarios=((4, 2),)), reference, seed=2,
                     progress=False)
    assert json.loads((cli_dataset / "settings.json").read_text()) == json.loads((reference / "settings.json").read_text())
    for m in range(3):
        a, b = Shard.load(cli_dataset / shard_name(m)), Shard.load(reference / shard_name(m))
        assert a.grid.obstacles.shape == (10, 10) and np.array_equal(a.grid.obstacles, b.grid.obstacles)
        assert len(a.trajectories) == len(b.trajectories) == 2
        for s, t in zip(a.trajectories, b.trajectories):
            assert s.num_agents == 4 and np.array_equal(s.starts, t.starts) and np.array_equal(s.actions, t.actions)


def test_train_from_the_shipped_weights(cli_dataset, tmp_path, capsys):
    """``--init shipped`` starts from the packaged weights: a run of no steps saves exactly them; a preset of
    another shape is refused, naming the mismatch."""
    out = tmp_path / "run"
    common = ["--data", str(cli_dataset), "--epochs", "1", "--batch-size", "8", "--workers", "0",
              "--rollout-instances", "0", "--init", "shipped"]
    assert main(["train", "--out", str(out), "--preset", "small", "--max-steps-per-epoch", "0"] + common) == 0
    _, saved = load_checkpoint(out / "last")
    shipped = load_file(str(SHIPPED_WEIGHTS / "model.safetensors"))
    assert set(saved) == set(shipped) and all(torch.equal(saved[k], shipped[k]) for k in shipped)
    cfg, _ = load_checkpoint(out / "last")
    assert cfg["train"]["init"] == "shipped" and cfg["train"]["preset"] == "small"
    assert main(["train", "--out", str(tmp_path / "tiny"), "--preset", "tiny", "--max-steps-per-epoch", "0"] + common) == 2
    err = capsys.readouterr().err
    assert "railgun train: --init shipped has a U-Net of" in err and "base channels" in err


@pytest.mark.parametrize("width_args, width", [(["--preset", "medium"], 32), (["--base-channels", "24"], 24)])
def test_train_widens_a_narrower_init(cli_dataset, tmp_path, capsys, width_args, width):
    """``--init shipped`` with a wider U-Net (the medium preset, or the small preset at 24 base channels): the
    shipped 16-channel model widened; a run of no steps saves a model whose logits on a generated state equal the
    shipped model's."""
    out = tmp_path / "wide"
    assert main(["train", "--data", str(cli_dataset), "--epochs", "1", "--batch-size", "8", "--workers", "0",
                 "--rollout-instances", "0", "--init", "shipped", "--max-steps-per-epoch", "0",
                 "--no-bf16", "--out", str(out)] + width_args) == 0
    assert f"widened from 16 to {width} base channels" in capsys.readouterr().err
    wide, shipped = RailgunPolicy.from_pretrained(out / "last"), RailgunPolicy.from_pretrained(None)
    assert wide.model.config.base_channels == width and shipped.model.config.base_channels == 16
    assert wide.model.config.levels == shipped.model.config.levels == 5
    inst = make_instance("random", num_agents=12, seed=4)
    sim = Simulator(inst)
    assert np.allclose(wide.logits(sim), shipped.logits(sim), atol=1e-3)


# ------------------------------------------------------------------------------------------ RL
def test_finetune_and_train_decentralized(tmp_path, capsys):
    init = RailgunPolicy.from_preset("tiny", seed=3, device="cpu").save(tmp_path / "init")
    assert main(["finetune", "--init", str(init), "--out", str(tmp_path / "ft"), "--timesteps", "16", "--map", "random",
                 "--num-agents", "3", "--height", "6", "--width", "6", "--episode-steps", "8", "--n-envs", "2",
                 "--n-steps", "8", "--batch-size", "8", "--n-epochs", "1", "--critic-warmup", "0", "--no-progress"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["timesteps"] == 16 and summary["updates"] == 1 and summary["out"] == str(tmp_path / "ft")
    cfg, _ = load_checkpoint(tmp_path / "ft")
    run = cfg["finetune"]["config"]
    assert (run["map"], run["num_agents"], run["height"], run["n_envs"], run["critic_warmup"]) == ("random", 3, 6, 2, 0)
    assert (tmp_path / "ft" / "value_head.safetensors").exists()

    from railgun_policy.rl.decentralized import DecentralizedPPOPolicy

    assert main(["train-decentralized", "--out", str(tmp_path / "ppo"), "--timesteps", "64", "--num-agents", "4",
                 "--height", "8", "--width", "8", "--episode-steps", "12", "--obs-radius", "2", "--n-envs", "1",
                 "--n-steps", "16", "--batch-size", "32", "--n-epochs", "1", "--no-progress"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["timesteps"] == 64 and summary["out"] == str(tmp_path / "ppo.zip")
    assert DecentralizedPPOPolicy(tmp_path / "ppo.zip").radius == 2
