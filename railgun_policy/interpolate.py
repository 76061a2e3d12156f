"""Weight interpolation of two checkpoints of one network ("model soup"): ``w * A + (1 - w) * B``.

Two checkpoints where one was fine-tuned from the other lie in one basin of the loss, and points between them
can keep the strengths of both (Wortsman et al., "Model soups", ICML 2022). Here the shipped weights were
fine-tuned from the earlier ones: the earlier ones act better without the shield, the later ones with it.

    railgun interpolate /path/to/earlier shipped --weight 0.5 --out runs/soup-0.5

Both checkpoints must have the same U-Net config and feature set. Floating-point tensors (weights, biases,
BatchNorm's running statistics) are interpolated; integer buffers (BatchNorm's batch counters, which inference
does not read) are taken from the first checkpoint. The result's ``config.json`` is the second checkpoint's,
with ``"interpolation"`` recording both sources (path and SHA-256 of the weights) and the weight."""

from __future__ import annotations

from pathlib import Path

import torch

from railgun_env.files import file_sha256

from .policy import CheckpointError, RailgunPolicy, checkpoint_folder, checkpoint_label, load_checkpoint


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
    policy = RailgunPolicy.from_pretrained(folders[1])
    policy.model.load_state_dict(state, strict=True)
    meta = {k: v for k, v in cfg_b.items() if k not in ("format", "railgun_version", "model", "feature_set")}
    meta["interpolation"] = {
        "weight_of_first": float(weight),
        "first": {"checkpoint": checkpoint_label(first), "sha256": file_sha256(folders[0] / "model.safetensors")},
        "second": {"checkpoint": checkpoint_label(second), "sha256": file_sha256(folders[1] / "model.safetensors")},
    }
    policy.meta = meta
    return policy.save(out)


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
