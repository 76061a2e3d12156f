"""U-Net policy network: the paper's parameter count, any map size, padding, CPU fast paths, learning."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from railgun_policy.unet import PRESETS, UNet, UNetConfig, UNetConfigError, count_parameters, widen


def test_paper_parameter_count():
    # the number the RAILGUN authors' code prints for 6 input channels and 5 actions
    assert count_parameters(UNet.from_preset("paper", in_channels=6)) == 31_039_621


def test_preset_sizes_are_ordered():
    counts = {name: UNet.from_preset(name, in_channels=12).num_parameters() for name in PRESETS}
    assert 50_000 < counts["tiny"] < 200_000
    assert 1_000_000 < counts["small"] < 3_000_000
    assert 5_000_000 < counts["medium"] < 10_000_000
    assert counts["tiny"] < counts["small"] < counts["medium"] < counts["paper"]


@pytest.mark.parametrize("size", [(5, 5), (33, 46), (17, 3), (1, 1), (32, 32)])
def test_output_shape_matches_input_for_any_size(size):
    torch.manual_seed(0)
    model = UNet.from_preset("tiny", in_channels=6).eval()
    x = torch.randn(2, 6, *size)
    with torch.no_grad():
        y = model(x)
    assert y.shape == (2, 5, *size)
    assert torch.isfinite(y).all()


def test_padding_uses_obstacle_cells():
    model = UNet.from_preset("tiny", in_channels=4, obstacle_channel=2)  # multiple of 8
    x = torch.rand(1, 4, 5, 6) + 2.0  # nothing in the input is 0 or 1
    xp = model.pad_input(x)
    assert xp.shape == (1, 4, 8, 8)
    torch.testing.assert_close(xp[..., :5, :6], x)
    pad = torch.ones(8, 8, dtype=torch.bool)
    pad[:5, :6] = False
    assert (xp[0, 2][pad] == 1).all()
    for k in (0, 1, 3):
        assert (xp[0, k][pad] == 0).all()
    no_obstacle = UNet(UNetConfig(in_channels=4, base_channels=4, levels=3, obstacle_channel=None, border="zeros"))
    assert (no_obstacle.pad_input(x)[0][:, pad] == 0).all()
    assert model.pad_input(torch.zeros(1, 4, 16, 8)).shape == (1, 4, 16, 8)  # already a multiple: untouched


def test_obstacle_border_equals_zero_padding_of_a_walled_map():
    """With border='obstacle' the first convolution sees walls beyond the map: its output must equal an unpadded
    convolution of the map surrounded by an explicit ring of obstacle cells, built here by hand."""
    torch.manual_seed(0)
    walled = UNet.from_preset("tiny", in_channels=3, obstacle_channel=0).eval()
    assert walled.config.border == "obstacle"
    x = torch.rand(2, 3, 6, 6)
    x[:, 0] = (x[:, 0] > 0.7).float()
    with torch.no_grad():
        out = walled(x)
        conv = walled.inc[0]
        ring = torch.zeros(2, 3, 10, 10)
        ring[:, :, 1:9, 1:9] = walled.pad_input(x)
        ring[:, 0, 0, :] = ring[:, 0, -1, :] = ring[:, 0, :, 0] = ring[:, 0, :, -1] = 1.0
        expected_first = torch.nn.functional.conv2d(ring, conv.weight)
        got_first = conv(walled.add_border(walled.pad_input(x)))
    torch.testing.assert_close(got_first, expected_first)
    assert out.shape == (2, 5, 6, 6)
    # a corner cell's first-layer input: obstacle channel 1 on the 5 outside neighbours
    xb = walled.add_border(walled.pad_input(x))
    assert xb[0, 0, 0, :3].tolist() == [1.0, 1.0, 1.0] and xb[0, 0, :3, 0].tolist() == [1.0, 1.0, 1.0]
    assert (xb[:, 1:, 0, :] == 0).all() and (xb[:, 1:, :, 0] == 0).all()


def test_border_zeros_for_old_configs_and_same_parameters():
    old = {k: v for k, v in UNetConfig.preset("tiny", in_channels=3).to_dict().items() if k != "border"}
    assert UNetConfig.from_dict(old).border == "zeros"
    a = UNet(UNetConfig.preset("tiny", in_channels=3))
    b = UNet(UNetConfig.preset("tiny", in_channels=3, border="zeros"))
    b.load_state_dict(a.state_dict())  # same parameter shapes
    with pytest.raises(UNetConfigError, match="border"):
        UNetConfig.preset("tiny", in_channels=3, border="mirror")
    with pytest.raises(UNetConfigError, match="obstacle_channel"):
        UNetConfig(in_channels=3, obstacle_channel=None)


def test_channels_last_and_bf16_autocast():
    torch.manual_seed(0)
    model = UNet.from_preset("tiny", in_channels=6).eval()
    x = torch.randn(3, 6, 13, 20)
    with torch.no_grad():
        ref = model(x)
        cl = model.to(memory_format=torch.channels_last)(x.contiguous(memory_format=torch.channels_last))
        with torch.autocast("cpu", dtype=torch.bfloat16):
            bf = model(x.contiguous(memory_format=torch.channels_last))
    torch.testing.assert_close(cl, ref, rtol=1e-4, atol=1e-4)
    assert bf.shape == ref.shape
    # bf16 keeps ~3 significant digits: the logits agree to a few percent of their spread
    assert (bf.float() - ref).abs().max() < 0.1 * ref.abs().max() + 0.05


def test_tiny_model_overfits_one_batch():
    torch.manual_seed(0)
    model = UNet.from_preset("tiny", in_channels=6)
    x = torch.randn(4, 6, 8, 8)
    target = torch.full((4, 8, 8), -1, dtype=torch.long)  # loss only at "agent" cells, as in training
    cells = torch.rand(4, 8, 8) < 0.3
    target[cells] = torch.randint(0, 5, (int(cells.sum()),))
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(30):
        loss = F.cross_entropy(model(x), target, ignore_index=-1)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]


def test_config_validation_and_round_trip():
    cfg = UNetConfig.preset("small", in_channels=12)
    assert UNetConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.multiple == 16
    with pytest.raises(UNetConfigError, match="obstacle_channel"):
        UNetConfig(in_channels=3, obstacle_channel=3)
    with pytest.raises(UNetConfigError, match="unknown U-Net preset"):
        UNetConfig.preset("huge")
    with pytest.raises(UNetConfigError, match="unknown U-Net config keys"):
        UNetConfig.from_dict({"in_channels": 6, "width": 3})
    with pytest.raises(UNetConfigError, match="expected input"):
        UNet.from_preset("tiny", in_channels=6)(torch.zeros(1, 5, 8, 8))


def _eval_model(levels: int, seed: int = 0) -> UNet:
    """A tiny U-Net in eval mode with non-trivial BatchNorm statistics."""
    torch.manual_seed(seed)
    model = UNet(UNetConfig(in_channels=4, base_channels=4, levels=levels, obstacle_channel=0))
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 1.5)
    return model.eval()


@pytest.mark.parametrize("levels", [2, 3])
def test_receptive_radius_bounds_the_influence_of_one_input_cell(levels):
    """Change one input cell in the middle of a map: only outputs within `receptive_radius` rows change."""
    model = _eval_model(levels)
    m = model.config.multiple
    h = 4 * (model.config.receptive_radius + m)
    h -= h % m
    x = torch.randn(1, 4, h, m * 2)
    y = x.clone()
    y[0, 1, h // 2, m] += 5.0
    with torch.no_grad():
        diff = (model(x) - model(y)).abs().amax(dim=(0, 1, 3))
    rows = torch.nonzero(diff > 0).flatten()
    assert len(rows) > 0
    assert int((rows - h // 2).abs().max()) <= model.config.receptive_radius


@pytest.mark.parametrize("levels,band", [(3, 8), (3, 24), (2, 4)])
def test_row_bands_equal_the_whole_map_pass(levels, band):
    from railgun_policy.unet import tiled_forward

    model = _eval_model(levels, seed=1)
    m = model.config.multiple
    x = torch.randn(2, 4, 20 * m, 3 * m)
    x[:, 0] = (x[:, 0] > 0.8).float()
    with torch.no_grad():
        whole = model(x)
        bands = tiled_forward(model, x, band)
    assert bands.shape == whole.shape
    torch.testing.assert_close(bands, whole, rtol=1e-5, atol=1e-5)
    with pytest.raises(UNetConfigError, match="padded"):
        tiled_forward(model, x[..., 1:, :], band)


def _perturbed(model: UNet, seed: int) -> UNet:
    """Random BatchNorm affine parameters and running statistics, so that a copy error shows in either mode."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for mod in model.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                mod.weight.copy_(torch.randn(mod.weight.shape, generator=g))
                mod.bias.copy_(torch.randn(mod.bias.shape, generator=g))
                mod.running_mean.copy_(torch.randn(mod.running_mean.shape, generator=g))
                mod.running_var.copy_(torch.rand(mod.running_var.shape, generator=g) + 0.5)
    return model


@pytest.mark.parametrize("levels, base, wider", [(1, 4, 8), (3, 4, 8), (4, 8, 20)])
def test_widened_unet_computes_the_same_logits(levels, base, wider):
    torch.manual_seed(levels)
    narrow = _perturbed(UNet(UNetConfig(base_channels=base, levels=levels)), seed=levels)
    wide = widen(narrow, wider, seed=5)
    assert wide.config.base_channels == wider and wide.config.levels == levels
    assert count_parameters(wide) == count_parameters(UNet(UNetConfig(base_channels=wider, levels=levels)))
    x = torch.rand(2, 12, 11, 19)
    x[:, 0] = (x[:, 0] > 0.7).float()
    for train_mode in (False, True):  # running statistics, then batch statistics
        narrow.train(train_mode)
        wide.train(train_mode)
        with torch.no_grad():
            assert torch.allclose(wide(x), narrow(x), atol=1e-4), train_mode


def test_widened_channels_learn():
    """The new channels' outgoing weights start at zero but get gradients at once, so after a few steps the added
    width changes the logits; the narrow model's weights are not shared with the wide copy."""
    torch.manual_seed(0)
    narrow = UNet(UNetConfig(base_channels=4, levels=3))
    before = {k: v.clone() for k, v in narrow.state_dict().items()}
    wide = widen(narrow, 8)
    x = torch.rand(4, 12, 8, 8)
    target = torch.randint(0, 5, (4, 8, 8))
    loss = F.cross_entropy(wide(x), target)
    loss.backward()
    head_grad_new = wide.head.weight.grad[:, 4:]
    assert head_grad_new.abs().sum() > 0  # the head's zero weights from the new channels have a gradient
    opt = torch.optim.SGD(wide.parameters(), lr=0.5)
    opt.step()
    assert (wide.head.weight[:, 4:] != 0).any()
    assert all(torch.equal(v, narrow.state_dict()[k]) for k, v in before.items())


def test_widen_refuses_a_narrower_target():
    with pytest.raises(UNetConfigError, match="narrower"):
        widen(UNet(UNetConfig(base_channels=8, levels=2)), 4)
