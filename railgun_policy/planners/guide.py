"""Guides: where LaCAM's configuration generator takes each agent's preference order from.

LaCAM's PIBT classically orders each agent's five actions by the distance of the cell they lead to. A *guide*
replaces that order with one computed for the whole configuration (e.g. from a learned policy, see
`railgun_policy.guide.PolicyGuide`); PIBT, the constraint tree and the search stay the same, so the search
stays complete whatever the guide says. Planners depend only on this protocol (no torch here).

A guide is bound to one instance (map, goals); lifelong planners (``railgun-lns``) pass the goals the agents
head for now. Configurations and goals are flat cells ``row * W + col``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from railgun_env.grid import NUM_ACTIONS


class GuideError(ValueError):
    """A guide that returned preference orders of the wrong shape or content."""


@runtime_checkable
class Guide(Protocol):
    """Preference orders for configurations of one instance.

    ``preferences(configs, goal_cells=None)``: ``configs`` ``(B, N)`` int flat cells (B configurations of the
    instance's N agents), ``goal_cells`` ``(N,)`` the flat goals the agents head for (None: the instance's) ->
    ``(B, N, 5)`` int64, each row a permutation of the actions 0..4, most preferred first. A guide should be a
    pure function of the configuration and goals (the search caches its answer per configuration and calls it
    once per configuration it expands); taking B > 1 lets a guide batch its work.
    """

    def preferences(self, configs: np.ndarray, goal_cells: np.ndarray | None = None) -> np.ndarray: ...


def check_guide_preferences(prefs: np.ndarray, batch: int, n: int) -> np.ndarray:
    """``prefs`` as a C-contiguous ``(batch, n, 5)`` int64 array; `GuideError` naming the problem otherwise."""
    p = np.asarray(prefs)
    if p.shape != (batch, n, NUM_ACTIONS):
        raise GuideError(f"the guide returned preferences of shape {p.shape}, expected {(batch, n, NUM_ACTIONS)}")
    if p.dtype.kind not in "iu":
        raise GuideError(f"the guide returned preferences of dtype {p.dtype}, expected integers")
    p = np.ascontiguousarray(p, dtype=np.int64)
    ok = (np.sort(p, axis=2) == np.arange(NUM_ACTIONS)).all(axis=2)
    if not ok.all():
        b, i = (int(x) for x in np.argwhere(~ok)[0])
        raise GuideError(f"the guide's preferences of agent {i} in configuration {b} are not a permutation of 0..4: "
                         f"{p[b, i].tolist()}")
    return p
