"""Weight interpolation of two checkpoints (`railgun interpolate`): hand-worked values, sources recorded,
mismatches refused with a message naming them."""

import json

import pytest
import torch

from railgun_env.files import file_sha256
from railgun_policy.cli import main as cli_main
from railgun_policy.interpolate import interpolate_checkpoints, interpolate_state
from railgun_policy.policy import CheckpointError, RailgunPolicy, load_checkpoint


def constant_checkpoint(folder, value: float, preset: str = "tiny"):
    """A checkpoint whose every floating-point tensor holds ``value`` (integer buffers keep their counts)."""
    policy = RailgunPolicy.from_preset(preset)
    with torch.no_grad():
        for tensor in policy.model.state_dict().values():
            if tensor.is_floating_point():
                tensor.fill_(value)
    policy.save(folder)
    return folder


def test_interpolated_tensors_are_the_weighted_mean(tmp_path):
    a = constant_checkpoint(tmp_path / "a", 1.0)
    b = constant_checkpoint(tmp_path / "b", 3.0)
    out = interpolate_checkpoints(a, b, 0.25, tmp_path / "soup")
    config, state = load_checkpoint(out)
    floats = [t for t in state.values() if t.is_floating_point()]
    assert floats and all(torch.all(t == 2.5) for t in floats)  # 0.25 * 1 + 0.75 * 3
    record = config["interpolation"]
    assert record["weight_of_first"] == 0.25
    assert record["first"]["sha256"] == file_sha256(a / "model.safetensors")
    assert record["second"]["sha256"] == file_sha256(b / "model.safetensors")
    assert "metrics" not in config  # the sources' metrics describe the sources, and stay under "interpolation"
    RailgunPolicy.from_pretrained(out)  # loads as any checkpoint


def test_end_points_reproduce_the_inputs(tmp_path):
    a = RailgunPolicy.from_preset("tiny", seed=1)
    b = RailgunPolicy.from_preset("tiny", seed=2)
    sa, sb = a.model.state_dict(), b.model.state_dict()
    for name, t in interpolate_state(sa, sb, 1.0).items():
        assert torch.equal(t, sa[name]), name
    for name, t in interpolate_state(sa, sb, 0.0).items():
        if t.is_floating_point():
            assert torch.equal(t, sb[name]), name
        else:  # integer buffers (batch counters) come from the first checkpoint
            assert torch.equal(t, sa[name]), name


def test_integer_buffers_come_from_the_first():
    first = {"w": torch.tensor([2.0]), "count": torch.tensor(7)}
    second = {"w": torch.tensor([4.0]), "count": torch.tensor(100)}
    mixed = interpolate_state(first, second, 0.5)
    assert mixed["w"].item() == 3.0 and mixed["count"].item() == 7


@pytest.mark.parametrize("weight", [-0.1, 1.5])
def test_weight_outside_unit_interval_is_refused(tmp_path, weight):
    a = constant_checkpoint(tmp_path / "a", 1.0)
    with pytest.raises(CheckpointError, match=r"must be in \[0, 1\]"):
        interpolate_checkpoints(a, a, weight, tmp_path / "soup")
    assert not (tmp_path / "soup").exists()


def test_different_networks_are_refused(tmp_path):
    a = constant_checkpoint(tmp_path / "a", 1.0, preset="tiny")
    b = constant_checkpoint(tmp_path / "b", 1.0, preset="small")
    with pytest.raises(CheckpointError, match="'model' differ"):
        interpolate_checkpoints(a, b, 0.5, tmp_path / "soup")


def test_command_line(tmp_path, capsys):
    a = constant_checkpoint(tmp_path / "a", -2.0)
    b = constant_checkpoint(tmp_path / "b", 2.0)
    rc = cli_main(["interpolate", str(a), str(b), "--weight", "0.5", "--out", str(tmp_path / "soup")])
    assert rc == 0
    _, state = load_checkpoint(tmp_path / "soup")
    assert all(torch.all(t == 0.0) for t in state.values() if t.is_floating_point())
    config = json.loads((tmp_path / "soup" / "config.json").read_text())
    assert config["interpolation"]["first"]["checkpoint"] == str(a.resolve())
    assert "0.5 x" in capsys.readouterr().out
    assert cli_main(["interpolate", str(a), str(tmp_path / "missing"), "--weight", "0.5",
                     "--out", str(tmp_path / "x")]) != 0
