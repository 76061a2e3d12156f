"""The compact distance store: 2-bit fields per distinct goal, exact distances, LRU budget, one accessor."""

from collections import deque

import numpy as np
import pytest

from railgun_env import parse_pogema_map
from railgun_env.distance import (
    CODE_BLOCKED,
    UNREACHABLE,
    DistanceBudgetError,
    DistanceStore,
    DistanceStores,
    closer,
    distance_fields,
    pack_codes,
)

MOVES = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]])


def random_map(rng, h, w, density):
    obs = rng.random((h, w)) < density
    return obs, np.flatnonzero(~obs.ravel())


def dense_neighbour_costs(field, cell, w, h):
    """The five costs read off a dense field (UNREACHABLE off the map / on obstacles)."""
    r, c = divmod(int(cell), w)
    out = []
    for dr, dc in MOVES:
        rr, cc = r + dr, c + dc
        out.append(int(field[rr, cc]) if 0 <= rr < h and 0 <= cc < w else int(UNREACHABLE))
    return out


def test_hand_worked_corridor():
    """A 1x5 corridor with a wall: goal (0, 0); cells (0, 1), (0, 2) at 1, 2; (0, 4) behind the wall unreachable."""
    obs = parse_pogema_map("...#.").obstacles
    store = DistanceStore(obs)
    assert store.cell_distances(np.array([0, 0, 0]), np.array([0, 2, 4])).tolist() == [0, 2, UNREACHABLE]
    costs = store.neighbour_costs(np.array([0]), np.array([1]))
    assert costs.tolist() == [[1, UNREACHABLE, UNREACHABLE, 0, 2]]
    codes = store.codes[store.slots(np.array([0]))[0]]
    # cells 0..3 in the first byte: d mod 3 = 0, 1, 2, blocked; cell 4 (unreachable) in the second byte
    assert codes[0] == (0 | 1 << 2 | 2 << 4 | CODE_BLOCKED << 6) and codes[1] & 3 == CODE_BLOCKED


@pytest.mark.parametrize("density", [0.1, 0.35])
def test_distances_and_neighbour_costs_match_dense_bfs(density):
    rng = np.random.default_rng(0)
    h, w = 23, 31
    obs, free = random_map(rng, h, w, density)
    store = DistanceStore(obs)
    n = 60
    goals = rng.choice(free, n)
    cells = rng.choice(free, n)
    dense = distance_fields(obs, np.stack([goals // w, goals % w], 1))
    want = dense.reshape(n, -1)[np.arange(n), cells]
    assert (store.cell_distances(goals, cells) == want).all()
    if density > 0.3:
        assert (want >= UNREACHABLE).any()  # some goals lie in other components
    costs = store.neighbour_costs(goals, cells)
    for i in range(n):
        assert costs[i].tolist() == dense_neighbour_costs(dense[i], cells[i], w, h)


def test_closer_is_the_dense_comparison_on_every_adjacent_pair():
    rng = np.random.default_rng(1)
    h, w = 17, 19
    obs, free = random_map(rng, h, w, 0.3)
    goals = rng.choice(free, 5, replace=False)
    dense = distance_fields(obs, np.stack([goals // w, goals % w], 1)).reshape(5, -1)
    codes = pack_codes(dense)
    store = DistanceStore(obs)
    rows = store.slots(goals)
    for k in range(5):
        assert (store.codes[rows[k]] == codes[k]).all()  # the store's BFS and the packing of a dense field agree
        for v in free:
            r, c = divmod(int(v), w)
            for dr, dc in MOVES:
                rr, cc = r + dr, c + dc
                if 0 <= rr < h and 0 <= cc < w and not obs[rr, cc]:
                    u = rr * w + cc
                    assert closer(codes, k, u, v) == (dense[k, u] < dense[k, v])


def python_bfs_codes(obs, goal):
    """Packed 2-bit codes of the field to flat ``goal``, by a plain-Python BFS (code 3: blocked or unreachable)."""
    h, w = obs.shape
    dist = [-1] * (h * w)
    if not obs.flat[goal]:
        dist[goal] = 0
        todo = deque([goal])
        while todo:
            v = todo.popleft()
            r, c = divmod(v, w)
            for rr, cc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                if 0 <= rr < h and 0 <= cc < w and not obs[rr, cc] and dist[rr * w + cc] < 0:
                    dist[rr * w + cc] = dist[v] + 1
                    todo.append(rr * w + cc)
    codes = [3 if d < 0 else d % 3 for d in dist] + [3] * ((-h * w) % 4)
    return [codes[i] | codes[i + 1] << 2 | codes[i + 2] << 4 | codes[i + 3] << 6 for i in range(0, len(codes), 4)]


@pytest.mark.parametrize("shape", [(1, 1), (1, 9), (7, 1), (13, 17), (24, 32), (41, 29)])
def test_parallel_bfs_codes_equal_serial_and_plain_python_bfs(shape):
    """The store's codes are the same on 1, 2 and 3 threads and equal a plain-Python BFS, on maps whose width is and
    is not a multiple of 4, with goals on obstacles and in small components."""
    rng = np.random.default_rng(sum(shape))
    h, w = shape
    obs = rng.random(shape) < 0.3
    goals = np.unique(rng.integers(h * w, size=40))
    want = np.array([python_bfs_codes(obs, int(g)) for g in goals], dtype=np.uint8)
    for threads in (1, 2, 3):
        store = DistanceStore(obs, threads=threads)
        rows = store.slots(goals)
        assert store.bfs_count == len(goals)
        assert (store.codes[rows] == want).all(), threads
    with pytest.raises(ValueError, match="threads must be >= 1"):
        DistanceStore(obs, threads=0)


def test_tracked_distances_follow_moving_agents_and_goal_changes():
    """Agents wander (random legal moves) and sometimes get new goals; the remembered distances stay exact."""
    rng = np.random.default_rng(2)
    h, w = 20, 20
    obs, free = random_map(rng, h, w, 0.25)
    store = DistanceStore(obs)
    n = 30
    cells = rng.choice(free, n, replace=False)
    goals = rng.choice(free, n)
    for _ in range(40):
        dense = distance_fields(obs, np.stack([goals // w, goals % w], 1)).reshape(n, -1)
        assert (store.cell_distances(goals, cells) == dense[np.arange(n), cells]).all()
        for i in range(n):
            r, c = divmod(int(cells[i]), w)
            dr, dc = MOVES[rng.integers(5)]
            if 0 <= r + dr < h and 0 <= c + dc < w and not obs[r + dr, c + dc]:
                cells[i] = (r + dr) * w + c + dc
        change = rng.random(n) < 0.1
        goals[change] = rng.choice(free, int(change.sum()))


def test_lru_budget_recomputes_evicted_fields_and_refuses_an_oversized_working_set():
    obs = np.zeros((8, 8), dtype=bool)
    store = DistanceStore(obs, budget_bytes=3 * 16)  # 16 bytes per 8x8 field: room for three
    assert store.capacity == 3
    a, b, c, d = 0, 9, 18, 27
    store.slots(np.array([a, b]))
    store.slots(np.array([c]))
    store.slots(np.array([a]))  # b is now the least recently used
    assert store.bfs_count == 3
    store.slots(np.array([d, a]))
    assert store.bfs_count == 4 and len(store) == 3
    assert store.cell_distances(np.array([b]), np.array([63])).tolist() == [12]  # b evicted, recomputed
    assert store.bfs_count == 5
    # slots of fields asked for together stay put
    rows = store.slots(np.array([a, d, b]))
    assert len(set(rows.tolist())) == 3
    with pytest.raises(DistanceBudgetError, match="4 distinct goals"):
        store.slots(np.array([a, b, c, d]))
    with pytest.raises(DistanceBudgetError, match="cannot hold one field"):
        DistanceStore(obs, budget_bytes=8)


def test_lifelong_goal_change_costs_one_bfs_per_new_distinct_goal():
    rng = np.random.default_rng(3)
    obs, free = random_map(rng, 16, 16, 0.2)
    store = DistanceStore(obs)
    goals = rng.choice(free, 50)
    store.slots(goals)
    first = store.bfs_count
    assert first == len(np.unique(goals))
    new = goals.copy()
    new[:5] = free[:5]  # five agents get goals; duplicates among them are computed once
    new[5:8] = free[0]
    store.slots(new)
    assert store.bfs_count - first == len(set(free[:5].tolist()) - set(goals.tolist()))


def test_one_store_per_grid_content_with_lru_over_grids():
    stores = DistanceStores(max_grids=2)
    g1, g2, g3 = (np.eye(4, dtype=bool) if k == 0 else np.roll(np.eye(4, dtype=bool), k, 1) for k in range(3))
    s1 = stores(g1)
    assert stores(g1.copy()) is s1  # matched by content
    s2 = stores(g2)
    stores(g3)  # g1 is dropped
    assert stores(g2) is s2 and stores(g1) is not s1
