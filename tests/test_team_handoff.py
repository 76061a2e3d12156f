"""The shield's team handoff (``ShieldConfig.team_patience``): a team without progress plans as pibt-aside until
an agent first reaches its goal. Hand-worked episodes under a policy that always stays, with the per-agent
fallbacks off, so only the handoff can move anyone."""

from __future__ import annotations

import pytest

from railgun_env import Instance, Simulator, parse_pogema_map
from railgun_policy.settings import SamplingConfig, SettingsError, ShieldConfig
from stay_policy import always_stay_policy


def _shield(team_patience: int) -> ShieldConfig:
    # no distance bias, no progress fallback, no rule switch, no rescue plans: the policy's "stay" rules unless the
    # team is handed off
    return ShieldConfig(patience=0, fallback_hold=0, distance_weight=0.0, rule_switch=0, team_patience=team_patience,
                        rescue_patience=0)


def _run(inst: Instance, shield: ShieldConfig, steps: int, **sim_kw) -> Simulator:
    pol = always_stay_policy()
    sim = Simulator(inst, collision_system="strict", max_episode_steps=steps, **sim_kw)
    while not sim.done:
        sim.step(pol.act(sim, shield=shield, sampling=SamplingConfig("argmax")))
    return sim


@pytest.mark.parametrize("p", [1, 3])
def test_handoff_moves_the_team_until_a_first_arrival(p):
    """Open 2x6 map: A 2 cells from its goal, B 4 cells. Nobody progresses for p steps, so at step p the team is
    handed off and both move; A arrives at step p + 2, which ends the handoff (B has 2 cells left). B waits p
    steps more, is handed off again and arrives at 2p + 4. (A handoff for the rest of the episode would bring B
    in at p + 4.)"""
    inst = Instance(parse_pogema_map("......\n......"), [[0, 0], [1, 0]], [[0, 2], [1, 4]])
    m = _run(inst, _shield(p), steps=30).metrics()
    assert m["CSR"] == 1.0
    assert m["makespan"] == 2 * p + 4
    assert m["SoC"] == (p + 2) + (2 * p + 4)


def test_without_handoff_the_team_stays():
    inst = Instance(parse_pogema_map("......\n......"), [[0, 0], [1, 0]], [[0, 2], [1, 4]])
    m = _run(inst, _shield(0), steps=30).metrics()
    assert m["CSR"] == 0.0 and m["ISR"] == 0.0


def test_lifelong_handoff_ends_at_each_new_goal():
    """1x5 corridor, goals alternating between its ends (4 cells apart), team_patience 2: the agent waits 2 steps,
    moves 4 (arrival at step 6); its new goal ends the handoff, so it waits 2 again: arrivals at 6, 12 and 18.
    A handoff that outlived the goal would give arrivals at 6, 10, 14 and 18."""
    seq = [[0, 4] if j % 2 == 0 else [0, 0] for j in range(8)]
    inst = Instance(parse_pogema_map("....."), [[0, 0]], [[0, 4]], goal_sequences=[seq])
    sim = _run(inst, _shield(2), steps=18, on_target="restart")
    assert sim.arrivals == 3


def test_handoff_is_collision_free_in_a_crowd():
    """A handed-off crowd plans with PIBT: no vertex or edge conflicts, whatever the policy says (the strict
    simulator raises on a conflict)."""
    from railgun_env import make_instance

    inst = make_instance("maze", num_agents=40, seed=3)
    m = _run(inst, _shield(1), steps=64).metrics()
    assert m["a_collisions"] == 0 and m["o_collisions"] == 0
    assert m["ISR"] > 0.5  # the stay policy alone would leave every agent where it started


def test_team_patience_is_checked():
    with pytest.raises(SettingsError, match="team_patience"):
        ShieldConfig(team_patience=-1)
    with pytest.raises(SettingsError, match="team_patience"):
        ShieldConfig(team_patience=2.5)
