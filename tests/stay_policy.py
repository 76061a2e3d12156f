"""A hand-made policy for hand-worked shield tests: the tiny U-Net with zero head weights and a large stay bias."""

from __future__ import annotations

import torch

from railgun_policy.policy import RailgunPolicy


def always_stay_policy() -> RailgunPolicy:
    """A policy that puts almost all probability on 'stay' everywhere (logit 10 for stay, 0 for each move)."""
    pol = RailgunPolicy.from_preset("tiny", device="cpu", seed=0)
    with torch.no_grad():
        pol.model.head.weight.zero_()
        pol.model.head.bias.copy_(torch.tensor([10.0, 0.0, 0.0, 0.0, 0.0]))
    return pol
