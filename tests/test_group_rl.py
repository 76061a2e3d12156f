"""Group-relative policy gradient through the shield (`railgun_policy.rl.group`): advantages and the loss by hand,
the sign of its step, what the rollouts record against the moves the agents made, and a run that resumes."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
import torch

from railgun_env import Grid, Instance
from railgun_env.generators import make_instance
from railgun_policy.planners import pogema_costs
from railgun_policy.policy import CheckpointError, RailgunPolicy
from railgun_policy.rl.group import (GroupConfig, agent_advantages, group_advantages, group_rollouts, policy_gradient_loss, train_group,
                                     training_instance)
from railgun_policy.settings import ShieldConfig

MOVES = np.array([(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)])


@pytest.fixture(scope="module")
def policy() -> RailgunPolicy:
    torch.manual_seed(0)
    return RailgunPolicy.from_preset("tiny", seed=0)


def test_advantages_are_the_group_mean_minus_the_cost_over_the_spread():
    adv = group_advantages(np.array([10, 12, 14]))
    std = math.sqrt(8 / 3)
    np.testing.assert_allclose(adv, [2 / std, 0.0, -2 / std])
    np.testing.assert_array_equal(group_advantages(np.array([7, 7, 7, 7])), np.zeros(4))


def test_agent_credit_mixes_each_agent_s_own_cost_into_the_team_advantage():
    costs = np.array([[3, 10], [5, 10], [7, 10]])  # agent 1 costs the same in every rollout
    team = group_advantages(costs.sum(axis=1))  # SoC 13, 15, 17
    np.testing.assert_allclose(agent_advantages(costs, 0.0), np.repeat(team[:, None], 2, axis=1))
    own0 = np.array([2, 0, -2]) / math.sqrt(8 / 3)
    got = agent_advantages(costs, 0.25)
    np.testing.assert_allclose(got[:, 0], 0.75 * team + 0.25 * own0)
    np.testing.assert_allclose(got[:, 1], 0.75 * team)  # no spread of its own: the team's share only
    np.testing.assert_allclose(agent_advantages(costs, 1.0)[:, 1], 0.0)


def test_loss_by_hand():
    logits = torch.zeros(3, 5)
    logits[2, 0] = 1.0
    log_bias = torch.zeros(3, 5)
    log_bias[1, 1] = 2.0
    legal = torch.ones(3, 5, dtype=torch.bool)
    legal[1, 2:] = False  # agent 1 may only wait or go up
    choices = torch.tensor([3, 1, 0])
    weights = torch.tensor([1.0, 2.0, -0.5])
    got = policy_gradient_loss(logits, choices, log_bias, legal, weights, temperature=0.5)
    # agent 0: uniform over 5; agent 1: scores (0, 2) over its two legal actions; agent 2: scores (2, 0, 0, 0, 0)
    want = -(1.0 * math.log(1 / 5) + 2.0 * math.log(math.e ** 2 / (1 + math.e ** 2))
             - 0.5 * math.log(math.e ** 2 / (math.e ** 2 + 4)))
    assert float(got) == pytest.approx(want, rel=1e-6)


@pytest.mark.parametrize("weight", [1.0, -1.0])
def test_a_step_raises_the_choice_of_a_better_rollout_and_lowers_a_worse_one(weight):
    logits = torch.zeros(1, 5, requires_grad=True)
    log_bias = torch.tensor([[0.0, 2.0, -2.0, 0.0, 0.0]])
    legal = torch.ones(1, 5, dtype=torch.bool)
    choice = torch.tensor([3])

    def q() -> float:
        return float(torch.softmax(logits.detach() / 0.3 + log_bias, dim=1)[0, 3])

    before = q()
    policy_gradient_loss(logits, choice, log_bias, legal, torch.tensor([weight]), 0.3).backward()
    with torch.no_grad():
        logits -= 0.1 * logits.grad
    assert (q() > before) if weight > 0 else (q() < before)


def test_a_lone_agent_moves_as_its_recorded_choice(policy):
    grid = Grid(np.zeros((6, 7), dtype=bool))
    inst = Instance(grid, np.array([[0, 0]]), np.array([[4, 5]]), max_episode_steps=40)
    rolls = group_rollouts(policy, inst, rollouts=3, seed=5, shield=ShieldConfig(distance_weight=2.0))
    assert len(rolls) == 3
    for r in rolls:
        T = len(r.positions) - 1
        assert r.choices.shape == (T, 1) and r.learn.shape == (T, 1) and r.log_bias.shape == (T, 1, 5)
        for t in range(T):
            on_goal = (r.positions[t] == inst.goals).all()
            if on_goal:
                assert not r.learn[t, 0]
            if r.learn[t, 0]:  # the policy's own step: alone on an open map PIBT grants its first choice
                moved = r.positions[t + 1, 0] - r.positions[t, 0]
                np.testing.assert_array_equal(moved, MOVES[r.choices[t, 0]])
            # the distance bias by hand: +2 for a move that closes in, -2 for one that backs off, 0 to wait
            d = np.abs(r.positions[t, 0] - inst.goals[0]).sum()
            for a in range(5):
                nxt = r.positions[t, 0] + MOVES[a]
                if 0 <= nxt[0] < 6 and 0 <= nxt[1] < 7:
                    assert r.log_bias[t, 0, a] == pytest.approx(-2.0 * (np.abs(nxt - inst.goals[0]).sum() - d))
        assert r.soc == int(pogema_costs(r.positions, inst.goals).sum())


def test_rollouts_of_a_crowd_keep_their_invariants(policy):
    inst = make_instance("random", 8, seed=3, height=12, width=12, density=0.15)
    inst = Instance(inst.grid, inst.starts, inst.goals, max_episode_steps=48)
    rolls = group_rollouts(policy, inst, rollouts=4, seed=0, shield=ShieldConfig(distance_weight=0.0))
    for r in rolls:
        on_goal = (r.positions[:-1] == inst.goals[None]).all(axis=2)
        assert not (r.learn & on_goal).any()
        assert ((r.choices >= 0) & (r.choices < 5)).all()
        assert not r.log_bias.any()  # no distance bias asked for
        assert r.soc == int(pogema_costs(r.positions, inst.goals).sum())
    # the rollouts are seeded apart: some two of them differ
    assert any(not np.array_equal(a.positions, b.positions) for a in rolls for b in rolls if a is not b)


def test_unshielded_rollouts_record_the_sampled_actions_and_learn_every_agent(policy):
    inst = make_instance("random", 10, seed=4, height=10, width=10, density=0.1)
    inst = Instance(inst.grid, inst.starts, inst.goals, max_episode_steps=40)
    rolls = group_rollouts(policy, inst, rollouts=3, seed=2, shielded=False)
    moved_by_choice = 0
    for r in rolls:
        T = len(r.positions) - 1
        assert r.choices.shape == (T, 10) and r.learn.all() and not r.log_bias.any()
        assert r.temperature == 1.0  # the unshielded default, the paper's sampling
        step = r.positions[1:] - r.positions[:-1]
        # soft collisions: an agent either makes its sampled move or stays where it was
        made = (step == MOVES[r.choices]).all(axis=2)
        stayed = (step == 0).all(axis=2)
        assert (made | stayed).all()
        moved_by_choice += int((made & (r.choices != 0)).sum())
        # a move into an obstacle or off the map is never sampled
        target = r.positions[:-1] + MOVES[r.choices]
        inside = (target >= 0).all(axis=2) & (target[..., 0] < 10) & (target[..., 1] < 10)
        assert inside.all() and not inst.grid.obstacles[target[..., 0], target[..., 1]].any()
        assert r.soc == int(pogema_costs(r.positions, inst.goals).sum())
    assert moved_by_choice > 0


def test_lifelong_rollouts_count_the_goals_each_agent_reached_and_record_its_goals(policy):
    inst = training_instance("tiny-lifelong", 1000, 2, 40)
    assert inst.goal_sequences is not None and inst.max_episode_steps == 40
    rolls = group_rollouts(policy, inst, rollouts=3, seed=1)
    reached_any = 0
    for r in rolls:
        T = len(r.positions) - 1
        assert T == 40 and r.goals.shape == r.positions.shape
        np.testing.assert_array_equal(r.goals[0], inst.goals)
        assert r.temperature == 0.3  # the shield's temperature (a lifelong evaluation's argmax is not sampled)
        for i in range(inst.num_agents):
            # POGEMA's lifelong rule by hand: a goal is reached when the agent stands on the goal it had before
            # the step, and then its next goal in its stream is its goal
            hits = [t for t in range(T) if (r.positions[t + 1, i] == r.goals[t, i]).all()]
            assert r.costs[i] == -len(hits)
            for j, t in enumerate(hits):
                np.testing.assert_array_equal(r.goals[t + 1, i], inst.goal_sequences[i][j + 1])
            unchanged = [t for t in range(T) if t not in hits]
            assert all((r.goals[t + 1, i] == r.goals[t, i]).all() for t in unchanged)
            reached_any += len(hits)
        on_goal = (r.positions[:-1] == r.goals[:-1]).all(axis=2)
        assert not (r.learn & on_goal).any()
    assert reached_any > 0
    # sampled preferences: the seeded rollouts of one instance do not all coincide (argmax ones would)
    assert any(not np.array_equal(a.positions, b.positions) for a in rolls for b in rolls if a is not b)


def test_a_lifelong_run_scores_throughput_and_uses_the_lifelong_shield(policy, tmp_path):
    cfg = GroupConfig(out=str(tmp_path / "run"), init="x", preset="tiny-lifelong", push_cost=None)
    assert cfg.lifelong and not GroupConfig(out="o", preset="tiny-mix").lifelong
    assert cfg.shield() == ShieldConfig(rescue_patience=0).resolved(lifelong=True)
    init = tmp_path / "init"
    policy.save(init)
    cfg = GroupConfig(out=str(tmp_path / "run"), init=str(init), preset="tiny-lifelong", rollouts=2,
                      groups_per_update=1, states_per_update=16, updates=1, lr=1e-3, max_steps=24)
    train_group(cfg, progress=False)
    with open(tmp_path / "run" / "log.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1 and "soc_over_lb" not in rows[0]
    assert 0.0 <= float(rows[0]["throughput"]) <= training_instance("tiny-lifelong", 1000, 0, 24).num_agents


def test_both_alternates_shielded_and_unshielded_groups():
    cfg = GroupConfig(out="o", rollout_shield="both")
    assert [cfg.shielded(g) for g in range(4)] == [True, False, True, False]
    assert not GroupConfig(out="o", rollout_shield="off").shielded(0)
    assert GroupConfig(out="o").shielded(1)


def test_training_instances_come_from_the_preset_and_are_reproducible():
    a = training_instance("tiny-mix", 1000, 3, 64)
    b = training_instance("tiny-mix", 1000, 3, 64)
    np.testing.assert_array_equal(a.starts, b.starts)
    assert a.max_episode_steps == 64 and a.grid.name == "tiny-mix-map-00003"


def test_a_run_moves_the_weights_logs_and_resumes(policy, tmp_path):
    init = tmp_path / "init"
    policy.save(init)
    cfg = GroupConfig(out=str(tmp_path / "run"), init=str(init), preset="tiny-mix", rollouts=3, groups_per_update=2,
                      states_per_update=24, updates=2, lr=1e-3, max_steps=32, save_every=1, agent_credit=0.5,
                      rollout_shield="both")
    last = train_group(cfg, progress=False)
    start = RailgunPolicy.from_pretrained(init).model.state_dict()
    tuned = RailgunPolicy.from_pretrained(last).model.state_dict()
    assert any(not torch.equal(start[k], tuned[k]) for k in start if start[k].is_floating_point())
    state = torch.load(last / "trainer.pt", weights_only=True)
    assert state["update"] == 2
    with open(tmp_path / "run" / "log.csv", "a") as f:  # a line of an update done after the last save
        f.write("3,9.9,0,0,0,0,0,0\n")
    train_group(GroupConfig(**{**cfg.__dict__, "updates": 3}), progress=False)
    with open(tmp_path / "run" / "log.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["update"]) for r in rows] == [1, 2, 3]
    assert all(1.0 <= float(r["soc_over_lb"]) < 9.9 for r in rows)  # the unsaved update's line was redone
    assert torch.load(last / "trainer.pt", weights_only=True)["update"] == 3


def test_a_corrupt_trainer_state_is_refused_by_name(policy, tmp_path):
    run = tmp_path / "run"
    policy.save(run / "last")
    (run / "last" / "trainer.pt").write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="trainer.pt"):
        train_group(GroupConfig(out=str(run), init=str(run / "last"), preset="tiny-mix", rollouts=2, updates=1),
                    progress=False)


@pytest.mark.parametrize("field, value", [("rollouts", 1), ("updates", 0), ("lr", 0.0), ("anchor_weight", -1.0),
                                         ("agent_credit", 1.5), ("rollout_shield", "sometimes"),
                                         ("preset", "no-such-preset")])
def test_bad_settings_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        GroupConfig(out="o", **{field: value})
