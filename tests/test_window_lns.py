"""Rolling-horizon planning for lifelong MAPF: windowed space-time A* against a time-expanded BFS, hand-worked
windows, the windowed LNS refinement's invariants, and the `WindowLNS` policy's episodes (collision-free,
deterministic, every goal stream served)."""

from __future__ import annotations

import numpy as np
import pytest

from railgun_env import Instance, Simulator, parse_pogema_map
from railgun_env.distance import distance_field
from railgun_policy.planners.lifelong import WindowLNS, pibt_window
from railgun_policy.planners.lns import LNSRefiner, space_time_astar
from railgun_policy.planners.pibt import neighbor_table
from time_expanded import reachable_layers

MOVES = [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]


def bfs_windowed_cost(obs, occ, start, goal, dist):
    """The least windowed cost by plain BFS over the time-expanded grid: the earliest t with (t, goal)
    reachable and no other agent on the goal from t on, or else (or if cheaper) Hz + the least distance to the
    goal over the cells reachable at the horizon Hz; None if nothing is reachable at all."""
    hz = occ.shape[0] - 1
    visits = [t for t in range(hz + 1) if occ[t, goal] >= 0]
    last = max(visits) if visits else -1
    best = None
    for t, frontier in reachable_layers(obs, occ, start):
        if goal in frontier and t > last:
            best = t if best is None else min(best, t)
        if t == hz and frontier:
            end = hz + min(int(dist[v]) for v in frontier)
            best = end if best is None else min(best, end)
    return best


def _astar(obs, occ, start, goal, limit=1 << 62):
    nbr = neighbor_table(obs)
    dist = distance_field(obs, divmod(goal, obs.shape[1])).ravel().astype(np.int32)
    out = np.full(occ.shape[0], -1, dtype=np.int32)
    cost = space_time_astar(start, goal, dist, occ, nbr, np.zeros_like(occ), 1, np.empty_like(occ),
                            np.empty(occ.size + 8, dtype=np.int64), out, 1 << 30, limit, True)
    return cost, out, dist, nbr


def test_windowed_astar_matches_time_expanded_bfs():
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(200):
        obs = rng.random((5, 6)) < 0.2
        free = np.flatnonzero(~obs.ravel())
        if len(free) < 6:
            continue
        hz = int(rng.integers(2, 10))
        occ = np.full((hz + 1, obs.size), -1, dtype=np.int32)
        for j in range(int(rng.integers(0, 6))):
            for t in range(hz + 1):
                if rng.random() < 0.5:
                    occ[t, free[rng.integers(len(free))]] = j
        start, goal = (int(x) for x in rng.choice(free, 2, replace=False))
        occ[0, start] = -1
        if not np.isfinite(distance_field(obs, divmod(goal, obs.shape[1])).ravel()[start]) or \
                distance_field(obs, divmod(goal, obs.shape[1])).ravel()[start] > 1000:
            continue  # start and goal in different components
        cost, out, dist, nbr = _astar(obs, occ, start, goal)
        ref = bfs_windowed_cost(obs, occ, start, goal, dist)
        assert cost == (-1 if ref is None else ref)
        if cost < 0:
            continue
        end = min(cost, hz)
        path = out[: end + 1]
        assert path[0] == start
        for t in range(end):  # a path of legal, conflict-free moves
            assert path[t + 1] in nbr[path[t]] and occ[t + 1, path[t + 1]] < 0
            j = occ[t, path[t + 1]]
            assert not (j >= 0 and occ[t + 1, path[t]] == j)
        if cost <= hz:
            assert path[-1] == goal
        else:
            assert cost == hz + dist[path[-1]]
        # a cost bound below the optimum finds nothing, at the optimum the same cost
        assert _astar(obs, occ, start, goal, cost - 1)[0] == -1
        assert _astar(obs, occ, start, goal, cost)[0] == cost
        checked += 1
    assert checked > 60


def test_windowed_astar_hand_cases():
    obs = parse_pogema_map("." * 10).obstacles  # a 1 x 10 corridor
    hz = 4
    occ = np.full((hz + 1, 10), -1, dtype=np.int32)
    # goal 9 from 0, beyond the window: four steps along, then the 5 cells left
    cost, out, _, _ = _astar(obs, occ, 0, 9)
    assert cost == 9 and out.tolist() == [0, 1, 2, 3, 4]
    # goal 3: arrives at step 3 and stays
    assert _astar(obs, occ, 0, 3)[0] == 3
    # the goal is held by another agent for the whole window: end next to it (cost hz + 1); unwindowed: no path
    occ[:, 3] = 1
    cost, out, _, _ = _astar(obs, occ, 0, 3)
    assert cost == hz + 1 and out[hz] == 2
    nbr = neighbor_table(obs)
    dist = distance_field(obs, (0, 3)).ravel().astype(np.int32)
    assert space_time_astar(0, 3, dist, occ, nbr, np.zeros_like(occ), 1, np.empty_like(occ),
                            np.empty(occ.size + 8, dtype=np.int64), np.empty(hz + 1, dtype=np.int32), 1 << 30) == -1
    # a cell blocked at step 1 on the way: one wait
    occ[:] = -1
    occ[1, 1] = 2
    assert _astar(obs, occ, 0, 9)[0] == 10


def windowed_costs(cells, goal_cells, dist):
    """Each agent's windowed cost, from its path alone: the step from which it stays on its goal to the window's
    end, else the window plus its distance left at the end."""
    T = cells.shape[0] - 1
    out = []
    for i in range(cells.shape[1]):
        col = cells[:, i]
        if col[-1] == goal_cells[i]:
            t = T
            while t > 0 and col[t - 1] == goal_cells[i]:
                t -= 1
            out.append(max(t, 1))
        else:
            out.append(T + int(dist[i, col[-1]]))
    return np.array(out)


def assert_collision_free(cells, nbr):
    for t in range(cells.shape[0] - 1):
        a, b = cells[t], cells[t + 1]
        assert len(np.unique(b)) == len(b), f"vertex conflict at step {t + 1}"
        for i in range(len(a)):
            assert b[i] in nbr[a[i]]
        swapped = (a[:, None] == b[None, :]) & (b[:, None] == a[None, :]) & (a[:, None] != a[None, :])
        assert not swapped.any(), f"swap conflict at step {t + 1}"


@pytest.mark.parametrize("seed", [0, 3])
def test_windowed_refinement_stays_valid_and_never_costlier(seed):
    rng = np.random.default_rng(seed)
    grid = parse_pogema_map("\n".join("".join("#" if rng.random() < 0.15 else "." for _ in range(9)) for _ in range(9)))
    obs = grid.obstacles
    from railgun_env.distance import component_labels

    lab = component_labels(obs).ravel()
    big = np.bincount(lab[lab >= 0]).argmax()
    free = np.flatnonzero(lab == big)
    pick = rng.choice(free, 40, replace=False)
    cells, goal_cells = pick[:20].astype(np.int64), pick[20:].astype(np.int64)
    w = obs.shape[1]
    inst = Instance(grid, np.stack([cells // w, cells % w], 1), np.stack([goal_cells // w, goal_cells % w], 1))
    store = inst.distances
    window = np.concatenate([cells[None], pibt_window(obs, store, cells, goal_cells, np.zeros(20), 10, seed)])
    dist = np.ascontiguousarray(store.fields(inst.goals).reshape(20, -1))
    nbr = neighbor_table(obs)
    assert_collision_free(window, nbr)
    ref = LNSRefiner(window, dist, goal_cells, nbr, w, np.random.default_rng(seed), subset_size=4, windowed=True)
    assert ref.cost == windowed_costs(window, goal_cells, dist).sum()
    lower = np.maximum(dist[np.arange(20), cells], 1).sum()
    last = ref.cost
    for _ in range(5):
        ref.step(30)
        out = ref.paths()
        assert out.shape == window.shape and (out[0] == cells).all()
        assert_collision_free(out, nbr)
        assert ref.cost == windowed_costs(out, goal_cells, dist).sum()
        assert lower <= ref.cost <= last
        last = ref.cost
    assert ref.accepted > 0


def test_windowed_refiner_takes_no_horizon_or_deadline():
    cells = np.zeros((3, 1), dtype=np.int64)
    nbr = neighbor_table(np.zeros((1, 3), dtype=bool))
    with pytest.raises(ValueError, match="windowed"):
        LNSRefiner(cells, np.zeros((1, 3), np.int32), np.zeros(1, np.int64), nbr, 3, np.random.default_rng(0),
                   horizon=8, windowed=True)


def lifelong_instance(seed=0, n=12, side=8, steps=40):
    rng = np.random.default_rng(seed)
    grid = parse_pogema_map("\n".join(["." * side] * side))
    free = np.argwhere(~grid.obstacles)
    starts = free[rng.choice(len(free), n, replace=False)]
    seqs = [free[rng.integers(len(free), size=steps + 1)] for _ in range(n)]
    return Instance(grid, starts, goal_sequences=seqs, max_episode_steps=steps)


def run_episode(inst, policy):
    sim = Simulator(inst, collision_system="soft", on_target="restart", max_episode_steps=inst.max_episode_steps)
    policy.reset(seed=7)
    nbr = neighbor_table(inst.grid.obstacles)
    w = inst.grid.width
    cells = [sim.cells.copy()]
    while not sim.done:
        actions = policy.act(sim)
        expected = cells[-1] + np.array(MOVES)[actions, 0] * w + np.array(MOVES)[actions, 1]
        sim.step(actions)
        cells.append(sim.cells.copy())
        assert (sim.cells == expected).all(), "the simulator refused a move: the joint action was not collision-free"
    assert_collision_free(np.stack(cells), nbr)
    return sim.metrics()["avg_throughput"], np.stack(cells)


@pytest.mark.parametrize("replan_every", [1, 3])
def test_window_lns_episode_is_collision_free_and_deterministic(replan_every):
    inst = lifelong_instance()
    policy = WindowLNS(window=6, replan_every=replan_every, lns_rounds=16, subset_size=4)
    thr, cells = run_episode(inst, policy)
    assert thr > 0
    thr2, cells2 = run_episode(inst, policy)
    assert thr == thr2 and (cells == cells2).all()
    assert policy.stats["replans"] >= inst.max_episode_steps // replan_every


def test_window_lns_single_agent_follows_a_shortest_path():
    # alone on an open map an agent reaches each goal by a shortest path: throughput = goals / steps exactly
    grid = parse_pogema_map("\n".join(["." * 6] * 6))
    seq = np.array([[5, 5], [0, 5], [0, 0], [5, 0], [5, 5], [0, 5]])
    inst = Instance(grid, np.array([[0, 0]]), goal_sequences=[seq], max_episode_steps=20)
    thr, cells = run_episode(inst, WindowLNS(window=4, lns_rounds=4))
    # 10 + 5 + 5 steps: goals 1-3 reached at steps 10, 15, 20
    assert thr == pytest.approx(3 / 20)


@pytest.mark.parametrize("kwargs", [{"window": 0}, {"replan_every": 5, "window": 4}, {"lns_rounds": -1},
                                    {"subset_size": 1.5}])
def test_window_lns_rejects_bad_settings(kwargs):
    with pytest.raises(ValueError):
        WindowLNS(**kwargs)
