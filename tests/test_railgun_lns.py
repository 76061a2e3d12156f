"""``railgun-lns``: the windowed LNS of ``pibt-lns`` whose plans are proposed by PIBT on a guide's preference
orders (the U-Net's `PolicyGuide`, asked with the current lifelong goals)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from railgun_env import Instance, make_instance, parse_pogema_map
from railgun_policy.guide import PolicyGuide
from railgun_policy.planners.guide import GuideError
from railgun_policy.planners.lifelong import WindowLNS, pibt_window
from railgun_policy.planners.pibt import PIBTPolicy
from railgun_policy.policy import RailgunPolicy

from test_window_lns import lifelong_instance, run_episode


@pytest.fixture(scope="module")
def untrained() -> RailgunPolicy:
    """An untrained tiny U-Net: its preferences are arbitrary, the stress the planner must stay safe under."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield RailgunPolicy.from_preset("tiny", device="cpu", seed=3)
    torch.set_num_threads(threads)


class FixedOrderGuide:
    """Every agent, every configuration: the same action order (a guide whose choice is known in advance)."""

    def __init__(self, order, num_agents: int) -> None:
        self.order = np.tile(np.asarray(order, dtype=np.int64), (num_agents, 1))
        self.goals_seen: list[np.ndarray] = []

    def preferences(self, configs, goal_cells=None):
        self.goals_seen.append(None if goal_cells is None else np.asarray(goal_cells).copy())
        return np.broadcast_to(self.order, (len(configs),) + self.order.shape).copy()


def test_guided_window_takes_the_guides_first_free_choice():
    # one agent on an open 5x5 map at (2, 0), a guide that always wants "right", then "stay": it walks to the
    # east wall and waits there (its goal in the far corner plays no part), asked with the goals given
    grid = parse_pogema_map("\n".join(["....."] * 5))
    store = Instance(grid, [[2, 0]], [[0, 0]]).distances
    guide = FixedOrderGuide([4, 0, 1, 2, 3], 1)
    cells = pibt_window(grid.obstacles, store, np.array([10]), np.array([0]), np.zeros(1, np.int64), 6, seed=0,
                        pibt=PIBTPolicy(0, aside=True), guide=guide)
    assert cells[:, 0].tolist() == [11, 12, 13, 14, 14, 14]
    assert len(guide.goals_seen) == 6 and all(g.tolist() == [0] for g in guide.goals_seen)


def test_guided_window_rejects_a_bad_guide():
    grid = parse_pogema_map("...\n...")
    store = Instance(grid, [[0, 0]], [[1, 2]]).distances
    with pytest.raises(GuideError, match="permutation"):
        pibt_window(grid.obstacles, store, np.array([0]), np.array([5]), np.zeros(1, np.int64), 2, seed=0,
                    guide=FixedOrderGuide([0, 0, 1, 2, 3], 1))


def test_policy_guide_with_the_instance_goals_passed_gives_its_default_orders(untrained):
    # the lifelong call (goals passed) and the one-shot call (the instance's goals) order the same actions for
    # the same goals
    inst = make_instance("random", height=12, width=12, num_agents=10, density=0.15, seed=2, max_episode_steps=64)
    rng = np.random.default_rng(1)
    free = np.flatnonzero(~inst.grid.obstacles.ravel())
    configs = np.stack([rng.choice(free, inst.num_agents, replace=False) for _ in range(3)])
    guide = PolicyGuide(untrained, inst)
    goals = inst.goals[:, 0] * inst.grid.width + inst.goals[:, 1]
    assert np.array_equal(guide.preferences(configs, goals), guide.preferences(configs))
    # other goals give other orders somewhere (a guide that ignored them would not)
    assert not np.array_equal(guide.preferences(configs, np.roll(goals, 1)), guide.preferences(configs))
    with pytest.raises(ValueError, match="goal_cells"):
        guide.preferences(configs, goals[:3])


def test_railgun_lns_episode_is_collision_free_and_deterministic(untrained):
    inst = lifelong_instance(seed=1)
    planner = WindowLNS(window=6, lns_rounds=16, subset_size=4, guide=PolicyGuide(untrained, inst))
    thr, cells = run_episode(inst, planner)  # (every joint move checked collision-free)
    assert thr > 0 and planner.name == "railgun-lns"
    # one guided extension step per warm re-plan
    assert planner.stats["guide_calls"] >= planner.stats["warm"] > 0 and planner.stats["guide_time"] > 0
    thr2, cells2 = run_episode(inst, planner)
    assert thr == thr2 and np.array_equal(cells, cells2)


def test_railgun_lns_single_agent_follows_a_shortest_path(untrained):
    # whatever the guide proposes, LNS re-plans a lone agent optimally: goals 1-3 reached at steps 10, 15, 20
    grid = parse_pogema_map("\n".join(["." * 6] * 6))
    seq = np.array([[5, 5], [0, 5], [0, 0], [5, 0], [5, 5], [0, 5]])
    inst = Instance(grid, np.array([[0, 0]]), goal_sequences=[seq], max_episode_steps=20)
    thr, _ = run_episode(inst, WindowLNS(window=4, lns_rounds=4, guide=PolicyGuide(untrained, inst)))
    assert thr == pytest.approx(3 / 20)
