"""The shield's rule switch: an agent without progress for ``rule_switch`` steps plans under the other
step-aside rule (and back after another ``rule_switch`` steps), hand-worked on a corridor with a side pocket."""

from __future__ import annotations

import numpy as np

from railgun_policy.policy import RailgunPolicy
from railgun_policy.settings import SamplingConfig, ShieldConfig

# row 0: # . #      the pocket (0, 1)
# row 1: . . .      P at (1, 0) heading for (1, 2); Q at (1, 1) heading for (1, 0)
OBSTACLES = np.array([[True, False, True], [False, False, False]])
POSITIONS = np.array([[1, 0], [1, 1]])  # P, Q
GOALS = np.array([[1, 2], [1, 0]])
UP, RIGHT = 1, 4


def _logits() -> np.ndarray:
    """Both agents' policy prefers moving right (Q would be pushed along in front of P)."""
    lg = np.zeros((5, 2, 3), dtype=np.float32)
    lg[RIGHT] = 3.0
    return lg


def _q_action(rule_switch: int, stall_before: int, step_aside: bool = True) -> int:
    """Q's action at the second step of an episode, with Q's no-progress count set to ``stall_before`` after
    the first step (the second step counts one more step without progress). The switch of the progress fallback
    (``switch_fallback``, tests/test_policy.py) is off: a stalled Q keeps PIBT's distance order in every period,
    so only the step-aside rule changes."""
    policy = RailgunPolicy.from_preset("tiny", device="cpu")
    episode = policy.episode(ShieldConfig(rule_switch=rule_switch, step_aside=step_aside, switch_fallback=False),
                             SamplingConfig(action_mode="argmax"), seed=0)
    state = (OBSTACLES, POSITIONS, GOALS)
    episode.act(state, logits=_logits())
    episode.state.stall[1] = stall_before
    return int(episode.act(state, logits=_logits())[1])


def test_rule_switch_hand_worked():
    # P (farther from its goal: higher PIBT priority) enters Q's cell; Q cannot go left (a swap with P) nor stay.
    # Stepping aside, Q takes the pocket (no closer cell exists; the pocket is off P's way, (1, 2) is on it).
    # Plain PIBT keeps Q's own order: distance ties broken by the policy, which prefers right.
    assert _q_action(rule_switch=0, stall_before=8) == UP
    assert _q_action(rule_switch=0, stall_before=8, step_aside=False) == RIGHT
    # with rule_switch=8: 6 steps without progress keep the default rule, 9 switch to the other one, 17 back
    assert _q_action(rule_switch=8, stall_before=5) == UP
    assert _q_action(rule_switch=8, stall_before=8) == RIGHT
    assert _q_action(rule_switch=8, stall_before=16) == UP
    # the switch goes both ways: with step-aside off by default, a stalled agent tries stepping aside
    assert _q_action(rule_switch=8, stall_before=8, step_aside=False) == UP


def test_rule_switch_raises_the_priority_of_a_switching_agent():
    policy = RailgunPolicy.from_preset("tiny", device="cpu")
    for stall_before, raised in ((6, False), (7, True), (8, False), (15, True)):
        episode = policy.episode(ShieldConfig(rule_switch=8), SamplingConfig(action_mode="argmax"), seed=0)
        state = (OBSTACLES, POSITIONS, GOALS)
        episode.act(state, logits=_logits())
        before = episode.priorities.copy()
        episode.state.stall[1] = stall_before
        episode.act(state, logits=_logits())
        gain = episode.priorities - before  # PIBT's +1 per step off goal, plus the switch's raise
        assert gain[0] == 1.0
        assert (1.0 < gain[1] < 9.0) if raised else gain[1] == 1.0
