"""PIBT: collision-freeness on random inputs (independent check), preference and priority semantics on
hand-worked cases, score-to-order helpers, the baseline policy in MAPF and lifelong runs, determinism."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from railgun_env import Instance, Simulator, parse_pogema_map
from railgun_env.distance import distance_field
from railgun_policy.planners import PIBTPolicy, PreferenceError, pibt_step, preferences_from_scores, validate_solution

W, U, D, L, R = 0, 1, 2, 3, 4


def independent_check(obstacles, pos, nxt):
    """No vertex/swap conflict, each move to a free 4-neighbour or a wait (plain Python)."""
    h, w = obstacles.shape
    pos = [tuple(map(int, p)) for p in pos]
    nxt = [tuple(map(int, p)) for p in nxt]
    for p, q in zip(pos, nxt):
        assert abs(p[0] - q[0]) + abs(p[1] - q[1]) <= 1, (p, q)
        assert 0 <= q[0] < h and 0 <= q[1] < w and not obstacles[q], q
    assert len(set(nxt)) == len(nxt), "vertex conflict"
    at = {p: i for i, p in enumerate(pos)}
    for i, q in enumerate(nxt):
        j = at.get(q)
        if j is not None and j != i:
            assert nxt[j] != pos[i], f"swap of {i} and {j}"


def random_case(rng, max_side=8, density=0.25):
    h, w = (int(x) for x in rng.integers(2, max_side + 1, size=2))
    obs = rng.random((h, w)) < density
    if obs.all():
        obs[0, 0] = False
    free = np.argwhere(~obs)
    n = int(rng.integers(1, len(free) + 1))
    pos = free[rng.choice(len(free), n, replace=False)]
    return obs, pos


def test_random_preferences_collision_free():
    rng = np.random.default_rng(1)
    for _ in range(300):
        obs, pos = random_case(rng)
        n = len(pos)
        prefs = np.array([rng.permutation(5) for _ in range(n)])
        nxt, act = pibt_step(obs, pos, prefs, rng.random(n))
        independent_check(obs, pos, nxt)
        assert act.shape == (n,)


def test_distance_preferences_with_swap_collision_free():
    rng = np.random.default_rng(2)
    for _ in range(200):
        obs, pos = random_case(rng)
        n = len(pos)
        free = np.argwhere(~obs)
        goals = free[rng.choice(len(free), n, replace=False)]
        dist = np.stack([distance_field(obs, g) for g in goals])
        nbrs = pos[:, None, :] + np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]])[None]
        inside = (nbrs[..., 0] >= 0) & (nbrs[..., 0] < obs.shape[0]) & (nbrs[..., 1] >= 0) & (nbrs[..., 1] < obs.shape[1])
        d = np.where(inside, dist[np.arange(n)[:, None], nbrs[..., 0].clip(0, obs.shape[0] - 1),
                                  nbrs[..., 1].clip(0, obs.shape[1] - 1)], 1 << 30).astype(float)
        prefs = np.argsort(d + rng.random(d.shape), axis=1)
        for aside in (False, True):
            nxt, _ = pibt_step(obs, pos, prefs, rng.random(n), goals=goals, dist=dist, swap=True, aside=aside)
            independent_check(obs, pos, nxt)


@pytest.mark.parametrize("aside", [False, True])
def test_pushed_agent_steps_aside(aside):
    """Hand-worked on an open 2x6 map: agent 0 (high priority) at (0,0) heads right to (0,5) and pushes agent 1,
    which stands on its goal (0,1) and prefers right over down. Plain PIBT: agent 1 moves on right, along the
    pusher's way. Stepping aside: every move of agent 1 leaves its goal, so it takes the first cell that brings the
    pusher no closer to (0,5): down to (1,1)."""
    obs = parse_pogema_map("......\n......").obstacles
    goals = np.array([[0, 5], [0, 1]])
    dist = np.stack([distance_field(obs, g) for g in goals])
    prefs = np.array([[R, W, L, U, D], [W, R, L, D, U]])
    nxt, act = pibt_step(obs, [[0, 0], [0, 1]], prefs, [1.0, 0.0], dist=dist, aside=aside)
    assert nxt.tolist() == ([[0, 1], [1, 1]] if aside else [[0, 1], [0, 2]])
    assert act.tolist() == ([R, D] if aside else [R, R])


def test_pushed_agent_keeps_a_move_toward_its_own_goal():
    """Stepping aside comes after the pushed agent's own progress: agent 1 at (0,1) heading to (0,4) prefers
    down, but when pushed by agent 0 it first takes right, which brings it closer to its goal (plain PIBT: down)."""
    obs = parse_pogema_map("......\n......").obstacles
    goals = np.array([[0, 5], [0, 4]])
    dist = np.stack([distance_field(obs, g) for g in goals])
    prefs = np.array([[R, W, L, U, D], [W, D, R, L, U]])
    nxt, _ = pibt_step(obs, [[0, 0], [0, 1]], prefs, [1.0, 0.0], dist=dist, aside=True)
    assert nxt.tolist() == [[0, 1], [0, 2]]
    nxt, _ = pibt_step(obs, [[0, 0], [0, 1]], prefs, [1.0, 0.0], dist=dist, aside=False)
    assert nxt.tolist() == [[0, 1], [1, 1]]
    with pytest.raises(ValueError, match="dist"):
        pibt_step(obs, [[0, 0], [0, 1]], prefs, [1.0, 0.0], aside=True)
    with pytest.raises(ValueError, match="aside"):
        pibt_step(obs, [[0, 0], [0, 1]], prefs, [1.0, 0.0], dist=dist, aside=np.ones(3, bool))


def completion_exists(obstacles, pos, fixed) -> bool:
    """Brute force: is there a collision-free next configuration (waits and moves to free 4-neighbours, no
    vertex or swap conflict) in which every agent with a fixed row takes its fixed cell?"""
    h, w = obstacles.shape
    pos = [tuple(map(int, p)) for p in pos]
    options = []
    for i, p in enumerate(pos):
        if fixed[i][0] >= 0:
            options.append([tuple(map(int, fixed[i]))])
            continue
        cells = [(p[0] + dr, p[1] + dc) for dr, dc in [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]]
        options.append([q for q in cells if 0 <= q[0] < h and 0 <= q[1] < w and not obstacles[q]])
    at = {p: i for i, p in enumerate(pos)}
    for nxt in itertools.product(*options):
        if len(set(nxt)) == len(nxt) and not any(
                at.get(q, i) != i and nxt[at[q]] == pos[i] for i, q in enumerate(nxt)):
            return True
    return False


def test_fixed_agents_are_respected_and_collision_free():
    """Random tiny cases with some agents' next cells imposed, each checked by brute force: when no
    collision-free completion exists, pibt_step raises exactly that error; otherwise it returns one (fixed cells
    kept, independent check) -- or, rarely, raises: one step of PIBT does not undo higher-priority agents'
    choices, so it can miss a completion that exists (LaCAM's search makes up for it)."""
    rng = np.random.default_rng(3)
    outcomes = {"solved": 0, "impossible": 0, "missed": 0}
    for _ in range(300):
        obs, pos = random_case(rng, max_side=4, density=0.1)
        pos = pos[:5]
        n = len(pos)
        fixed = np.full((n, 2), -1)
        k = int(rng.integers(0, n + 1))
        for i in rng.choice(n, k, replace=False):
            a = int(rng.integers(0, 5))
            q = pos[i] + np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]])[a]
            if 0 <= q[0] < obs.shape[0] and 0 <= q[1] < obs.shape[1] and not obs[tuple(q)]:
                fixed[i] = q
        prefs = np.array([rng.permutation(5) for _ in range(n)])
        exists = completion_exists(obs, pos, fixed)
        if not exists:
            with pytest.raises(ValueError, match="cannot be completed to a collision-free configuration"):
                pibt_step(obs, pos, prefs, rng.random(n), fixed=fixed)
            outcomes["impossible"] += 1
            continue
        try:
            nxt, _ = pibt_step(obs, pos, prefs, rng.random(n), fixed=fixed)
        except ValueError as exc:
            assert "cannot be completed" in str(exc)
            outcomes["missed"] += 1
            continue
        sel = fixed[:, 0] >= 0
        assert (nxt[sel] == fixed[sel]).all()
        independent_check(obs, pos, nxt)
        outcomes["solved"] += 1
    assert outcomes["impossible"] > 20 and outcomes["solved"] > 200
    assert outcomes["missed"] <= 0.05 * (outcomes["solved"] + outcomes["missed"])


def test_first_preference_taken_when_free():
    obs = parse_pogema_map("...\n...\n...").obstacles
    for a, target in [(W, [1, 1]), (U, [0, 1]), (D, [2, 1]), (L, [1, 0]), (R, [1, 2])]:
        prefs = np.array([[a] + [b for b in range(5) if b != a]])
        nxt, act = pibt_step(obs, [[1, 1]], prefs, [0.0])
        assert nxt.tolist() == [target] and act.tolist() == [a]


def test_priority_inheritance_pushes_lower_agent():
    # corridor 1x4: agent 0 (high) at col 1 wants right into agent 1 (low, wants to stay) at col 2;
    # by inheritance agent 1 must move right, out of the way
    obs = parse_pogema_map("....").obstacles
    prefs = np.array([[R, W, L, U, D], [W, L, R, U, D]])
    nxt, act = pibt_step(obs, [[0, 1], [0, 2]], prefs, [1.0, 0.0])
    assert nxt.tolist() == [[0, 2], [0, 3]] and act.tolist() == [R, R]
    # with priorities reversed, agent 1 stays and agent 0 takes its next preference (wait)
    nxt, act = pibt_step(obs, [[0, 1], [0, 2]], prefs, [0.0, 1.0])
    assert nxt.tolist() == [[0, 1], [0, 2]] and act.tolist() == [W, W]


def test_backtracking_when_inheritance_fails():
    # dead end: agent 1 at col 3 (end of corridor) cannot move away, so agent 0 backs off to its 2nd choice
    obs = parse_pogema_map("....").obstacles
    prefs = np.array([[R, L, W, U, D], [W, L, R, U, D]])
    nxt, _ = pibt_step(obs, [[0, 2], [0, 3]], prefs, [1.0, 0.0])
    assert nxt.tolist() == [[0, 1], [0, 3]]


def test_no_swap_through_each_other():
    obs = parse_pogema_map("..").obstacles
    prefs = np.array([[R, W, L, U, D], [L, W, R, U, D]])
    nxt, _ = pibt_step(obs, [[0, 0], [0, 1]], prefs, [1.0, 0.0])
    assert nxt.tolist() == [[0, 0], [0, 1]]


def test_removed_agents_are_off_the_map():
    """Hand-worked on a 1x3 corridor: agent 1 (removed, standing at (0,2)) is no obstacle and is never pushed;
    agent 0 at (0,1) heading right moves into its cell, and agent 1 waits. Without the mask agent 0 would be
    blocked (agent 1 in a dead end)."""
    obs = parse_pogema_map("...").obstacles
    prefs = np.array([[R, W, L, U, D], [W, L, R, U, D]])
    nxt, act = pibt_step(obs, [[0, 1], [0, 2]], prefs, [1.0, 0.0], active=np.array([True, False]))
    assert nxt.tolist() == [[0, 2], [0, 2]] and act.tolist() == [R, W]
    nxt, act = pibt_step(obs, [[0, 1], [0, 2]], prefs, [1.0, 0.0])
    assert act.tolist() == [W, W]
    # removed agents may share a cell (with each other or with an agent on the map)
    nxt, act = pibt_step(obs, [[0, 1], [0, 1], [0, 1]], prefs[[0, 1, 1]], [1.0, 0.0, 2.0],
                         active=np.array([True, False, False]))
    assert act.tolist() == [R, W, W]
    with pytest.raises(ValueError, match="share a cell"):
        pibt_step(obs, [[0, 1], [0, 1]], prefs, [1.0, 0.0], active=np.array([True, True]))
    with pytest.raises(ValueError, match="off the map"):
        pibt_step(obs, [[0, 1], [0, 2]], prefs, [1.0, 0.0], fixed=[[-1, -1], [0, 2]], active=np.array([True, False]))
    with pytest.raises(ValueError, match="active"):
        pibt_step(obs, [[0, 1], [0, 2]], prefs, [1.0, 0.0], active=np.array([True]))


def test_active_mask_plans_as_the_agents_on_the_map_alone():
    """A step with removed agents equals the step planned for the agents on the map alone (their rows sliced
    out), with the swap rule and stepping aside, through the distance store and through dense fields."""
    from railgun_env.distance import DistanceStore

    rng = np.random.default_rng(5)
    for case in range(150):
        obs, pos = random_case(rng, max_side=9, density=0.2)
        n = len(pos)
        free = np.argwhere(~obs)
        goals = free[rng.integers(0, len(free), n)]
        prefs = np.array([rng.permutation(5) for _ in range(n)])
        pri = rng.random(n)
        active = rng.random(n) < 0.6
        live = np.flatnonzero(active)
        swap, aside = rng.random(n) < 0.5, rng.random(n) < 0.5
        dist = np.stack([distance_field(obs, g) for g in goals])
        for kw, kw_live in [({}, {}),
                            (dict(goals=goals, distances=DistanceStore(obs), swap=swap, aside=aside),
                             dict(goals=goals[live], distances=DistanceStore(obs), swap=swap[live], aside=aside[live])),
                            (dict(goals=goals, dist=dist, swap=True, aside=True),
                             dict(goals=goals[live], dist=dist[live], swap=True, aside=True))]:
            nxt, act = pibt_step(obs, pos, prefs, pri, active=active, **kw)
            nxt_live, act_live = pibt_step(obs, pos[live], prefs[live], pri[live], **kw_live)
            assert nxt[live].tolist() == nxt_live.tolist(), case
            assert (act[~active] == W).all() and act[live].tolist() == act_live.tolist()
            independent_check(obs, pos[live], nxt[live])


def test_preferences_from_scores():
    s = np.array([[0.1, 0.5, 0.2, 0.0, 0.2], [3.0, -1.0, 2.0, 2.0, 0.0]])
    assert preferences_from_scores(s).tolist() == [[1, 2, 4, 0, 3], [0, 2, 3, 4, 1]]
    rng = np.random.default_rng(0)
    p = np.array([[0.7, 0.3, 0.0, 0.0, 0.0]])
    firsts = np.array([preferences_from_scores(p, sample=True, rng=rng)[0] for _ in range(2000)])
    assert (np.sort(firsts, axis=1) == np.arange(5)).all()
    assert set(firsts[:, :2].ravel().tolist()) == {0, 1}  # zero-probability actions always come last
    assert len({tuple(r) for r in firsts[:, 2:].tolist()}) == 6  # ... in random order
    assert 0.65 < (firsts[:, 0] == 0).mean() < 0.75
    with pytest.raises(PreferenceError):
        preferences_from_scores(np.ones((3, 4)))
    with pytest.raises(PreferenceError):
        preferences_from_scores(-np.ones((2, 5)), sample=True)
    with pytest.raises(PreferenceError):
        pibt_step(np.zeros((2, 2), bool), [[0, 0]], [[0, 0, 1, 2, 3]], [0.0])


def rollout(instance, policy, on_target="nothing", steps=None):
    sim = Simulator(instance, collision_system="strict", on_target=on_target, max_episode_steps=steps)
    policy.reset()
    sim.trajectory = [sim.positions]
    while not sim.done:
        sim.step(policy.act(sim))  # strict: raises on any conflict
        sim.trajectory.append(sim.positions)
    return sim


def test_policy_solves_open_grid_and_is_deterministic():
    g = parse_pogema_map("\n".join(["......"] * 6))
    rng = np.random.default_rng(5)
    cells = np.argwhere(~g.obstacles)
    pick = rng.choice(len(cells), 16, replace=False)
    inst = Instance(g, cells[pick[:8]], cells[pick[8:]], max_episode_steps=64)
    a = rollout(inst, PIBTPolicy(seed=3))
    assert a.metrics()["CSR"] == 1.0
    validate_solution(inst, np.stack(a.trajectory))
    b = rollout(inst, PIBTPolicy(seed=3))
    assert a.metrics() == b.metrics() and (a.positions == b.positions).all()


def test_lifelong_single_agent_follows_shortest_paths():
    # one agent alone reaches goal k after exactly sum of the shortest distances between consecutive goals
    g = parse_pogema_map("....#...\n.##.#.#.\n........\n.#..##..")
    cells = np.argwhere(~g.obstacles)
    rng = np.random.default_rng(0)
    seq = cells[rng.choice(len(cells), 40)]
    seq = seq[np.r_[True, (seq[1:] != seq[:-1]).any(axis=1)]]
    start = np.array([[0, 0]])
    if (seq[0] == start[0]).all():
        seq = seq[1:]
    inst = Instance(g, start, seq[:1], goal_sequences=[seq])
    steps = 60
    sim = rollout(inst, PIBTPolicy(seed=0), on_target="restart", steps=steps)
    d = [distance_field(g.obstacles, seq[0])[0, 0]] + [distance_field(g.obstacles, seq[k])[tuple(seq[k - 1])] for k in range(1, len(seq))]
    expected = int((np.cumsum(d) <= steps).sum())
    assert sim.arrivals == expected


def test_lifelong_many_agents_collision_free():
    g = parse_pogema_map("\n".join([".........", ".#.#.#.#.", "........."] * 3))
    cells = np.argwhere(~g.obstacles)
    rng = np.random.default_rng(7)
    pick = rng.choice(len(cells), 24, replace=False)
    inst = Instance(g, cells[pick[:12]], cells[pick[12:]])
    sim = rollout(inst, PIBTPolicy(seed=1), on_target="restart", steps=100)
    assert sim.arrivals > 12


def test_pibt_episode_and_tuple_state():
    """PIBT through the evaluation pipeline's step-wise runner: solved, valid paths, SoC above the lower bound."""
    from railgun_policy.evaluation.algorithms import episode_seed, run_stepwise

    g = parse_pogema_map("\n".join(["......"] * 5))
    inst = Instance(g, [[0, 0], [4, 5], [2, 2]], [[4, 5], [0, 0], [2, 3]], max_episode_steps=64)
    got = {}
    rec = run_stepwise(inst, PIBTPolicy(), "pibt", "mapf", seed=0, on_paths=lambda i, r, p: got.update(paths=p))
    assert rec["CSR"] == 1.0
    paths = got["paths"]
    validate_solution(inst, paths)
    assert rec["SoC"] >= inst.lower_bound_soc()
    # the policy reads plain (obstacles, positions, goals) states too, and gives the same first action
    seed = episode_seed(inst, 0)
    a = PIBTPolicy(seed=seed).act((g.obstacles, inst.starts, inst.goals))
    assert (a == PIBTPolicy(seed=seed).act(Simulator(inst))).all()
    assert (inst.starts + np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]])[a] == paths[1]).all()
    short = Instance(g, inst.starts, inst.goals, max_episode_steps=2)
    assert run_stepwise(short, PIBTPolicy(), "pibt", "mapf", seed=0)["CSR"] == 0.0


def test_priorities_grow_off_goal_and_reset_on_arrival_or_new_goal():
    obs = parse_pogema_map(".....\n.....").obstacles
    pol = PIBTPolicy(seed=0)
    cells, goals = np.array([0, 9]), np.array([4, 5])
    pol.act_cells(obs, cells, goals, new_episode=True)
    p0 = pol.priorities.copy()
    assert (p0 >= 0).all() and (p0 < 1).all()
    pol.act_cells(obs, cells, goals)
    assert np.allclose(pol.priorities, p0 + 1)
    # agent 0 is handed a new goal (lifelong arrival), agent 1 stands on its goal: both reset
    pol.act_cells(obs, np.array([4, 5]), np.array([0, 5]))
    assert np.allclose(pol.priorities, p0)


def test_actions_from_moves():
    from railgun_policy.planners import actions_from_moves

    pos = np.array([[1, 1]] * 5)
    nxt = np.array([[1, 1], [0, 1], [2, 1], [1, 0], [1, 2]])
    assert actions_from_moves(pos, nxt).tolist() == [W, U, D, L, R]
    paths = np.stack([pos, nxt, nxt])
    assert actions_from_moves(paths[:-1], paths[1:]).tolist() == [[W, U, D, L, R], [W] * 5]
    with pytest.raises(ValueError, match="not to a neighbour"):
        actions_from_moves([[0, 0]], [[1, 1]])


@pytest.mark.parametrize("seed", range(6))
def test_pibt_baseline_in_finish_mode_plans_only_agents_on_the_map(seed):
    """With on_target="finish" agents that reached their goal leave the map: the strict simulator (no
    conflicts allowed) must accept every joint action, and removed agents' actions are waits."""
    from railgun_env.generators import make_instance

    inst = make_instance("random", height=12, width=12, num_agents=40, density=0.1, seed=seed, max_episode_steps=64)
    sim = Simulator(inst, collision_system="strict", on_target="finish", max_episode_steps=64)
    policy = PIBTPolicy(seed)
    removed_seen = False
    kept = None
    while not sim.done:
        active = sim.active.copy()
        actions = policy.act(sim)
        assert np.all(actions[~active] == 0)
        if kept is not None:  # removed agents keep the priorities they had when they left the map
            assert np.array_equal(policy.priorities[~active], kept[~active])
        kept = policy.priorities.copy()
        removed_seen |= not active.all()
        sim.step(actions)  # strict: raises on any vertex or swap conflict among agents on the map
    assert removed_seen and sim.metrics()["CSR"] == 1.0
