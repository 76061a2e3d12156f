"""Weight interpolation of two checkpoints of one network ("model soup"): ``w * A + (1 - w) * B``.

A checkpoint and one fine-tuned from it lie in one basin of the loss, and points between them can keep
strengths of both (weight-space ensembles, WiSE-FT: Wortsman et al., CVPR 2022); measured on the shipped
weights and their predecessor in docs/training.md ("Weight interpolation").

    railgun interpolate /path/to/earlier shipped --weight 0.5 --out runs/soup-0.5

Both checkpoints must have the same U-Net config and feature set. Floating-point tensors (weights, biases,
BatchNorm's running statistics) are interpolated; integer buffers (BatchNorm's batch counters, which inference
does not read) are taken from the first checkpoint. The result's ``config.json`` records the weight and both
sources under ``"interpolation"`` (path, SHA-256 of the weights, and each source's own training record and
metrics, which describe that source, not the result); its other entries come from the second checkpoint."""

from __future__ import annotations

from pathlib import Path

import torch

from railgun_env.files import file_sha256

from .policy import CheckpointError, checkpoint_folder, checkpoint_label, load_checkpoint, save_checkpoint
from .unet import UNet, UNetConfig


def interpolate_state(first: dict[str, torch.Tensor], second: dict[str, torch.Tensor],
                      weight: float) -> dict[str, torch.Tensor]:
    """``weight * first + (1 - weight) * second`` per floating-point tensor (computed in float64, stored in each
    tensor's dtype); integer tensors come from ``first``. Both dicts must have the same names and shapes."""
    if not 0.0 <= weight <= 1.0:
        raise ValueError(f"interpolation weight must be in [0, 1], got {weight}")
    if set(first) != set(second):
        differ = sorted(set(first) ^ set(second))
        raise ValueError(f"the checkpoints hold different tensors, e.g. {differ[:3]}")
    out = {}
    for name, a in first.items():
        b = second[name]
        if a.shape != b.shape:
            raise ValueError(f"tensor {name} is {list(a.shape)} in one checkpoint and {list(b.shape)} in the other")
        if a.is_floating_point():
            mixed = weight * a.double() + (1.0 - weight) * b.double()
            out[name] = mixed.to(a.dtype)
        else:
            out[name] = a.clone()
    return out


def interpolate_checkpoints(first: str | Path | None, second: str | Path | None, weight: float,
                            out: str | Path) -> Path:
    """Write the checkpoint ``weight * first + (1 - weight) * second`` into ``out`` (atomically, file by file)
    and return it. ``first`` / ``second``: checkpoint folders or shipped names (``"shipped"``, None). A
    `CheckpointError` names what does not match (U-Net config, feature set)."""
    folders = [checkpoint_folder(first), checkpoint_folder(second)]
    (cfg_a, state_a), (cfg_b, state_b) = (load_checkpoint(f) for f in folders)
    for key in ("model", "feature_set"):
        if cfg_a[key] != cfg_b[key]:
            raise CheckpointError(f"cannot interpolate {folders[0]} and {folders[1]}: their {key!r} differ "
                                  f"({cfg_a[key]} against {cfg_b[key]})")
    try:
        state = interpolate_state(state_a, state_b, float(weight))
    except ValueError as exc:
        raise CheckpointError(f"cannot interpolate {folders[0]} and {folders[1]}: {exc}") from exc
    model = UNet(UNetConfig.from_dict(cfg_b["model"]))
    model.load_state_dict(state, strict=True)
    own = ("format", "railgun_version", "model", "feature_set", "train", "metrics", "interpolation")
    meta = {k: v for k, v in cfg_b.items() if k not in own}

    def source(name, folder, cfg):
        kept = {k: cfg[k] for k in ("train", "metrics", "interpolation") if k in cfg}
        return {"checkpoint": checkpoint_label(name), "sha256": file_sha256(folder / "model.safetensors"), **kept}

    meta["interpolation"] = {"weight_of_first": float(weight), "first": source(first, folders[0], cfg_a),
                             "second": source(second, folders[1], cfg_b)}
    return save_checkpoint(out, model, cfg_b["feature_set"]["name"], meta)


# ------------------------------------------------------------------------------------------ command line


def add_arguments(ap) -> None:
    """Arguments of ``railgun interpolate``."""
    ap.add_argument("first", help="checkpoint folder (or 'shipped'): gets --weight")
    ap.add_argument("second", help="checkpoint folder (or 'shipped'): gets 1 - --weight")
    ap.add_argument("--weight", type=float, required=True, help="weight of the first checkpoint, in [0, 1]")
    ap.add_argument("--out", required=True, help="folder of the new checkpoint")


def main(args) -> int:
    """``railgun interpolate``."""
    folder = interpolate_checkpoints(args.first, args.second, args.weight, args.out)
    print(f"{folder}: {args.weight:g} x {args.first} + {1 - args.weight:g} x {args.second}")
    return 0
