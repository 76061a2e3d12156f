"""The lock-step driver: a batch gives each episode the trajectory it has alone, whatever the batch size or its
companions' map sizes; episodes are drawn lazily, leave when done or stopped, and are timed."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from railgun_env import Simulator
from railgun_env.generators import make_instance
from railgun_policy.lockstep import RunningEpisode, run_lockstep
from railgun_policy.policy import RailgunPolicy


@pytest.fixture(scope="module")
def policy() -> RailgunPolicy:
    torch.manual_seed(0)
    return RailgunPolicy.from_preset("tiny", seed=0)


INSTANCES = [make_instance("random", 6, seed=s, height=h, width=w, density=0.15)
             for s, (h, w) in enumerate([(12, 12), (12, 12), (20, 9), (12, 12), (20, 9)])]


def _episodes(policy, max_steps: int = 24, record: bool = True):
    for k, inst in enumerate(INSTANCES):
        sim = Simulator(inst, collision_system="soft", max_episode_steps=max_steps)
        yield RunningEpisode(k, sim, policy.episode(True, seed=100 + k), record=record)


@pytest.fixture(scope="module")
def alone(policy) -> list[np.ndarray]:
    """Each episode by the plain loop: no batch, the policy's own forward pass each step."""
    out = []
    for k, inst in enumerate(INSTANCES):
        sim = Simulator(inst, collision_system="soft", max_episode_steps=24)
        episode = policy.episode(True, seed=100 + k)
        hist = [sim.positions]
        while not sim.done:
            sim.step(episode.act(sim))
            hist.append(sim.positions)
        out.append(np.stack(hist))
    return out


@pytest.mark.parametrize("batch_size", [None, 1, 2, 3])
def test_batched_episodes_are_the_episodes_alone(policy, alone, batch_size):
    got = {ep.key: ep.trajectory() for ep in run_lockstep(policy, _episodes(policy), batch_size)}
    assert sorted(got) == list(range(len(INSTANCES)))
    for k in got:
        np.testing.assert_array_equal(got[k], alone[k])
        assert len(got[k]) - 1 <= 24  # the step limit


def test_episodes_are_drawn_lazily_and_stopped_on_request(policy):
    drawn = []

    def counted():
        for ep in _episodes(policy):
            drawn.append(ep.key)
            yield ep

    first_out = None
    runs = run_lockstep(policy, counted(), batch_size=2, stop=lambda ep: len(ep.positions) - 1 >= 3)
    for ep in runs:
        first_out = len(drawn) if first_out is None else first_out
        assert len(ep.positions) == 4 and ep.seconds > 0  # start + 3 steps, then stopped
    assert first_out == 2 and drawn == list(range(len(INSTANCES)))


def test_an_unrecorded_episode_has_no_trajectory(policy):
    (ep,) = run_lockstep(policy, [next(_episodes(policy, record=False))])
    assert ep.sim.done and ep.positions == []
    with pytest.raises(ValueError, match="not recorded"):
        ep.trajectory()


def test_on_step_sees_every_step_of_every_episode_before_stop(policy):
    seen: dict[int, list[int]] = {}

    def on_step(ep):
        seen.setdefault(ep.key, []).append(len(ep.positions) - 1)
        assert ep.episode.last_step is not None  # the shield's record of the step just taken

    out = {ep.key: ep for ep in run_lockstep(policy, _episodes(policy), batch_size=2, on_step=on_step,
                                              stop=lambda ep: seen[ep.key][-1] >= 5)}
    for k, ep in out.items():
        steps = len(ep.positions) - 1
        assert seen[k] == list(range(1, steps + 1)) and steps <= 5
