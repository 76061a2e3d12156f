"""Policy features: hand-worked channels, tie-breaking, symmetries, logits gathering and legal moves."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from railgun_env.distance import UNREACHABLE, DistanceStore, distance_fields
from railgun_env.grid import MOVES
from railgun_policy.features import (
    DEFAULT_FEATURE_SET,
    FEATURE_SETS,
    FeatureError,
    augment,
    build_features,
    build_features_batch,
    gather_agent_logits,
    get_feature_set,
    inverse_symmetry,
    legal_action_mask,
    neighbour_costs,
    transform_actions,
    transform_features,
    transform_grid,
    transform_logits,
    transform_positions,
)

# The hand-worked state: 3x4 map, obstacle at (1, 1).
#   row 0:  A0 .  .  .        agent 0 at (0, 0), goal (2, 2), cost 4; down and right lower it
#   row 1:  .  #  .  A1       agent 1 at (1, 3), goal (0, 0) (under agent 0), cost 4; up and left lower, down raises
#   row 2:  .  .  G0 .
OBS = np.zeros((3, 4), dtype=bool)
OBS[1, 1] = True
POS = np.array([[0, 0], [1, 3]])
GOALS = np.array([[2, 2], [0, 0]])


def hand_sources():
    fields = distance_fields(OBS, GOALS)
    return {
        "fields": dict(distances=fields),
        "store": dict(distances=DistanceStore(OBS)),
        # costs at (own, up, down, left, right), worked out by hand on the map above
        "costs": dict(costs=np.array([[4, UNREACHABLE, 3, UNREACHABLE, 3], [4, 3, 5, 3, UNREACHABLE]])),
    }


def zeros() -> np.ndarray:
    return np.zeros((3, 4), dtype=np.float32)


@pytest.mark.parametrize("source", ["fields", "store", "costs"])
def test_paper_channels_by_hand(source):
    f = build_features(OBS, POS, GOALS, feature_set="paper", **hand_sources()[source])
    assert f.shape == (6, 3, 4) and f.dtype == np.float32
    obstacle = zeros()
    obstacle[1, 1] = 1
    agent_index = zeros()
    agent_index[0, 0], agent_index[1, 3] = 0.5, 1.0
    goal_index = zeros()
    goal_index[2, 2], goal_index[0, 0] = 0.5, 1.0
    cost = zeros()
    cost[0, 0] = cost[1, 3] = 4 / 7
    # agent 0: down and right tie (offset (2, 2): no axis, both signs agree) -> fixed order: down (dy = +1)
    # agent 1: up and left tie, offset (-1, -3): the column axis is longer -> left (dx = -1)
    dx, dy = zeros(), zeros()
    dy[0, 0] = 1
    dx[1, 3] = -1
    expected = np.stack([obstacle, agent_index, goal_index, cost, dx, dy])
    np.testing.assert_allclose(f, expected, rtol=0, atol=1e-7)


@pytest.mark.parametrize("source", ["fields", "store", "costs"])
def test_railgun_v1_channels_by_hand(source):
    f = build_features(OBS, POS, GOALS, **hand_sources()[source])
    fs = get_feature_set("railgun_v1")
    assert DEFAULT_FEATURE_SET == "railgun_v1"
    assert f.shape == (12, 3, 4)
    ch = {name: f[i] for i, name in enumerate(fs.channels)}
    exp = {name: zeros() for name in fs.channels}
    exp["obstacle"][1, 1] = 1
    exp["agent"][0, 0] = exp["agent"][1, 3] = 1
    # move effects: agent 0 (up off-map 0, down -1, left off-map 0, right -1); agent 1 (up -1, down +1, left -1, right 0)
    exp["move_down"][0, 0] = exp["move_right"][0, 0] = -1
    exp["move_up"][1, 3] = exp["move_left"][1, 3] = -1
    exp["move_down"][1, 3] = 1
    exp["cost"][0, 0] = exp["cost"][1, 3] = math.log(5) / math.log(8)
    exp["goal"][2, 2] = exp["goal"][0, 0] = 1
    exp["goal_drow"][0, 0], exp["goal_dcol"][0, 0] = 2 / 4, 2 / 4
    exp["goal_drow"][1, 3], exp["goal_dcol"][1, 3] = -1 / 4, -3 / 4
    for cell in [(1, 0), (0, 1), (0, 3), (1, 2)]:  # the cells the four lowering moves lead to
        exp["demand"][cell] = 0.25
    for name in fs.channels:
        np.testing.assert_allclose(ch[name], exp[name], rtol=0, atol=1e-6, err_msg=name)


def test_at_goal_unreachable_and_inactive():
    obs = np.zeros((3, 4), dtype=bool)
    obs[:, 2] = True  # column 2 walls off column 3
    pos = np.array([[1, 0], [0, 3], [2, 1]])
    goals = np.array([[1, 0], [2, 0], [2, 1]])  # agent 0 on goal; agent 1 cannot reach its goal; agent 2 on goal
    fields = distance_fields(obs, goals)
    active = np.array([True, True, False])
    v1 = build_features(obs, pos, goals, fields, "railgun_v1", active=active)
    fs = get_feature_set("railgun_v1")
    c = fs.channel
    assert v1[c("at_goal"), 1, 0] == 1 and v1[c("at_goal")].sum() == 1  # agent 2 is inactive
    assert v1[c("agent")].sum() == 2 and v1[c("agent"), 2, 1] == 0
    assert v1[c("goal")].sum() == 2 and v1[c("goal"), 2, 1] == 0
    # agent 0 on its goal: up, down and right raise the cost, left is off the map; cost log(1)/.. = 0
    assert [v1[c(m), 1, 0] for m in ("move_up", "move_down", "move_left", "move_right")] == [1, 1, 0, 1]
    assert v1[c("cost"), 1, 0] == 0
    # agent 1: unreachable goal -> cost -1, every move 0
    assert v1[c("cost"), 0, 3] == -1
    assert all(v1[c(m), 0, 3] == 0 for m in ("move_up", "move_down", "move_left", "move_right"))
    assert v1[c("demand")].sum() == 0  # nobody has a lowering move
    paper = build_features(obs, pos, goals, fields, "paper", active=active)
    assert paper[3, 1, 0] == 0 and paper[4, 1, 0] == 0 and paper[5, 1, 0] == 0
    assert paper[3, 0, 3] == -1 and paper[4, 0, 3] == 0 and paper[5, 0, 3] == 0
    assert paper[1, 2, 1] == 0 and paper[2, 2, 1] == 0  # inactive agent 2 not drawn
    assert paper[1, 0, 3] == pytest.approx(2 / 3)  # index normalised by all N = 3 agents


def test_shared_goal_largest_index_wins():
    obs = np.zeros((2, 3), dtype=bool)
    pos = np.array([[0, 0], [0, 2], [1, 0]])
    goals = np.array([[1, 1], [1, 1], [0, 1]])  # agents 0 and 1 share a goal (lifelong MAPF)
    f = build_features(obs, pos, goals, distance_fields(obs, goals), "paper")
    assert f[2, 1, 1] == pytest.approx(2 / 3) and f[2, 0, 1] == pytest.approx(1.0)


# --------------------------------------------------------------------------------------------- tie-breaking
def _paper_move(obs, pos, goal) -> tuple[int, int]:
    f = build_features(obs, np.array([pos]), np.array([goal]), distance_fields(obs, np.array([goal])), "paper")
    return int(f[4][pos]), int(f[5][pos])  # (dx, dy)


def test_tie_break_rules():
    # a 6x3 map with a wall in column 1, rows 1..4: routes around the top and around the bottom
    obs = np.zeros((6, 3), dtype=bool)
    obs[1:5, 1] = True
    # agent (2,0), goal (3,2): top route 7 = bottom route 7; offset (1, 2) prefers columns, but right is blocked;
    # the row sign (+1) picks down over the fixed order's up
    assert _paper_move(obs, (2, 0), (3, 2)) == (0, 1)
    # mirrored: agent (3,0), goal (2,2): up
    assert _paper_move(obs, (3, 0), (2, 2)) == (0, -1)
    # a 5x3 map with a wall in column 1, rows 1..3: agent (2,0), goal (2,2): up and down tie, offset (0, 2)
    # resolves nothing -> fixed order up
    obs5 = np.zeros((5, 3), dtype=bool)
    obs5[1:4, 1] = True
    assert _paper_move(obs5, (2, 0), (2, 2)) == (0, -1)
    # open 4x4 map, agent (1,1) goal (3,2): down and right both lower; rows offset 2 > 1 -> down
    open4 = np.zeros((4, 4), dtype=bool)
    assert _paper_move(open4, (1, 1), (3, 2)) == (0, 1)
    # agent (1,1) goal (2,3): columns offset 2 > 1 -> right (the fixed order alone would say down)
    assert _paper_move(open4, (1, 1), (2, 3)) == (1, 0)
    # repeated builds agree (no hidden randomness)
    st = dict(obstacles=obs5, positions=np.array([[2, 0]]), goals=np.array([[2, 2]]))
    st["distances"] = distance_fields(obs5, st["goals"])
    batch = build_features_batch([st] * 4, "paper")
    assert (batch == batch[0]).all()


# --------------------------------------------------------------------------------------------- symmetries
def random_state(rng, h=7, w=10, n=9, density=0.25):
    obs = rng.random((h, w)) < density
    free = np.argwhere(~obs)
    pick = rng.choice(len(free), size=2 * n, replace=False)
    return obs, free[pick[:n]], free[pick[n:]]


def test_transform_positions_matches_grid():
    rng = np.random.default_rng(1)
    h, w = 5, 8
    cells = np.array([[r, c] for r in range(h) for c in range(w)])
    for sym in range(8):
        new = transform_positions(cells, h, w, sym)
        for (r, c), (nr, nc) in zip(cells, new):
            marker = np.zeros((h, w), dtype=int)
            marker[r, c] = 1
            assert np.argwhere(transform_grid(marker, sym)).tolist() == [[nr, nc]]
    # the 8 symmetries are distinct and each has its inverse
    a = rng.random((4, 6))
    images = [transform_grid(a, s) for s in range(8)]
    for s in range(8):
        np.testing.assert_array_equal(transform_grid(images[s], inverse_symmetry(s)), a)
        for t in range(s):
            assert images[s].shape != images[t].shape or not np.array_equal(images[s], images[t])
    t = torch.from_numpy(a)
    for s in range(8):
        np.testing.assert_array_equal(transform_grid(t, s).numpy(), images[s])


def test_transform_actions_move_transformed_agent():
    h, w = 6, 9
    cells = np.array([[r, c] for r in range(1, h - 1) for c in range(1, w - 1)])
    for sym in range(8):
        hs, ws = transform_grid(np.zeros((h, w)), sym).shape
        for a in range(5):
            nxt = cells + MOVES[a]
            ta = transform_actions(np.full(len(cells), a), sym)
            moved = transform_positions(cells, h, w, sym) + MOVES[ta]
            np.testing.assert_array_equal(moved, transform_positions(nxt, h, w, sym))
            assert ((moved >= 0) & (moved < [hs, ws])).all()
    # by hand: a quarter turn counter-clockwise sends up to left and right to up; a column flip swaps left/right
    assert transform_actions(np.array([0, 1, 2, 3, 4]), 1).tolist() == [0, 3, 4, 2, 1]
    assert transform_actions(np.array([0, 1, 2, 3, 4]), 4).tolist() == [0, 1, 2, 4, 3]
    assert transform_actions(np.array([-1, 3]), 2).tolist() == [-1, 4]  # ignore labels stay
    assert transform_actions(torch.tensor([-1, 1, 3]), 1).tolist() == [-1, 3, 2]


@pytest.mark.parametrize("name", ["railgun_v1", "paper"])
def test_features_commute_with_symmetries(name):
    """Rebuilding features from the transformed state equals transforming the original features."""
    fs = get_feature_set(name)
    rng = np.random.default_rng(7)
    for trial in range(6):
        obs, pos, goals = random_state(rng)
        h, w = obs.shape
        f = build_features(obs, pos, goals, distance_fields(obs, goals), name)
        low = neighbour_costs(distance_fields(obs, goals), pos)
        n_lower = (low[:, 1:] < low[:, :1]).sum(axis=1)
        for sym in range(8):
            obs_t = np.ascontiguousarray(transform_grid(obs, sym))
            pos_t = transform_positions(pos, h, w, sym)
            goals_t = transform_positions(goals, h, w, sym)
            rebuilt = build_features(obs_t, pos_t, goals_t, distance_fields(obs_t, goals_t), name)
            moved = transform_features(f, sym, name)
            assert moved.shape == rebuilt.shape
            if name == "railgun_v1":
                np.testing.assert_array_equal(moved, rebuilt)
                continue
            np.testing.assert_array_equal(moved[:4], rebuilt[:4])
            # the gradient: exact where a single move lowers the cost; otherwise both name a lowering move
            for i, (r, c) in enumerate(pos_t):
                g_moved = (int(moved[5, r, c]), int(moved[4, r, c]))
                g_rebuilt = (int(rebuilt[5, r, c]), int(rebuilt[4, r, c]))
                if n_lower[i] <= 1:
                    assert g_moved == g_rebuilt
                else:
                    d = distance_fields(obs_t, goals_t[i : i + 1])[0]
                    for dr, dc in (g_moved, g_rebuilt):
                        assert d[r + dr, c + dc] == d[r, c] - 1
    # torch input gives the same result
    obs, pos, goals = random_state(rng)
    f = build_features(obs, pos, goals, distance_fields(obs, goals), name)
    for sym in range(8):
        np.testing.assert_array_equal(transform_features(torch.from_numpy(f), sym, name).numpy(), transform_features(f, sym, name))


def test_augment_and_logits_follow_the_agents():
    rng = np.random.default_rng(3)
    obs, pos, goals = random_state(rng, h=6, w=9, n=5)
    h, w = obs.shape
    f = build_features(obs, pos, goals, distance_fields(obs, goals))
    actions = rng.integers(0, 5, size=len(pos))
    action_map = np.full((h, w), -1)
    action_map[pos[:, 0], pos[:, 1]] = actions
    logits = rng.standard_normal((5, h, w)).astype(np.float32)
    for sym in range(8):
        f_t, amap_t = augment(f, action_map, sym)
        assert f_t.shape[0] == f.shape[0] and amap_t.shape == f_t.shape[1:]
        pos_t = transform_positions(pos, h, w, sym)
        assert (amap_t >= 0).sum() == len(pos)
        # the augmented label moves the transformed agent to the transformed next cell
        nxt_t = transform_positions(pos + MOVES[actions], h, w, sym)
        np.testing.assert_array_equal(pos_t + MOVES[amap_t[pos_t[:, 0], pos_t[:, 1]]], nxt_t)
        # logits of action a at the agent's cell become logits of the remapped action at the moved cell
        lt = transform_logits(logits, sym)
        per_agent = gather_agent_logits(logits, pos)
        per_agent_t = gather_agent_logits(lt, pos_t)
        for a in range(5):
            ta = transform_actions(np.full(len(pos), a), sym)
            np.testing.assert_array_equal(per_agent_t[np.arange(len(pos)), ta], per_agent[:, a])
        lt_torch = transform_logits(torch.from_numpy(logits), sym)
        np.testing.assert_array_equal(lt_torch.numpy(), lt)


# --------------------------------------------------------------------------------------------- gather / legal
def test_gather_agent_logits_by_hand():
    # logits[a, r, c] = 100 a + 10 r + c
    a, r, c = np.meshgrid(np.arange(5), np.arange(3), np.arange(4), indexing="ij")
    logits = (100 * a + 10 * r + c).astype(np.float32)
    pos = np.array([[0, 0], [2, 3], [1, 2]])
    expected = np.array([[0, 100, 200, 300, 400], [23, 123, 223, 323, 423], [12, 112, 212, 312, 412]])
    np.testing.assert_array_equal(gather_agent_logits(logits, pos), expected)
    t = torch.from_numpy(logits)
    np.testing.assert_array_equal(gather_agent_logits(t, torch.from_numpy(pos)).numpy(), expected)
    batch = np.stack([logits, logits + 1000])
    bpos = np.stack([pos, pos[::-1]])
    out = gather_agent_logits(batch, bpos)
    assert out.shape == (2, 3, 5)
    np.testing.assert_array_equal(out[0], expected)
    np.testing.assert_array_equal(out[1], expected[::-1] + 1000)
    np.testing.assert_array_equal(gather_agent_logits(torch.from_numpy(batch), bpos).numpy(), out)
    flat = gather_agent_logits(torch.from_numpy(batch), pos, batch_index=[1, 0, 1])
    np.testing.assert_array_equal(flat.numpy(), expected + np.array([[1000], [0], [1000]]))
    with pytest.raises(FeatureError):
        gather_agent_logits(logits, np.array([[3, 0]]))


def test_legal_action_mask_by_hand():
    pos = np.array([[0, 0], [1, 3], [1, 0], [2, 1]])
    #                      wait   up     down   left   right
    expected = np.array(
        [
            [True, False, True, False, True],  # top-left corner
            [True, True, True, True, False],  # right edge
            [True, True, True, False, False],  # left edge, obstacle to the right
            [True, False, False, True, True],  # bottom edge, obstacle above
        ]
    )
    np.testing.assert_array_equal(legal_action_mask(OBS, pos), expected)


def test_bad_inputs_raise():
    fields = distance_fields(OBS, GOALS)
    with pytest.raises(FeatureError, match="unknown feature set"):
        build_features(OBS, POS, GOALS, fields, "nope")
    with pytest.raises(FeatureError, match="outside"):
        build_features(OBS, np.array([[0, 0], [3, 0]]), GOALS, fields)
    with pytest.raises(FeatureError, match="obstacle"):
        build_features(OBS, np.array([[0, 0], [1, 1]]), GOALS, fields)
    with pytest.raises(FeatureError, match="distances"):
        build_features(OBS, POS, GOALS, fields[:1])
    with pytest.raises(FeatureError, match="either distances"):
        build_features(OBS, POS, GOALS)
    with pytest.raises(FeatureError, match="symmetry"):
        transform_grid(OBS, 8)
    assert set(FEATURE_SETS) >= {"paper", "railgun_v1"}
    assert get_feature_set("paper").spec()["version"] == 1


def test_features_from_simulator_follow_the_rollout():
    from railgun_env import Instance, Simulator, parse_pogema_map
    from railgun_policy.features import features_from_simulator

    grid = parse_pogema_map(".....\n.#...\n.....")
    inst = Instance(grid=grid, starts=np.array([[0, 0], [2, 4]]), goals=np.array([[0, 2], [2, 1]]))
    sim = Simulator(inst, on_target="finish")
    fs = get_feature_set("railgun_v1")
    sim.step(np.array([4, 3]))  # both move one step towards their goals
    f = features_from_simulator(sim)
    assert np.argwhere(f[fs.channel("agent")]).tolist() == [[0, 1], [2, 3]]
    assert f[fs.channel("move_right"), 0, 1] == -1 and f[fs.channel("move_left"), 2, 3] == -1
    sim.step(np.array([4, 3]))  # agent 0 reaches its goal and leaves the map (finish mode)
    f = features_from_simulator(sim)
    assert np.argwhere(f[fs.channel("agent")]).tolist() == [[2, 2]]
    assert np.argwhere(f[fs.channel("goal")]).tolist() == [[2, 1]]
    with pytest.raises(FeatureError, match="map"):
        build_features(np.zeros((4, 4), bool), sim.positions, sim.goals, inst.distances)


@pytest.mark.parametrize("name", sorted(FEATURE_SETS))
def test_batched_build_equals_one_state_at_a_time(name):
    """One vectorized build over a batch (differing agent counts, inactive agents, agents on their goals)
    gives exactly each state's own features."""
    rng = np.random.default_rng(7)
    states = []
    for n in (1, 5, 9, 3):
        obs, pos, goals = random_state(rng, h=8, w=8, n=n)
        goals[0] = pos[0]  # one agent at its goal
        active = rng.random(n) < 0.7
        states.append(dict(obstacles=obs, positions=pos, goals=goals, active=active, distances=distance_fields(obs, goals)))
    batch = build_features_batch(states, name)
    assert batch.shape == (4, get_feature_set(name).num_channels, 8, 8)
    for b, s in enumerate(states):
        one = build_features(s["obstacles"], s["positions"], s["goals"], s["distances"], name, active=s["active"])
        np.testing.assert_array_equal(batch[b], one)
    with pytest.raises(FeatureError, match="on an obstacle"):
        fs = get_feature_set(name)
        obs = states[0]["obstacles"]
        blocked = np.argwhere(obs)[0]
        fs.build_flat(obs[None], [0], blocked[None], blocked[None], np.zeros((1, 5)), [0], [1])
