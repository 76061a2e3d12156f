"""The shield's push prices (``ShieldConfig.push_cost``): the local priced cost-to-go against a brute-force
Dijkstra and hand-worked corridors, and a hand-worked episode where an agent in transit detours around a settled
agent instead of pushing it."""

from __future__ import annotations

import heapq

import numpy as np
import pytest

from railgun_env.distance import DistanceStore
from railgun_env.grid import MOVES
from railgun_policy.planners.pibt import neighbor_table
from railgun_policy.planners.push_cost import move_costs_with_push_prices
from railgun_policy.policy import RailgunPolicy
from railgun_policy.settings import SamplingConfig, ShieldConfig


def _dijkstra_move_costs(obstacles: np.ndarray, price: np.ndarray, goal: int, cell: int) -> np.ndarray:
    """Brute force on the whole grid: cost after each action (a move pays 1 + the price of the cell it enters;
    the cost to go counts the same from there), inf where blocked."""
    h, w = obstacles.shape
    cost = np.full(h * w, np.inf)
    cost[goal] = 0.0
    heap = [(0.0, goal)]
    while heap:
        c, x = heapq.heappop(heap)
        if c > cost[x]:
            continue
        r, q = divmod(x, w)
        for dr, dq in MOVES[1:]:
            rr, qq = r + dr, q + dq
            if 0 <= rr < h and 0 <= qq < w and not obstacles[rr, qq]:
                y = rr * w + qq
                if c + 1 + price[x] < cost[y]:
                    cost[y] = c + 1 + price[x]
                    heapq.heappush(heap, (cost[y], y))
    out = np.full(5, np.inf)
    r, q = divmod(cell, w)
    for a, (dr, dq) in enumerate(MOVES):
        rr, qq = r + dr, q + dq
        if 0 <= rr < h and 0 <= qq < w and not obstacles[rr, qq]:
            y = rr * w + qq
            out[a] = cost[y] + (price[y] if a else 0.0)
    return out


def _costs(obstacles, price, goals, cells, radius):
    nbr = neighbor_table(obstacles)
    return move_costs_with_push_prices(DistanceStore(obstacles), nbr, price, np.asarray(goals), np.asarray(cells),
                                       np.arange(len(cells)), radius)


def test_corridor_by_hand():
    # . . S . G   agent at 0, goal at 4, a settled agent's cell 2 priced 3
    obstacles = np.zeros((1, 5), dtype=bool)
    price = np.zeros(5)
    price[2] = 3.0
    # wait: 1 + (1 + 3) + 1 + 1 = 7 to go; right: the same less one step; up, down, left: blocked
    assert _costs(obstacles, price, [4], [0], radius=8)[0].tolist() == [7.0, np.inf, np.inf, np.inf, 6.0]
    # the priced cell two steps away lies on the rim of a radius-2 ball: still counted
    assert _costs(obstacles, price, [4], [0], radius=2)[0].tolist() == [7.0, np.inf, np.inf, np.inf, 6.0]
    # out of a radius-1 ball: plain distances
    assert _costs(obstacles, price, [4], [0], radius=1)[0].tolist() == [4.0, np.inf, np.inf, np.inf, 3.0]


def test_detour_cheaper_than_the_price():
    # 0 1 2      agent at 0 heading for 2; cell 1 priced 5: down and around (3 steps) beats 1 + 5 + 1
    # 3 4 5
    obstacles = np.zeros((2, 3), dtype=bool)
    price = np.zeros(6)
    price[1] = 5.0
    assert _costs(obstacles, price, [2], [0], radius=8)[0].tolist() == [4.0, np.inf, 3.0, np.inf, 6.0]


def test_zero_prices_give_distances_and_large_radius_gives_dijkstra():
    rng = np.random.default_rng(3)
    obstacles = rng.random((12, 15)) < 0.25
    free = np.flatnonzero(~obstacles.ravel())
    store = DistanceStore(obstacles)
    nbr = neighbor_table(obstacles)
    goals = rng.choice(free, 20, replace=False)
    cells = rng.choice(free, 20, replace=False)
    plain = store.neighbour_costs(goals, cells)
    reachable = plain[:, 0] < 10**6
    zero = move_costs_with_push_prices(store, nbr, np.zeros(obstacles.size), goals, cells, np.arange(20), 4)
    assert np.array_equal(np.where(nbr[cells] >= 0, plain, -1)[reachable],
                          np.where(np.isfinite(zero), zero, -1)[reachable])
    price = np.zeros(obstacles.size)
    price[rng.choice(free, 25, replace=False)] = rng.integers(1, 12, 25)
    for radius in (40, 6):
        priced = move_costs_with_push_prices(store, nbr, price, goals, cells, np.arange(20), radius)
        for i in np.flatnonzero(reachable):
            brute = _dijkstra_move_costs(obstacles, price, int(goals[i]), int(cells[i]))
            if radius == 40:  # the ball holds the whole map: exact
                assert np.array_equal(priced[i], brute), i
            else:  # prices beyond the ball left out, the rim's surcharged: at least the distances, finite with them
                ok = np.isfinite(brute)
                assert (priced[i][ok] >= plain[i][ok] - 1e-9).all() and np.isfinite(priced[i][ok]).all()
                assert np.array_equal(np.isfinite(priced[i]), ok)


def test_no_way_around_a_price_by_walking_out_of_sight():
    # . . . . # # # #   the agent A at the mouth of a dead-end corridor, the goal G at its end behind a settled
    # . . . . A S . G   agent S priced 50; the rim of a radius-3 ball lies in the open area, whose cells'
    # . . . . # # # #   shortest ways all come back through S: pushing stays the cheapest move
    obstacles = np.zeros((3, 8), dtype=bool)
    obstacles[[0, 2], 4:] = True
    price = np.zeros(obstacles.size)
    price[1 * 8 + 5] = 50.0
    costs = _costs(obstacles, price, [1 * 8 + 7], [1 * 8 + 4], radius=3)[0]
    # wait: 3 + 50 (the way through S); right: into S, 2 to go plus its price; left: 1 + 3 + 50 and more
    assert costs[0] == 53.0 and costs[4] == 52.0 and costs[3] > costs[0]


def test_bad_prices_and_radius_are_refused():
    obstacles = np.zeros((2, 2), dtype=bool)
    with pytest.raises(ValueError, match="price"):
        _costs(obstacles, -np.ones(4), [3], [0], radius=2)
    with pytest.raises(ValueError, match="price"):
        _costs(obstacles, np.zeros(5), [3], [0], radius=2)
    with pytest.raises(ValueError, match="radius"):
        _costs(obstacles, np.zeros(4), [3], [0], radius=0)
    with pytest.raises(ValueError, match="push_cost"):
        ShieldConfig(push_cost=-1.0)


# row 0: . . . . .     P starts at (2, 0) for (2, 4); Q sits on its goal (2, 2) from the start.
# row 1: . # # # .     Through Q: 4 steps (and Q pushed off); around the top: 8 steps.
# row 2: . . . . .
RING = np.array([[0, 0, 0, 0, 0], [0, 1, 1, 1, 0], [0, 0, 0, 0, 0]], dtype=bool)
GOALS = np.array([[2, 4], [2, 2]])


def _trajectory(push_cost: float, steps: int) -> list[np.ndarray]:
    """P's and Q's positions after each of ``steps`` shielded steps with a policy of no opinion (equal logits)."""
    policy = RailgunPolicy.from_preset("tiny", device="cpu")
    episode = policy.episode(ShieldConfig(push_cost=push_cost), SamplingConfig(action_mode="argmax"), seed=0)
    positions = np.array([[2, 0], [2, 2]])
    logits = np.zeros((5,) + RING.shape, dtype=np.float32)
    out = []
    for _ in range(steps):
        positions = positions + MOVES[episode.act((RING, positions, GOALS), logits=logits)]
        assert not RING[positions[:, 0], positions[:, 1]].any() and not (positions[0] == positions[1]).all()
        out.append(positions)
    return out


def test_transit_agent_detours_where_the_push_costs_more():
    # Q has sat on its goal since step 0, so pushing it at step t costs it about t + 2 steps, times push_cost.
    # With push_cost 3 the push is priced at 6 or more against a detour of 4 extra steps: P goes around the top
    # and arrives at step 8, and Q never moves.
    around = [(1, 0), (0, 0), (0, 1), (0, 2), (0, 3), (0, 4), (1, 4), (2, 4), (2, 4), (2, 4)]
    trajectory = _trajectory(push_cost=3.0, steps=10)
    assert [tuple(p[0]) for p in trajectory] == around
    assert all(tuple(p[1]) == (2, 2) for p in trajectory)
    # without prices, and at push_cost 0.5 (the first push priced at 1.5, below the detour), P goes straight
    # at Q and pushes it off its goal at step 2
    for push_cost in (0.0, 0.5):
        trajectory = _trajectory(push_cost=push_cost, steps=2)
        assert [tuple(p[0]) for p in trajectory] == [(2, 1), (2, 2)]
        assert tuple(trajectory[1][1]) != (2, 2)


def test_pibt_with_push_prices_detours_too():
    # the same ring under PIBT's distance orders: priced (push_cost 3) P goes around, unpriced it pushes Q at step 2
    from railgun_policy.planners.pibt import PIBTPolicy

    for push_cost, p_path in ((3.0, [(1, 0), (0, 0), (0, 1), (0, 2)]), (0.0, [(2, 1), (2, 2)])):
        policy = PIBTPolicy(seed=0, aside=True, push_cost=push_cost)
        positions = np.array([[2, 0], [2, 2]])
        for t, expected in enumerate(p_path):
            positions = positions + MOVES[policy.act((RING, positions, GOALS))]
            assert tuple(positions[0]) == expected
        assert (tuple(positions[1]) == (2, 2)) == (push_cost > 0)


def test_settled_clock_restarts_when_an_agent_leaves_its_goal():
    from railgun_policy.planners.push_cost import PushPrices

    obstacles = np.zeros((1, 5), dtype=bool)
    store, nbr = DistanceStore(obstacles), neighbor_table(obstacles)
    goals = np.array([4, 2])  # agent 0 heading right, agent 1 settled on cell 2
    prices = PushPrices(push_cost=1.0, radius=8)

    def stay_cost(cells, clock):
        base = store.neighbour_costs(goals, np.asarray(cells)).astype(np.float64)
        return prices.move_costs(store, nbr, np.asarray(cells), goals, clock, base)[0, 0]

    # agent 1 on its goal since step 0: at step t its cell costs t + 2 more, so agent 0's cost-to-go from 0 is 4 + t + 2
    assert stay_cost([0, 2], clock=0) == 6.0
    assert stay_cost([0, 2], clock=5) == 11.0
    assert stay_cost([0, 3], clock=6) == 4.0  # pushed off: no price
    assert stay_cost([0, 2], clock=7) == 6.0  # back at step 7: its clock starts again
    with pytest.raises(ValueError, match="push_cost"):
        PushPrices(push_cost=0.0, radius=8)


def test_pibt_priced_algorithm():
    from railgun_env import make_instance
    from railgun_policy.evaluation.algorithms import AlgoConfig, AlgorithmError, run_classical

    inst = make_instance("maze", num_agents=12, seed=2, height=12, width=12)
    with pytest.raises(AlgorithmError, match="push-cost"):
        run_classical(inst, "pibt-priced", "mapf", AlgoConfig(shield=ShieldConfig(push_cost=0.0)))
    rec = run_classical(inst, "pibt-priced", "mapf", AlgoConfig(shield=ShieldConfig(push_cost=0.5)))
    assert rec["algorithm"] == "pibt-priced" and rec["a_collisions"] == 0 and rec["o_collisions"] == 0
    assert AlgoConfig(shield=ShieldConfig(push_cost=0.5)).run_settings("pibt-priced", "mapf")["push_cost"] == 0.5
