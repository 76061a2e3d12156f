"""The map-based U-Net policy: ``(B, C, H, W)`` features -> ``(B, 5, H, W)`` action logits, one pass for all agents.

Architecture (RAILGUN's, after Ronneberger et al.): ``levels`` resolutions; at each, a DoubleConv
``(3x3 conv (no bias) -> BatchNorm -> ReLU) x 2``; 2x2 max-pool down; ``ConvTranspose2d(k=2, s=2)`` up (halving the
channels), concatenation with the skip connection, DoubleConv; a 1x1 conv head to 5 action logits. Channels start at
``base_channels`` and double per level (paper: 64 ... 1024 over 5 levels; 31,039,621 parameters with 6 inputs).

Any map size works: the input is padded at the bottom and right to a multiple of ``2 ** (levels - 1)`` with
obstacle cells (the feature set's obstacle channel = 1, every other channel 0) and the output is cropped back.

Map border (``border="obstacle"``, the default): the first convolution sees a ring of obstacle cells around the
map instead of zero padding, so a cell on the map's edge looks exactly like a cell next to a wall. With zero padding
(``border="zeros"``, checkpoints made before this option) the outside reads as free, agent-less space that no
training map shows next to a free cell: the shipped small model trained that way stayed put with probability 0.85
on top-left corner cells of POGEMA maps. Both borders have the same parameters.

CPU speed: ``model.to(memory_format=torch.channels_last)`` and ``torch.autocast("cpu", dtype=torch.bfloat16)`` are
both supported (see ``benchmarks/model_speed.py``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import torch
import torch.nn as nn
import torch.nn.functional as F

__all__ = ["PRESETS", "UNet", "UNetConfig", "UNetConfigError", "count_parameters", "tiled_forward", "widen"]


BORDERS = ("obstacle", "zeros")
MAX_LEVELS = 12  # the internal size is a multiple of 2 ** (levels - 1): 2048 cells at 12 levels


class UNetConfigError(ValueError):
    """An impossible U-Net configuration or an input that does not fit the model."""


@dataclass(frozen=True)
class UNetConfig:
    """U-Net hyper-parameters.

    ``obstacle_channel``: the input channel set to 1 on padding cells (None: pad every channel with 0);
    ``border``: what the first convolution sees beyond the map, ``"obstacle"`` cells or ``"zeros"``.
    """

    in_channels: int = 12
    out_channels: int = 5
    base_channels: int = 64
    levels: int = 5
    obstacle_channel: int | None = 0
    bn_momentum: float = 0.1
    border: str = "obstacle"

    def __post_init__(self) -> None:
        for name in ("in_channels", "out_channels", "base_channels", "levels"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise UNetConfigError(f"{name} must be an integer, got {value!r}")
        if self.obstacle_channel is not None and (isinstance(self.obstacle_channel, bool)
                                                  or not isinstance(self.obstacle_channel, int)):
            raise UNetConfigError(f"obstacle_channel must be an integer or None, got {self.obstacle_channel!r}")
        if isinstance(self.bn_momentum, bool) or not isinstance(self.bn_momentum, (int, float)) \
                or not 0.0 <= self.bn_momentum <= 1.0:
            raise UNetConfigError(f"bn_momentum must be a number in [0, 1], got {self.bn_momentum!r}")
        if not isinstance(self.border, str) or self.border not in BORDERS:
            raise UNetConfigError(f"border must be one of {BORDERS}, got {self.border!r}")
        if self.border == "obstacle" and self.obstacle_channel is None:
            raise UNetConfigError("border='obstacle' needs an obstacle_channel")
        if self.in_channels < 1 or self.out_channels < 1:
            raise UNetConfigError(f"in_channels and out_channels must be >= 1, got {self.in_channels}, {self.out_channels}")
        if self.base_channels < 1:
            raise UNetConfigError(f"base_channels must be >= 1, got {self.base_channels}")
        if not 1 <= self.levels <= MAX_LEVELS:
            raise UNetConfigError(f"levels must be in 1..{MAX_LEVELS}, got {self.levels}")
        if self.obstacle_channel is not None and not 0 <= self.obstacle_channel < self.in_channels:
            raise UNetConfigError(f"obstacle_channel {self.obstacle_channel} is not one of the {self.in_channels} input channels")

    @property
    def multiple(self) -> int:
        """Spatial sizes the network runs at internally are multiples of this (``2 ** (levels - 1)``)."""
        return 2 ** (self.levels - 1)

    @property
    def receptive_radius(self) -> int:
        """How far (in cells, along rows or columns) an output cell can see into the input: an upper bound of
        the receptive field's half-width. Each 3x3 convolution adds its level's stride, each 2x2 pooling and
        each up-sampling half the coarser stride (rounded up)."""
        r, stride = 2, 1  # the input DoubleConv
        for _ in range(self.levels - 1):
            r += stride  # 2x2 max-pool
            stride *= 2
            r += 2 * stride
        for _ in range(self.levels - 1):
            stride //= 2
            r += stride + 2 * stride  # transposed convolution, then the DoubleConv
        return r

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "UNetConfig":
        if not isinstance(d, dict):
            raise UNetConfigError(f"a U-Net config must be a JSON object, got {type(d).__name__}")
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise UNetConfigError(f"unknown U-Net config keys {sorted(unknown)}")
        # configs written before the border option were trained with zero padding
        return cls(**{"border": "zeros", **d})

    @classmethod
    def preset(cls, name: str, in_channels: int = 12, obstacle_channel: int | None = 0, **overrides) -> "UNetConfig":
        """A named preset (see `PRESETS`) for ``in_channels`` input channels."""
        if name not in PRESETS:
            raise UNetConfigError(f"unknown U-Net preset {name!r}; known: {sorted(PRESETS)}")
        base = PRESETS[name]
        return replace(cls(in_channels=in_channels, obstacle_channel=obstacle_channel, **base), **overrides)


PRESETS: dict[str, dict] = {
    "paper": {"base_channels": 64, "levels": 5},  # 31.0M parameters, RAILGUN's network
    "medium": {"base_channels": 32, "levels": 5},  # ~7.8M
    "small": {"base_channels": 16, "levels": 5},  # ~1.9M
    "tiny": {"base_channels": 8, "levels": 4},  # ~0.12M, for tests
}
"""Preset name -> `UNetConfig` fields (besides in/out channels)."""


class DoubleConv(nn.Sequential):
    """(3x3 conv -> BatchNorm -> ReLU) x 2; spatial size kept."""

    def __init__(self, cin: int, cout: int, momentum: float, first_padding: int = 1) -> None:
        super().__init__(
            nn.Conv2d(cin, cout, 3, padding=first_padding, bias=False),
            nn.BatchNorm2d(cout, momentum=momentum),
            nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout, momentum=momentum),
            nn.ReLU(inplace=True),
        )


class Up(nn.Module):
    """ConvTranspose2d(k=2, s=2) halving the channels, concatenation with the skip, DoubleConv."""

    def __init__(self, cin: int, cout: int, momentum: float) -> None:
        super().__init__()
        self.up = nn.ConvTranspose2d(cin, cin // 2, kernel_size=2, stride=2)
        self.conv = DoubleConv(cin // 2 + cout, cout, momentum)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return self.conv(torch.cat([skip, self.up(x)], dim=1))


class UNet(nn.Module):
    """U-Net policy. ``forward(x (B, C, H, W)) -> logits (B, 5, H, W)`` for any ``H, W >= 1``."""

    def __init__(self, config: UNetConfig) -> None:
        super().__init__()
        self.config = config
        widths = [config.base_channels * 2**i for i in range(config.levels)]
        m = config.bn_momentum
        # with an obstacle border the input arrives padded by one ring, so the first convolution pads nothing
        self.inc = DoubleConv(config.in_channels, widths[0], m, first_padding=0 if config.border == "obstacle" else 1)
        self.down = nn.ModuleList(DoubleConv(widths[i], widths[i + 1], m) for i in range(config.levels - 1))
        self.up = nn.ModuleList(Up(widths[i + 1], widths[i], m) for i in reversed(range(config.levels - 1)))
        self.head = nn.Conv2d(widths[0], config.out_channels, kernel_size=1)

    @classmethod
    def from_preset(cls, name: str, in_channels: int = 12, obstacle_channel: int | None = 0, **overrides) -> "UNet":
        return cls(UNetConfig.preset(name, in_channels, obstacle_channel, **overrides))

    def num_parameters(self) -> int:
        return count_parameters(self)

    def pad_input(self, x: torch.Tensor) -> torch.Tensor:
        """Pad ``(B, C, H, W)`` at the bottom / right to multiples of ``config.multiple`` with obstacle cells."""
        cfg = self.config
        h, w = x.shape[-2:]
        ph, pw = (-h) % cfg.multiple, (-w) % cfg.multiple
        if ph == 0 and pw == 0:
            return x
        xp = F.pad(x, (0, pw, 0, ph))
        if cfg.obstacle_channel is not None:
            k = cfg.obstacle_channel
            xp[:, k, h:, :] = 1.0
            xp[:, k, :, w:] = 1.0
        return xp

    def add_border(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C, H, W)`` -> ``(B, C, H + 2, W + 2)``: one ring of obstacle cells around the map."""
        xb = F.pad(x, (1, 1, 1, 1))
        k = self.config.obstacle_channel
        xb[:, k, 0, :] = 1.0
        xb[:, k, -1, :] = 1.0
        xb[:, k, :, 0] = 1.0
        xb[:, k, :, -1] = 1.0
        return xb

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        if x.ndim != 4 or x.shape[1] != cfg.in_channels:
            raise UNetConfigError(f"expected input (B, {cfg.in_channels}, H, W), got shape {tuple(x.shape)}")
        h, w = x.shape[-2:]
        if h == 0 or w == 0:
            raise UNetConfigError(f"empty map {h}x{w}")
        xp = self.pad_input(x)
        y = self.inc(self.add_border(xp) if cfg.border == "obstacle" else xp)
        skips = []
        for block in self.down:
            skips.append(y)
            y = block(F.max_pool2d(y, 2))
        for block in self.up:
            y = block(y, skips.pop())
        return self.head(y)[..., :h, :w]


def tiled_forward(model: UNet, x: torch.Tensor, band_rows: int) -> torch.Tensor:
    """``model(x)`` computed in row bands of about ``band_rows`` rows, for maps whose activations do not fit.

    ``x`` ``(B, C, H, W)`` must already be padded to multiples of ``config.multiple`` (as `RailgunPolicy` does).
    Each band is run with a halo of at least the receptive radius above and below (rounded up to the
    multiple, so pooling windows align with the whole-map pass) and only its core rows are kept, so the
    result equals the whole-map pass up to floating-point rounding; peak activation memory scales with
    ``band_rows + 2 * halo`` instead of ``H``.
    """
    cfg = model.config
    m = cfg.multiple
    h = x.shape[-2]
    if h % m or x.shape[-1] % m:
        raise UNetConfigError(f"tiled_forward needs a map padded to multiples of {m}, got {tuple(x.shape[-2:])}")
    band = max(m, band_rows - band_rows % m)
    if band >= h:
        return model(x)
    halo = -(-cfg.receptive_radius // m) * m
    out = torch.empty((x.shape[0], cfg.out_channels) + tuple(x.shape[-2:]), dtype=torch.float32, device=x.device)
    for start in range(0, h, band):
        stop = min(h, start + band)
        lo, hi = max(0, start - halo), min(h, stop + halo)
        y = model(x[..., lo:hi, :])
        out[..., start:stop, :] = y[..., start - lo : stop - lo, :].float()
    return out


def widen(model: UNet, base_channels: int, seed: int = 0) -> UNet:
    """A wider U-Net (``base_channels`` at the first level, the same levels and inputs) computing the same function.

    Each layer's old channels are the first ones of its wider block; every weight from a new channel into an old
    one is zero and the head reads only old channels, so the logits are those of ``model`` (up to rounding), in
    training mode (BatchNorm's statistics are per channel) and in evaluation mode alike. The new channels keep
    their random initialisation (``seed``); their outgoing weights are zero at first and get gradients from the
    first step, so training can use the added width from the smaller model's starting point.
    """
    old = model.config
    if base_channels < old.base_channels:
        raise UNetConfigError(f"widen: {base_channels} base channels is narrower than the model's {old.base_channels}")
    with torch.random.fork_rng(devices=[]):  # the caller's random stream is left as it was
        torch.manual_seed(seed)
        wide = UNet(replace(old, base_channels=base_channels))
    device = next(model.parameters()).device
    wide = wide.to(device)
    old_w = [old.base_channels * 2**i for i in range(old.levels)]
    new_w = [base_channels * 2**i for i in range(old.levels)]

    def first(c: int) -> torch.Tensor:
        return torch.arange(c, device=device)

    def copy_conv(dst: nn.Conv2d, src: nn.Conv2d, out_idx: torch.Tensor, in_idx: torch.Tensor) -> None:
        dst.weight[out_idx] = 0.0
        dst.weight[out_idx[:, None], in_idx[None, :]] = src.weight
        if src.bias is not None:
            dst.bias[out_idx] = src.bias

    def copy_norm(dst: nn.BatchNorm2d, src: nn.BatchNorm2d, idx: torch.Tensor) -> None:
        for name in ("weight", "bias", "running_mean", "running_var"):
            getattr(dst, name)[idx] = getattr(src, name)
        dst.num_batches_tracked.copy_(src.num_batches_tracked)

    def copy_double(dst: DoubleConv, src: DoubleConv, in_idx: torch.Tensor, c_old: int) -> None:
        out_idx = first(c_old)
        copy_conv(dst[0], src[0], out_idx, in_idx)
        copy_norm(dst[1], src[1], out_idx)
        copy_conv(dst[3], src[3], out_idx, out_idx)
        copy_norm(dst[4], src[4], out_idx)

    with torch.no_grad():
        copy_double(wide.inc, model.inc, first(old.in_channels), old_w[0])
        for i, (dst, src) in enumerate(zip(wide.down, model.down)):
            copy_double(dst, src, first(old_w[i]), old_w[i + 1])
        for j, (dst, src) in enumerate(zip(wide.up, model.up)):
            i = old.levels - 2 - j  # this block's output level
            up_out, up_in = first(old_w[i]), first(old_w[i + 1])
            # ConvTranspose2d weights are (in, out, k, k)
            dst.up.weight[:, up_out] = 0.0
            dst.up.weight[up_in[:, None], up_out[None, :]] = src.up.weight
            dst.up.bias[up_out] = src.up.bias
            # the block's input is [skip, upsampled]: old channels first in each half
            concat_idx = torch.cat([first(old_w[i]), new_w[i] + first(old_w[i])])
            copy_double(dst.conv, src.conv, concat_idx, old_w[i])
        copy_conv(wide.head, model.head, first(old.out_channels), first(old_w[0]))
    return wide


def count_parameters(model: nn.Module, trainable_only: bool = False) -> int:
    """Number of parameters (BatchNorm running statistics are buffers and are not counted)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)
