"""Tests of the Gymnasium and PettingZoo environments (railgun_env.envs)."""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import railgun_env
from railgun_env import ActionError, Instance, MapError, RailgunGymEnv, RailgunParallelEnv, parallel_env
from railgun_env.envs.observations import FovBuilder
from railgun_env.generators import make_instance


def _shared_dir() -> Path:
    env = os.environ.get("RAILGUN_SHARED")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[1].parent / "shared"


TRACES = _shared_dir() / "pogema" / "traces"


def _trace_lines():
    if not TRACES.is_dir():
        return []
    out = []
    for f in sorted(TRACES.glob("*.jsonl")):
        out.extend(json.loads(line) for line in f.read_text().splitlines() if line.strip())
    return out


# ------------------------------------------------------------------ POGEMA trace replay through the Gymnasium env


def test_trace_replay_through_gym_env():
    traces = _trace_lines()
    if not traces:
        pytest.skip(f"../shared/pogema/traces not found at {TRACES} (set RAILGUN_SHARED to the shared folder)")
    assert len(traces) == 246
    for tr in traces:
        case = tr["case"]
        lifelong = tr["on_target"] == "restart"
        env = gym.make(
            "RailgunMAPF-v0",
            grid=tr["grid"],
            starts=tr["starts"],
            goals=tr["goals"],
            goal_sequences=tr.get("goal_sequences"),
            collision_system=tr["collision_system"],
            on_target=tr["on_target"],
            max_episode_steps=tr["max_episode_steps"],
            disable_env_checker=True,
        )
        obs, info = env.reset(seed=0)
        assert obs["positions"].tolist() == tr["starts"], case
        T = len(tr["actions"])
        for t, action in enumerate(tr["actions"]):
            obs, reward, terminated, truncated, info = env.step(np.array(action, dtype=np.int64))
            assert info["positions"].tolist() == tr["positions"][t], f"{case} step {t}"
            assert obs["positions"].tolist() == tr["positions"][t], f"{case} step {t}"
            if lifelong:
                assert info["goals"].tolist() == tr["goals_per_step"][t], f"{case} step {t}"
            if tr["on_target"] == "finish":
                assert info["active"].tolist() == tr["active"][t], f"{case} step {t}"
            assert terminated == tr["terminated"][t], f"{case} step {t}"
            assert truncated == tr["truncated"][t], f"{case} step {t}"
            assert ("metrics" in info) == (t == T - 1), f"{case} step {t}"
        for key, value in tr["metrics"].items():
            assert info["metrics"][key] == pytest.approx(value), f"{case} metric {key}"


# ------------------------------------------------------------------ API checkers and defaults


def _quiet_check_env(env):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=False)
    problems = [str(w.message) for w in caught if "railgun" in str(w.filename) or "env_checker" in str(w.filename)]
    assert not problems, problems


def test_gym_make_default_works():
    env = gym.make("RailgunMAPF-v0")
    obs, info = env.reset()
    assert obs["map"].shape == (4, 32, 32) and obs["map"].dtype == np.float32
    assert obs["positions"].shape == (16, 2) and obs["positions"].dtype == np.int64
    assert obs["goals"].shape == (16, 2)
    assert env.action_space == gym.spaces.MultiDiscrete([5] * 16)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert info["positions"].shape == (16, 2)
    assert env.unwrapped.on_target == "nothing"
    assert gym.make("RailgunLMAPF-v0").unwrapped.on_target == "restart"


@pytest.mark.parametrize("env_id", ["RailgunMAPF-v0", "RailgunLMAPF-v0"])
def test_gymnasium_check_env(env_id):
    _quiet_check_env(gym.make(env_id, num_agents=8, render_mode="rgb_array"))
    _quiet_check_env(gym.make(env_id, map="puzzle", num_agents=3, render_mode="ansi"))
    _quiet_check_env(gym.make(env_id, map="....#\n.#...\n.....", num_agents=4))


@pytest.mark.parametrize("on_target", ["nothing", "restart", "finish"])
def test_pettingzoo_parallel_api(on_target):
    env = parallel_env(map="random", num_agents=8, on_target=on_target, max_episode_steps=48)
    parallel_api_test(env, num_cycles=100)
    env = RailgunParallelEnv(map="puzzle", num_agents=3, on_target=on_target, max_episode_steps=64, obs_radius=2)
    parallel_api_test(env, num_cycles=100)


def test_seeded_reset_reproducible_and_new_instances():
    env = RailgunGymEnv(map="random", num_agents=8, seed=3)
    first, _ = env.reset()
    again, _ = env.reset(seed=3)
    assert all(np.array_equal(first[k], again[k]) for k in first)
    other, _ = env.reset(seed=4)
    assert not np.array_equal(first["map"][0], other["map"][0])  # another random map
    nxt, _ = env.reset()  # unseeded resets continue with the next seeds
    want, _ = RailgunGymEnv(map="random", num_agents=8, seed=5).reset()
    assert all(np.array_equal(nxt[k], want[k]) for k in nxt)
    # a bare map string: the map stays, starts/goals are drawn per seed
    m = RailgunGymEnv(map="......\n.#..#.\n......", num_agents=3)
    a, _ = m.reset(seed=1)
    b, _ = m.reset(seed=1)
    assert np.array_equal(a["positions"], b["positions"]) and np.array_equal(a["goals"], b["goals"])


def test_explicit_instance_is_replayed_whatever_the_seed():
    inst = Instance(railgun_env.parse_pogema_map("....\n.#..\n...."), [[0, 0], [2, 3]], [[2, 0], [0, 3]])
    env = gym.make("RailgunMAPF-v0", instance=inst)
    for seed in (0, 1, 99, None):
        obs, info = env.reset(seed=seed)
        assert obs["positions"].tolist() == [[0, 0], [2, 3]]
        assert obs["goals"].tolist() == [[2, 0], [0, 3]]
    pz = parallel_env(instance=inst)
    for seed in (0, 7):
        pz.reset(seed=seed)
        assert pz.simulator.positions.tolist() == [[0, 0], [2, 3]]


# ------------------------------------------------------------------ observation content on a hand-made map

HAND_MAP = "............\n.#..........\n............"  # 3 x 12, one obstacle at (1, 1)


def test_fov_observation_content():
    env = RailgunParallelEnv(grid=HAND_MAP, starts=[[0, 0], [0, 2]], goals=[[2, 0], [0, 11]], obs_radius=2)
    obs, _ = env.reset()
    o = obs["agent_0"]
    assert o.shape == (4, 5, 5) and o.dtype == np.float32
    # window cell [a, b] = map cell (0 - 2 + a, 0 - 2 + b): rows/cols -2, -1 are off the map (obstacles)
    want_obstacles = np.array(
        [[1, 1, 1, 1, 1],
         [1, 1, 1, 1, 1],
         [1, 1, 0, 0, 0],
         [1, 1, 0, 1, 0],
         [1, 1, 0, 0, 0]], dtype=np.float32)
    assert np.array_equal(o[0], want_obstacles)
    want_agents = np.zeros((5, 5), np.float32)
    want_agents[2, 4] = 1.0  # agent 1 at (0, 2); the observer itself is not shown
    assert np.array_equal(o[1], want_agents)
    want_goal = np.zeros((5, 5), np.float32)
    want_goal[4, 2] = 1.0  # goal (2, 0)
    assert np.array_equal(o[2], want_goal)
    # cost-to-go to (2, 0): d(0,0)=2, d(1,0)=1, d(2,0)=0, d(0,1)=3, d(2,1)=1, d(0,2)=4, d(1,2)=3, d(2,2)=2; / (2r = 4)
    ctg = o[3]
    assert ctg[2, 2] == 0.0
    assert ctg[3, 2] == pytest.approx(-0.25) and ctg[4, 2] == pytest.approx(-0.5)
    assert ctg[2, 3] == pytest.approx(0.25) and ctg[4, 3] == pytest.approx(-0.25)
    assert ctg[2, 4] == pytest.approx(0.5) and ctg[3, 4] == pytest.approx(0.25) and ctg[4, 4] == 0.0
    assert ctg[3, 3] == 1.0 and (ctg[:2] == 1.0).all() and (ctg[:, :2] == 1.0).all()
    # agent 1's goal (0, 11) is far to the right: shown on the window's right border, same row
    o1 = obs["agent_1"]
    want_goal1 = np.zeros((5, 5), np.float32)
    want_goal1[2, 4] = 1.0
    assert np.array_equal(o1[2], want_goal1)
    assert o1[1, 2, 0] == 1.0 and o1[1].sum() == 1.0  # agent 0 two cells to the left


def test_fov_goal_direction_diagonal():
    # agent at (0, 0), goal (6, 3) on an empty 7x7 map, r = 2: the ray (6, 3) * 2/6 = (2, 1) -> window [4, 3]
    b = FovBuilder(np.zeros((7, 7), bool), 1, radius=2)
    o = b.build(np.array([0]), np.array([6 * 7 + 3]))
    assert np.argwhere(o[0, 2]).tolist() == [[4, 3]]


def _bfs(obstacles, goal):
    """Plain-Python BFS distances to ``goal`` (None where unreachable)."""
    h, w = obstacles.shape
    dist = [[None] * w for _ in range(h)]
    dist[goal[0]][goal[1]] = 0
    queue = [tuple(goal)]
    for r, c in queue:
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= nr < h and 0 <= nc < w and not obstacles[nr, nc] and dist[nr][nc] is None:
                dist[nr][nc] = dist[r][c] + 1
                queue.append((nr, nc))
    return dist


def _reference_fov(obstacles, positions, goals, visible, r):
    """The field-of-view observation of each agent from its definition (`FovBuilder`), one BFS per agent."""
    h, w = obstacles.shape
    s = 2 * r + 1
    out = np.zeros((len(positions), 4, s, s), np.float32)
    shown = {tuple(p) for p, v in zip(positions.tolist(), visible) if v}
    for i, ((pr, pc), goal) in enumerate(zip(positions.tolist(), goals.tolist())):
        dist = _bfs(obstacles, goal)
        d0 = dist[pr][pc]
        for a in range(s):
            for b in range(s):
                cr, cc = pr - r + a, pc - r + b
                inside = 0 <= cr < h and 0 <= cc < w
                out[i, 0, a, b] = 1.0 if not inside or obstacles[cr, cc] else 0.0
                out[i, 1, a, b] = 1.0 if inside and (cr, cc) in shown and (cr, cc) != (pr, pc) else 0.0
                d = dist[cr][cc] if inside else None
                out[i, 3, a, b] = 1.0 if d is None or d0 is None else np.clip(np.float32(d - d0) * np.float32(1 / (2 * r)), -1, 1)
        # the goal, or the window cell nearest to where the line towards it leaves the window: the rounding
        # of an exact tie (x.5) is left to the kernel's floating point, so both cells are allowed there
        dr, dc = goal[0] - pr, goal[1] - pc
        far = max(abs(dr), abs(dc))
        options = [(dr,), (dc,)]
        if far > r:
            options = [{(2 * x * r + far) // (2 * far), (2 * x * r + far - 1) // (2 * far)} for x in (dr, dc)]
        out[i, 2] = np.nan
        for gr in options[0]:
            for gc in options[1]:
                out[i, 2, gr + r, gc + r] = 1.0
    return out


def _assert_fov_equal(got, want):
    """Channels 0, 1 and 3 equal; channel 2 one 1 per agent, where ``want`` allows it (1) or is unset (NaN)."""
    np.testing.assert_array_equal(got[:, [0, 1, 3]], want[:, [0, 1, 3]])
    goal, allowed = got[:, 2], want[:, 2] == 1.0
    assert ((goal == 0.0) | (goal == 1.0)).all() and (goal.sum(axis=(1, 2)) == 1.0).all()
    assert (allowed | (goal == 0.0)).all(), np.argwhere(~allowed & (goal == 1.0))[:3]


@pytest.mark.parametrize("kind, seed", [("random", 0), ("random", 1), ("maze", 2), ("maze", 3), ("warehouse", 4)])
def test_fov_observation_matches_a_bfs_per_agent(kind, seed):
    """The observations of all agents equal the definition computed with a plain BFS per agent: on random maps,
    mazes (walls split windows into parts joined only outside them), with shared and unreachable goals and
    hidden (removed) agents."""
    from railgun_env.distance import DistanceStore

    rng = np.random.default_rng(seed)
    inst = make_instance(kind, num_agents=24, seed=seed)
    obs = inst.grid.obstacles.copy()
    h, w = obs.shape
    free = np.argwhere(~obs)
    for step in range(3):
        pos = free[rng.choice(len(free), 24, replace=False)]
        goals = free[rng.integers(0, len(free), 24)]
        goals[:4] = goals[4]  # a shared goal
        visible = rng.random(24) < 0.8
        for r in (1, 3, 5):
            b = FovBuilder(obs, 24, radius=r, distances=DistanceStore(obs))
            got = b.build(pos[:, 0] * w + pos[:, 1], goals[:, 0] * w + goals[:, 1], visible)
            _assert_fov_equal(got, _reference_fov(obs, pos, goals, visible, r))
    # a wall cutting the map in two: goals on the other side are unreachable (cost-to-go all 1)
    cut = obs.copy()
    cut[:, w // 2] = True
    free = np.argwhere(~cut)
    pos = free[rng.choice(len(free), 24, replace=False)]
    goals = free[rng.integers(0, len(free), 24)]
    b = FovBuilder(cut, 24, radius=4, distances=DistanceStore(cut))
    got = b.build(pos[:, 0] * w + pos[:, 1], goals[:, 0] * w + goals[:, 1])
    _assert_fov_equal(got, _reference_fov(cut, pos, goals, np.ones(24, bool), 4))
    assert (got[:, 3] == 1.0).all(axis=(1, 2)).any()


def test_gym_map_observation_content():
    env = RailgunGymEnv(grid=HAND_MAP, starts=[[0, 0], [0, 2]], goals=[[2, 0], [0, 11]])
    obs, _ = env.reset()
    m = obs["map"]
    assert np.array_equal(m[0], railgun_env.parse_pogema_map(HAND_MAP).obstacles.astype(np.float32))
    assert np.argwhere(m[1]).tolist() == [[0, 0], [0, 2]]
    assert np.argwhere(m[2]).tolist() == [[0, 11], [2, 0]]
    # cost-to-go at the agents' cells: d = 2 and 9, divided by H + W = 15
    assert m[3, 0, 0] == pytest.approx(2 / 15) and m[3, 0, 2] == pytest.approx(9 / 15)
    assert np.count_nonzero(m[3]) == 2
    obs, *_ = env.step([2, 4])  # agent 0 down to (1, 0), agent 1 right to (0, 3)
    m = obs["map"]
    assert np.argwhere(m[1]).tolist() == [[0, 3], [1, 0]]
    assert m[3, 1, 0] == pytest.approx(1 / 15) and m[3, 0, 3] == pytest.approx(8 / 15)
    assert np.count_nonzero(m[3]) == 2
    assert obs["positions"].tolist() == [[1, 0], [0, 3]]


# ------------------------------------------------------------------ rewards and termination on tiny instances

CORRIDOR = "...."


def test_gym_rewards_and_termination_mapf():
    # agent 0 walks (0,0) -> (0,2); agent 1 starts on its goal (0,3)
    env = RailgunGymEnv(grid=CORRIDOR, starts=[[0, 0], [0, 3]], goals=[[0, 2], [0, 3]], max_episode_steps=10)
    env.reset()
    _, r, term, trunc, info = env.step([4, 0])
    assert (r, term, trunc) == (-1.0, False, False) and "metrics" not in info
    _, r, term, trunc, info = env.step([4, 0])
    assert (r, term, trunc) == (0.0, True, False)
    # POGEMA costs: agent 0 arrives at step 1 -> 2; agent 1 sits on its goal from the start -> 1
    assert info["metrics"]["SoC"] == 3 and info["metrics"]["makespan"] == 2 and info["metrics"]["CSR"] == 1.0
    with pytest.raises(RuntimeError):
        env.step([0, 0])


def test_gym_make_max_episode_steps_reaches_the_simulator():
    # gymnasium turns max_episode_steps into a TimeLimit wrapper; the simulator must get the same limit
    for kwargs in ({"max_episode_steps": 3}, {"episode_steps": 3}):
        env = gym.make("RailgunMAPF-v0", grid="....\n####", starts=[[0, 0]], goals=[[0, 3]], **kwargs)
        assert env.unwrapped.simulator.max_episode_steps == 3
        env.reset()
        flags = [env.step([0])[2:4] for _ in range(3)]
        assert flags == [(False, False), (False, False), (False, True)]
    env = gym.make("RailgunLMAPF-v0", map="random", num_agents=4, max_episode_steps=300)
    env.reset(seed=2)
    assert env.unwrapped.simulator.max_episode_steps == 300
    assert len(env.unwrapped.instance.goal_sequences[0]) >= 300
    with pytest.raises(ValueError, match="given twice"):
        gym.make("RailgunMAPF-v0", max_episode_steps=5, episode_steps=6)


def test_gym_truncation_and_lifelong_reward():
    env = RailgunGymEnv(grid=CORRIDOR, starts=[[0, 0]], goals=[[0, 3]], max_episode_steps=2)
    env.reset()
    assert env.step([0])[2:4] == (False, False)
    _, r, term, trunc, info = env.step([0])
    assert (r, term, trunc) == (-1.0, False, True) and info["metrics"]["ISR"] == 0.0
    # lifelong: goals (0,1) then (0,0) then (0,1) ...; moving right then left reaches one goal per step
    env = RailgunGymEnv(grid=CORRIDOR, starts=[[0, 0]], goals=[[0, 1]], goal_sequences=[[[0, 1], [0, 0]]],
                        on_target="restart", max_episode_steps=3)
    env.reset()
    rewards, goals = [], []
    for a in (4, 3, 4):
        _, r, term, trunc, info = env.step([a])
        rewards.append(r)
        goals.append(info["goals"].tolist())
        assert not term
    assert rewards == [1.0, 1.0, 1.0] and trunc
    assert goals == [[[0, 0]], [[0, 1]], [[0, 0]]]
    assert info["metrics"]["avg_throughput"] == pytest.approx(1.0)


def test_pettingzoo_rewards_and_termination():
    env = RailgunParallelEnv(grid=CORRIDOR, starts=[[0, 0], [0, 3]], goals=[[0, 2], [0, 3]], max_episode_steps=10)
    env.reset()
    _, rew, term, trunc, _ = env.step({"agent_0": 4, "agent_1": 0})
    assert rew == {"agent_0": pytest.approx(-0.01), "agent_1": 0.0}
    assert not any(term.values()) and not any(trunc.values())
    # agent 1 leaves its goal: -1 and the step penalty
    _, rew, term, _, _ = env.step({"agent_0": 0, "agent_1": 3})
    assert rew["agent_1"] == pytest.approx(-1.01) and rew["agent_0"] == pytest.approx(-0.01)
    _, rew, term, trunc, infos = env.step({"agent_0": 4, "agent_1": 4})
    assert rew == {"agent_0": pytest.approx(1.0), "agent_1": pytest.approx(1.0)}
    assert term == {"agent_0": True, "agent_1": True} and trunc == {"agent_0": False, "agent_1": False}
    assert env.agents == [] and infos["agent_0"]["metrics"]["CSR"] == 1.0


def test_pettingzoo_finish_mode_removes_agents():
    # agent 0 reaches (0,1) at once and leaves the map; agent 1 walks through that cell to (0,0)
    env = RailgunParallelEnv(grid=CORRIDOR, starts=[[0, 0], [0, 3]], goals=[[0, 1], [0, 0]], on_target="finish",
                             max_episode_steps=10)
    env.reset()
    obs, rew, term, _, _ = env.step({"agent_0": 4, "agent_1": 3})
    assert term == {"agent_0": True, "agent_1": False} and env.agents == ["agent_1"]
    assert rew["agent_0"] == 1.0 and rew["agent_1"] == pytest.approx(-0.01)
    obs, rew, term, _, _ = env.step({"agent_1": 3})
    assert set(obs) == {"agent_1"} and env.simulator.positions[1].tolist() == [0, 1]
    assert obs["agent_1"][1].sum() == 0.0  # the removed agent is not shown
    obs, rew, term, _, infos = env.step({"agent_1": 3})
    assert term == {"agent_1": True} and env.agents == [] and rew["agent_1"] == 1.0
    assert infos["agent_1"]["metrics"]["CSR"] == 1.0


# ------------------------------------------------------------------ rendering


def test_render_modes():
    env = gym.make("RailgunMAPF-v0", grid=HAND_MAP, starts=[[0, 0]], goals=[[0, 3]], render_mode="ansi")
    env.reset()
    text = env.render()
    assert isinstance(text, str) and len(text.strip().splitlines()) == 3
    env = RailgunGymEnv(map="random", num_agents=4, render_mode="rgb_array")
    env.reset()
    img = env.render()
    assert img.shape == (32 * 8, 32 * 8, 3) and img.dtype == np.uint8
    pz = RailgunParallelEnv(grid=HAND_MAP, starts=[[0, 0]], goals=[[2, 0]], render_mode="rgb_array")
    pz.reset()
    assert pz.render().shape == (3 * 8, 12 * 8, 3)
    with pytest.raises(ValueError, match="render_mode"):
        RailgunGymEnv(render_mode="human")


# ------------------------------------------------------------------ bad inputs


def test_bad_actions_raise_action_error():
    env = gym.make("RailgunMAPF-v0", num_agents=4)
    env.reset()
    with pytest.raises(ActionError, match="shape"):
        env.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(ActionError, match="outside 0..4"):
        env.step(np.array([0, 5, 0, 0]))
    pz = parallel_env(num_agents=2)
    pz.reset()
    with pytest.raises(ActionError, match="unknown agent"):
        pz.step({"agent_0": 0, "agent_7": 1})
    with pytest.raises(ActionError, match="outside 0..4"):
        pz.step({"agent_0": 0, "agent_1": -1})


def test_bad_configuration_errors():
    with pytest.raises(MapError, match="unknown map 'nosuchmap'"):
        gym.make("RailgunMAPF-v0", map="nosuchmap")
    with pytest.raises(ValueError, match="30 agents|num_agents"):
        RailgunGymEnv(map="...\n.#.\n...", num_agents=30)
    with pytest.raises(ValueError):
        RailgunGymEnv(map="puzzle", num_agents=40)
    with pytest.raises(ValueError, match="both starts and goals"):
        RailgunGymEnv(grid=CORRIDOR, starts=[[0, 0]])
    with pytest.raises(ValueError, match="duplicate start"):
        RailgunGymEnv(grid=CORRIDOR, starts=[[0, 0], [0, 0]], goals=[[0, 1], [0, 2]])
    with pytest.raises(ValueError, match="collision_system"):
        RailgunGymEnv(collision_system="bouncy")


def test_trace_replay_through_pettingzoo_env():
    traces = _trace_lines()
    if not traces:
        pytest.skip(f"../shared/pogema/traces not found at {TRACES} (set RAILGUN_SHARED to the shared folder)")
    for tr in traces:
        case = tr["case"]
        env = RailgunParallelEnv(grid=tr["grid"], starts=tr["starts"], goals=tr["goals"],
                                 goal_sequences=tr.get("goal_sequences"), collision_system=tr["collision_system"],
                                 on_target=tr["on_target"], max_episode_steps=tr["max_episode_steps"], obs_radius=2)
        env.reset(seed=0)
        names = env.possible_agents
        for t, action in enumerate(tr["actions"]):
            live = list(env.agents)
            _, _, term, trunc, infos = env.step({a: action[i] for i, a in enumerate(names) if a in live})
            assert env.simulator.positions.tolist() == tr["positions"][t], f"{case} step {t}"
            if tr["on_target"] == "finish":
                assert all(term[a] == (not tr["active"][t][names.index(a)]) or tr["terminated"][t] for a in live), case
            else:
                assert all(v == tr["terminated"][t] for v in term.values()), f"{case} step {t}"
            assert all(v == tr["truncated"][t] for v in trunc.values()), f"{case} step {t}"
        assert env.agents == [], case
        metrics = infos[live[0]]["metrics"]
        for key, value in tr["metrics"].items():
            assert metrics[key] == pytest.approx(value), f"{case} metric {key}"


def test_reset_with_options_instance():
    env = RailgunGymEnv(grid=HAND_MAP, starts=[[0, 0]], goals=[[2, 0]])
    other = Instance(railgun_env.parse_pogema_map(HAND_MAP), [[2, 11]], [[0, 11]])
    obs, _ = env.reset(options={"instance": other})
    assert obs["positions"].tolist() == [[2, 11]] and obs["goals"].tolist() == [[0, 11]]
    bigger = Instance(railgun_env.parse_pogema_map(HAND_MAP), [[2, 11], [0, 0]], [[0, 11], [2, 0]])
    with pytest.raises(ValueError, match="does not fit"):
        env.reset(options={"instance": bigger})


def test_reuse_obs_buffer_gives_the_same_observations():
    inst = make_instance("random", num_agents=10, seed=4)
    fresh = RailgunParallelEnv(instance=inst, max_episode_steps=20)
    reuse = RailgunParallelEnv(instance=inst, max_episode_steps=20, reuse_obs_buffer=True)
    a, _ = fresh.reset()
    b, _ = reuse.reset()
    rng = np.random.default_rng(0)
    first_fresh, first_reuse = a["agent_0"], b["agent_0"]
    for _ in range(5):
        assert all(np.array_equal(a[k], b[k]) for k in a)
        acts = {k: int(v) for k, v in zip(fresh.possible_agents, rng.integers(0, 5, 10))}
        a, *_ = fresh.step(acts)
        b, *_ = reuse.step(acts)
    assert np.shares_memory(b["agent_0"], first_reuse)  # one buffer, overwritten at every step
    assert not np.shares_memory(a["agent_0"], first_fresh)  # fresh arrays by default


@pytest.mark.parametrize("bad", [1.7, "2", None, 2**70])
def test_parallel_env_refuses_actions_the_gym_env_refuses(bad):
    kwargs = dict(map="random", num_agents=2, seed=0)
    gym_env, pz_env = RailgunGymEnv(**kwargs), RailgunParallelEnv(**kwargs)
    gym_env.reset(seed=0)
    pz_env.reset(seed=0)
    with pytest.raises(ActionError):
        gym_env.step([bad, 0])
    with pytest.raises(ActionError):  # all agents given
        pz_env.step({"agent_0": bad, "agent_1": 0})
    with pytest.raises(ActionError):  # one agent given, the other waits
        pz_env.step({"agent_0": bad})
    assert pz_env.simulator.t == 0
    pz_env.step({"agent_0": 1.0, "agent_1": np.int64(0)})  # integral values of any numeric type are fine
    assert pz_env.simulator.t == 1


@pytest.mark.parametrize("env_class", [RailgunGymEnv, RailgunParallelEnv])
def test_reset_refuses_bad_seeds_and_options(env_class):
    from railgun_env.envs import EnvConfigError

    env = env_class(map="random", num_agents=2, seed=0)
    env.reset(seed=0)
    for seed in (-5, 1.5, "3", True):
        with pytest.raises(Exception, match="seed|Seed") as caught:
            env.reset(seed=seed)
        assert not isinstance(caught.value, (AttributeError, TypeError))
    with pytest.raises(EnvConfigError, match="options must be a dict"):
        env.reset(options=[1, 2])
    with pytest.raises(EnvConfigError, match="must be a railgun_env.Instance, got str"):
        env.reset(options={"instance": "x"})
    env.reset(seed=1, options={"something_else": 1})  # other keys are left to other layers


@pytest.mark.parametrize("bad", [2.5, True, "2"])
def test_env_refuses_a_fractional_or_boolean_agent_count(bad):
    from railgun_env.envs import EnvConfigError

    with pytest.raises(EnvConfigError, match="num_agents must be an integer"):
        RailgunParallelEnv(map="random", num_agents=bad)
    with pytest.raises(EnvConfigError, match="max_episode_steps must be an integer >= 1"):
        RailgunGymEnv(map="random", num_agents=2, max_episode_steps=0)


def test_observation_space_reprs_are_short_and_state_the_bounds():
    """Regression: printing the spaces dumped every element of the cells' and the field of view's bounds."""
    env = gym.make("RailgunMAPF-v0", map="warehouse", num_agents=64)
    text = repr(env.observation_space)
    assert "Box(row 0..32, col 0..45, (64, 2), int64)" in text and len(text) < 200
    cells = env.observation_space["positions"]
    assert cells.low.min() == 0 and cells.high[:, 0].max() == 32 and cells.high[:, 1].max() == 45
    assert cells.contains(np.array([[32, 45]] * 64)) and not cells.contains(np.array([[33, 0]] * 64))
    assert not cells.contains(np.array([[0, 46]] * 64))
    pz = railgun_env.parallel_env(map="random", num_agents=3, obs_radius=2, reuse_obs_buffer=True)
    fov = pz.observation_space("agent_0")
    assert repr(fov) == "Box(obstacles, agents, goal in [0, 1]; cost_to_go in [-1, 1], (4, 5, 5), float32)"
    assert fov.low[3].min() == -1.0 and fov.low[:3].min() == 0.0 and fov.high.min() == 1.0
    obs, _ = pz.reset(seed=0)
    assert all(fov.contains(o) for o in obs.values())


def test_kept_observations_stay_valid_and_dropped_buffers_are_reused():
    inst = make_instance("random", num_agents=6, seed=2)
    env = RailgunParallelEnv(instance=inst, max_episode_steps=30)
    obs, _ = env.reset()
    rng = np.random.default_rng(1)
    acts = [{k: int(v) for k, v in zip(env.possible_agents, rng.integers(0, 5, 6))} for _ in range(8)]
    kept = {0: obs["agent_3"]}  # one array of the first step, kept by the caller
    copies = {0: obs["agent_3"].copy()}
    for t, a in enumerate(acts, 1):
        obs, *_ = env.step(a)
        if t == 4:
            kept[t], copies[t] = obs["agent_3"], obs["agent_3"].copy()
    for t in kept:  # nothing that was kept was overwritten by later steps
        assert np.array_equal(kept[t], copies[t]), t
    # observations nobody holds any more: their buffers are written again, in the usual two-buffer rotation
    bases = set()
    for a in acts[:6]:
        obs, *_ = env.step(a)
        bases.add(id(obs["agent_0"].base))
    assert len(bases) <= 2
    # and the reused buffers hold what a fresh env shows after the same actions
    ref = RailgunParallelEnv(instance=inst, max_episode_steps=30)
    ref_obs, _ = ref.reset()
    env.reset()
    for a in acts:
        ref_obs, *_ = ref.step(a)
        obs, *_ = env.step(a)
        assert all(np.array_equal(obs[k], ref_obs[k]) for k in obs)


@pytest.mark.parametrize("on_target", ["nothing", "restart", "finish"])
def test_pettingzoo_state_is_the_centralized_map(on_target):
    from pettingzoo.test.state_test import test_parallel_env, test_state, test_state_space
    from pettingzoo.utils.conversions import parallel_to_aec

    # hand-made: agents at (0, 0) and (0, 2), goals (2, 0) and (0, 11); H + W = 15
    env = RailgunParallelEnv(grid=HAND_MAP, starts=[[0, 0], [0, 2]], goals=[[2, 0], [0, 11]], on_target=on_target)
    env.reset()
    state = env.state()
    assert env.state_space.shape == (4, 3, 12) and env.state_space.contains(state)
    assert np.array_equal(state[0], railgun_env.parse_pogema_map(HAND_MAP).obstacles.astype(np.float32))
    assert np.argwhere(state[1]).tolist() == [[0, 0], [0, 2]]
    assert np.argwhere(state[2]).tolist() == [[0, 11], [2, 0]]
    assert state[3, 0, 0] == pytest.approx(2 / 15) and state[3, 0, 2] == pytest.approx(9 / 15)
    # after the same actions it is the Gymnasium env's map observation
    inst = make_instance("random", num_agents=8, seed=5)
    pz = RailgunParallelEnv(instance=inst, on_target=on_target, max_episode_steps=40)
    gy = RailgunGymEnv(instance=inst, on_target=on_target, max_episode_steps=40)
    pz.reset()
    g_obs, _ = gy.reset()
    rng = np.random.default_rng(3)
    for _ in range(10):
        if not pz.agents:
            break
        a = rng.integers(0, 5, 8)
        pz.step({k: int(a[i]) for i, k in enumerate(pz.possible_agents) if k in pz.agents})
        g_obs, *_ = gy.step(np.where(gy.simulator.active, a, 0))
        assert np.array_equal(pz.state(), g_obs["map"])
    # PettingZoo's own state checks
    test_state_space(parallel_to_aec(parallel_env(map="random", num_agents=8, on_target=on_target)))
    test_state(parallel_to_aec(parallel_env(map="random", num_agents=8, on_target=on_target, max_episode_steps=24)), 10)
    test_parallel_env(parallel_env(map="random", num_agents=8, on_target=on_target))


def test_lifelong_instances_from_goal_sequences_alone():
    # corridor "....": agent 0 at (0,0) cycles between (0,1) and (0,0); agent 1 at (0,3) must visit (0,2) then (0,3)
    seqs = [[[0, 1], [0, 0]], [[0, 2], [0, 3]]]
    inst = Instance(railgun_env.parse_pogema_map(CORRIDOR), [[0, 0], [0, 3]], goal_sequences=seqs)
    assert inst.goals.tolist() == [[0, 1], [0, 2]]  # the sequences' first goals
    env = gym.make("RailgunLMAPF-v0", grid=CORRIDOR, starts=[[0, 0], [0, 3]], goal_sequences=seqs, max_episode_steps=4)
    obs, _ = env.reset()
    assert obs["goals"].tolist() == [[0, 1], [0, 2]]
    # step 1: 0 right onto (0,1), 1 left onto (0,2): both arrive and get their second goals
    obs, reward, *_ = env.step(np.array([4, 3]))
    assert reward == 2.0 and obs["goals"].tolist() == [[0, 0], [0, 3]]
    # the ParallelEnv, and the same goals given explicitly, agree
    pz = parallel_env(grid=CORRIDOR, starts=[[0, 0], [0, 3]], goal_sequences=seqs, on_target="restart", max_episode_steps=4)
    pz.reset()
    _, rewards, *_ = pz.step({"agent_0": 4, "agent_1": 3})
    assert rewards == {"agent_0": 1.0, "agent_1": 1.0}
    assert pz.simulator.goals.tolist() == [[0, 0], [0, 3]]
    same = RailgunGymEnv(grid=CORRIDOR, starts=[[0, 0], [0, 3]], goals=[[0, 1], [0, 2]], goal_sequences=seqs,
                         on_target="restart")
    assert same.reset()[0]["goals"].tolist() == [[0, 1], [0, 2]]
    # goals that are not the sequences' first goals: a clear error
    with pytest.raises(ValueError, match=r"goal sequence of agent 0 starts at \[0, 1\], not its goal \[0, 2\]"):
        RailgunGymEnv(grid=CORRIDOR, starts=[[0, 0], [0, 3]], goals=[[0, 2], [0, 1]], goal_sequences=seqs,
                      on_target="restart")
    with pytest.raises(ValueError, match="need explicit starts"):
        RailgunGymEnv(grid=CORRIDOR, goal_sequences=seqs, on_target="restart")
    with pytest.raises(ValueError, match="goal sequence of agent 1 is empty"):
        Instance(railgun_env.parse_pogema_map(CORRIDOR), [[0, 0], [0, 3]], goal_sequences=[[[0, 1]], []])
    with pytest.raises(ValueError, match="needs goals"):
        Instance(railgun_env.parse_pogema_map(CORRIDOR), [[0, 0]])
    # MAPF rules still refuse agents that share a goal
    shared = [[[0, 1], [0, 0]], [[0, 1], [0, 3]]]
    with pytest.raises(ValueError, match="duplicate goal"):
        RailgunGymEnv(grid=CORRIDOR, starts=[[0, 0], [0, 3]], goal_sequences=shared, on_target="nothing")
    RailgunGymEnv(grid=CORRIDOR, starts=[[0, 0], [0, 3]], goal_sequences=shared, on_target="restart")  # lifelong: fine
