"""The lifelong teacher ``lacam-lifelong``: collision-free under the strict simulator, throughput on
hand-worked corridors, distinct stand-in goals for shared ones, its settings, resumable eval lines."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from railgun_env import Instance, Simulator, parse_pogema_map
from railgun_env.distance import DistanceStore
from railgun_policy.policy import resolve_precision
from railgun_policy.evaluation import results, runner
from railgun_policy.evaluation.algorithms import AlgoConfig
from railgun_policy.planners.lifelong import LifelongLaCAM, distinct_goals
from railgun_policy.settings import LifelongLaCAMConfig, SamplingConfig, SettingsError, WindowLNSConfig


# hand-worked cases need every re-plan to find its plan: a time limit the first plan's compilation cannot reach
NO_TIME_LIMIT = 600.0


def _run(instance: Instance, config: LifelongLaCAMConfig, steps: int, seed: int = 0, collision_system: str = "strict"):
    sim = Simulator(instance, collision_system=collision_system, on_target="restart", max_episode_steps=steps)
    policy = LifelongLaCAM(**dataclasses.asdict(config), seed=seed)
    while not sim.done:
        sim.step(policy.act(sim))  # strict: any vertex / swap / obstacle conflict raises
    return sim, policy


@pytest.mark.parametrize("k", [1, 3, 8])
def test_one_agent_shuttling_on_a_corridor(k):
    """1x5 corridor, goals alternating between its ends: 4 steps per goal whatever the re-planning period,
    so goals are reached after steps 4, 8, ..., 20: 5 goals in 20 steps."""
    grid = parse_pogema_map(".....")
    seq = [[0, 4] if j % 2 == 0 else [0, 0] for j in range(8)]
    inst = Instance(grid, [[0, 0]], [[0, 4]], goal_sequences=[seq])
    sim, policy = _run(inst, LifelongLaCAMConfig(replan_every=k, replan_time_limit=NO_TIME_LIMIT), steps=20)
    assert sim.arrivals == 5 and sim.metrics()["avg_throughput"] == 0.25
    assert policy.stats["pibt_steps"] == 0 and policy.stats["planned"] == policy.stats["replans"]


def test_two_agents_passing_in_a_corridor_with_a_bay():
    """Corridor with one side bay: agents at both ends swap ends. One must wait in the bay: each needs
    4 moves plus at least 2 for the detour of one of them; in 16 steps each agent makes at least 2 trips."""
    grid = parse_pogema_map(".....\n##.##")
    seqs = [[[0, 4] if j % 2 == 0 else [0, 0] for j in range(16)], [[0, 0] if j % 2 == 0 else [0, 4] for j in range(16)]]
    inst = Instance(grid, [[0, 0], [0, 4]], [[0, 4], [0, 0]], goal_sequences=seqs)
    sim, policy = _run(inst, LifelongLaCAMConfig(replan_every=2, replan_time_limit=NO_TIME_LIMIT), steps=16)
    assert sim.arrivals >= 4 and policy.stats["pibt_steps"] == 0


def test_collision_free_with_shared_goals_under_strict_rules():
    """A dense random map with generated goal streams, several agents sharing each first goal: no conflict
    in 48 steps under the strict simulator, and the agents keep reaching goals."""
    rng = np.random.default_rng(3)
    rows = ["".join("#" if rng.random() < 0.15 else "." for _ in range(10)) for _ in range(10)]
    grid = parse_pogema_map("\n".join(rows))
    labels = grid.components()
    big = np.argwhere(labels == np.bincount(labels[labels >= 0].ravel()).argmax())
    cells = big[rng.permutation(len(big))[:24]]
    goals = np.repeat(big[rng.permutation(len(big))[:6]], 4, axis=0)  # 6 goal cells, 4 agents each
    inst = Instance(grid, cells, goals)
    for k, carry, release in ((1, False, False), (4, False, False), (4, True, False), (4, True, True)):
        config = LifelongLaCAMConfig(replan_every=k, replan_node_limit=5000, carry_priorities=carry,
                                     release_arrivals=release)
        sim, policy = _run(inst, config, steps=48)
        assert sim.arrivals >= 24 and sim.a_collisions == 0 and sim.o_collisions == 0
        assert policy.stats["planned"] >= 1


def test_window_progress_hand_worked():
    """Agent 0 walks 3 cells to its goal (progress 3, frozen at its arrival even as it steps off again), agent 1
    starts on its goal (0) and wanders, agent 2 steps forward and back (0 at the window's end)."""
    from railgun_policy.planners.lifelong import window_progress

    grid = parse_pogema_map("......\n......")
    start = np.array([[0, 0], [0, 5], [1, 0]])
    goals = np.array([[0, 3], [0, 5], [1, 4]])
    paths = np.array([[[0, 1], [0, 4], [1, 1]], [[0, 2], [0, 5], [1, 1]], [[0, 3], [0, 4], [1, 0]], [[0, 4], [0, 4], [1, 0]]])
    assert window_progress(paths, start, goals, DistanceStore(grid.obstacles)) == 3
    assert window_progress(paths[:1], start, goals, DistanceStore(grid.obstacles)) == 1 + 0 + 1


def test_window_check_runs_pibt_windows_where_the_plan_search_finds_nothing():
    """With a one-node budget LaCAM finds no plan on a crowded map: without the window check every such step
    is a PIBT fallback step; with it each re-plan executes a PIBT window instead (no fallback step), and the
    joint moves stay conflict-free under the strict rules."""
    rng = np.random.default_rng(5)
    rows = ["".join("#" if rng.random() < 0.1 else "." for _ in range(8)) for _ in range(8)]
    grid = parse_pogema_map("\n".join(rows))
    labels = grid.components()
    big = np.argwhere(labels == np.bincount(labels[labels >= 0].ravel()).argmax())
    perm = rng.permutation(len(big))
    inst = Instance(grid, big[perm[:16]], big[perm[16:32]])
    plain = LifelongLaCAMConfig(replan_every=4, replan_node_limit=1, replan_refine_turns=0)
    _, without = _run(inst, plain, steps=24)
    sim, with_check = _run(inst, dataclasses.replace(plain, window_check=True), steps=24)
    assert without.stats["pibt_steps"] > 0 and with_check.stats["pibt_steps"] == 0
    assert with_check.stats["pibt_windows"] >= with_check.stats["replans"] - with_check.stats["planned"] > 0
    assert sim.arrivals > 0


def test_deterministic_for_a_seed_under_a_node_budget():
    rng = np.random.default_rng(5)
    grid = parse_pogema_map("\n".join("." * 8 for _ in range(8)))
    cells = np.argwhere(~grid.obstacles)[rng.permutation(64)[:20]]
    inst = Instance(grid, cells, cells[::-1].copy())
    config = LifelongLaCAMConfig(replan_every=3, replan_node_limit=2000, replan_time_limit=60.0)

    def positions(seed):
        sim = Simulator(inst, collision_system="strict", on_target="restart", max_episode_steps=30, goal_seed=1)
        policy, out = LifelongLaCAM(**dataclasses.asdict(config), seed=seed), []
        while not sim.done:
            sim.step(policy.act(sim))
            out.append(sim.positions)
        return np.stack(out)

    assert np.array_equal(positions(0), positions(0))


@pytest.mark.parametrize("release, arrivals", [(False, 4), (True, 10)])
def test_released_arrivals_move_on_inside_the_window(release, arrivals):
    """1x9 corridor, k = 8: agent 0 shuttles between cells 0 and 1, agent 1 between 8 and 4 (4 steps a trip),
    apart. Each plan lasts 4 steps (agent 1's trip). Following the plan, agent 0 waits on its goal until the
    next re-plan: 2 goals each in 8 steps. Released, agent 0 reaches a goal every step: 8 + 2."""
    grid = parse_pogema_map(".........")
    seqs = [[[0, 1] if j % 2 == 0 else [0, 0] for j in range(12)],
            [[0, 4] if j % 2 == 0 else [0, 8] for j in range(12)]]
    inst = Instance(grid, [[0, 0], [0, 8]], [[0, 1], [0, 4]], goal_sequences=seqs)
    sim, policy = _run(inst, LifelongLaCAMConfig(replan_every=8, release_arrivals=release,
                                                     replan_time_limit=NO_TIME_LIMIT), steps=8)
    assert sim.arrivals == arrivals and policy.stats["pibt_steps"] == 0
    # released during steps 1-3 and 5-7 (re-plans at 0 and 4)
    assert policy.stats["released_steps"] == (6 if release else 0) and policy.stats["replans"] == 2


def test_steps_since_goal_counted_as_pibt_priorities():
    """1x5 corridor, goals alternating between its ends (4 steps per goal): the count seen by each re-plan is
    the steps since the last goal, 0 on the step a goal is reached, so with k = 1 the re-plans see 0, 1, 2, 3,
    0, 1, ..."""
    grid = parse_pogema_map(".....")
    seq = [[0, 4] if j % 2 == 0 else [0, 0] for j in range(8)]
    inst = Instance(grid, [[0, 0]], [[0, 4]], goal_sequences=[seq])
    sim = Simulator(inst, collision_system="strict", on_target="restart", max_episode_steps=12)
    policy, seen = LifelongLaCAM(replan_every=1, carry_priorities=True, replan_time_limit=NO_TIME_LIMIT), []
    while not sim.done:
        sim.step(policy.act(sim))
        seen.append(int(policy._since_goal[0]))
    assert seen == [0, 1, 2, 3] * 3 and sim.arrivals == 3


def test_distinct_goals_hand_worked():
    """1x5 corridor, agents at both ends sharing goal 2 and a third agent heading for 1: agent 0 keeps 2 (tie on
    distance: lowest index), agent 1 takes the nearest cell no goal claims (1 is claimed: 3)."""
    grid = parse_pogema_map(".....")
    d = DistanceStore(grid.obstacles)
    out = distinct_goals(np.array([0, 4, 2]), np.array([2, 2, 1]), d, 5)
    assert out.tolist() == [2, 3, 1]
    # the agent nearer to the shared goal keeps it
    assert distinct_goals(np.array([0, 3]), np.array([4, 4]), d, 5).tolist() == [3, 4]


def test_settings_are_validated():
    with pytest.raises(SettingsError, match="replan_every must be >= 1"):
        LifelongLaCAMConfig(replan_every=0)
    with pytest.raises(SettingsError, match="replan_node_limit"):
        LifelongLaCAMConfig(replan_node_limit=0)
    with pytest.raises(SettingsError, match="replan_time_limit"):
        LifelongLaCAMConfig(replan_time_limit=0.0)
    with pytest.raises(SettingsError, match="whole number"):
        LifelongLaCAMConfig(replan_every=1.5)
    with pytest.raises(ValueError, match="replan_every"):
        LifelongLaCAM(replan_every=0)
    # the planner's defaults are the settings' defaults
    assert vars(LifelongLaCAM()).items() >= dataclasses.asdict(LifelongLaCAMConfig()).items()


@pytest.mark.parametrize("algo", ["pibt-lns", "railgun-lns"])
def test_window_lns_eval_throughput_as_worked_by_hand(tmp_path, algo):
    """``railgun eval --mode lmapf --algos pibt-lns`` (and ``railgun-lns`` with the shipped lifelong model) on the
    corridor below (goals at its ends: one every 3 steps, 8 steps -> 2 goals), its settings in each line."""
    root = tmp_path / "suite"
    (root / "lmapf").mkdir(parents=True)
    (root / "maps.json").write_text(json.dumps({"line": ["...."]}))
    seq = [[0, 3] if j % 2 == 0 else [0, 0] for j in range(8)]
    line = {"set": "01-random", "map_name": "line", "num_agents": 1, "seed": 0, "max_episode_steps": 8,
            "starts": [[0, 0]], "goals": [[0, 3]], "goal_sequences": [seq]}
    (root / "lmapf" / "01-random.jsonl").write_text(json.dumps(line) + "\n")
    config = AlgoConfig(window_lns=WindowLNSConfig(lns_window=4, lns_rounds=2))
    runner.evaluate([root], [algo], "lmapf", tmp_path / "out", config, progress=False)
    (r,) = results.read_results(tmp_path / "out" / results.RESULTS_FILE)
    assert r["algorithm"] == algo and r["avg_throughput"] == 2 / 8 and r["a_collisions"] == 0
    assert r["lns_window"] == 4 and r["lns_rounds"] == 2 and r["lns_replan_every"] == 1
    if algo == "railgun-lns":  # the guide's model and counters
        assert r["checkpoint"] == "shipped-lifelong" and r["precision"] == resolve_precision("auto") and r["guide_calls"] > 0


def test_eval_lines_resumable_and_settings_stored(tmp_path):
    """``railgun eval --mode lmapf --algos lacam-lifelong`` on a tiny lifelong file: throughput as worked by hand
    (corridor of 4 cells, goals at its ends: one every 3 steps, 8 steps -> 2 goals), the settings in each
    line, a second run adds nothing, other settings are refused."""
    root = tmp_path / "suite"
    (root / "lmapf").mkdir(parents=True)
    (root / "maps.json").write_text(json.dumps({"line": ["...."]}))
    seq = [[0, 3] if j % 2 == 0 else [0, 0] for j in range(8)]
    lines = [{"set": "01-random", "map_name": "line", "num_agents": 1, "seed": s, "max_episode_steps": 8,
              "starts": [[0, 0]], "goals": [[0, 3]], "goal_sequences": [seq]} for s in (0, 1)]
    (root / "lmapf" / "01-random.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    config = AlgoConfig(lifelong=LifelongLaCAMConfig(replan_every=2))
    out = tmp_path / "out"
    info = runner.evaluate([root], ["lacam-lifelong"], "lmapf", out, config, progress=False)
    recs = results.read_results(out / results.RESULTS_FILE)
    assert info["written"] == 2 and len(recs) == 2
    for r in recs:
        assert r["algorithm"] == "lacam-lifelong" and r["mode"] == "lmapf"
        assert r["avg_throughput"] == 2 / 8 and r["a_collisions"] == 0
        assert r["replan_every"] == 2 and r["replan_node_limit"] == config.lifelong.replan_node_limit
    again = runner.evaluate([root], ["lacam-lifelong"], "lmapf", out, config, progress=False)
    assert again["written"] == 0 and len(results.read_results(out / results.RESULTS_FILE)) == 2
    with pytest.raises(runner.SettingsMismatchError, match="replan_every"):
        runner.evaluate([root], ["lacam-lifelong"], "lmapf", out, AlgoConfig(), progress=False)


def test_sampling_defaults_resolve_by_shield_and_rules():
    assert SamplingConfig().resolved(True, lifelong=True).action_mode == "argmax"
    assert SamplingConfig().resolved(True).action_mode == "sample"  # one-shot MAPF
    assert SamplingConfig().resolved(False, lifelong=True).action_mode == "sample"  # unshielded
    assert SamplingConfig("sample").resolved(True, lifelong=True).action_mode == "sample"  # asked for
    assert SamplingConfig().resolved(True, lifelong=True).temperature == 0.3


def _open_lifelong_suite(root, n=6, side=6, steps=24):
    rng = np.random.default_rng(5)
    (root / "lmapf").mkdir(parents=True)
    (root / "maps.json").write_text(json.dumps({"open": ["." * side] * side}))
    free = [[r, c] for r in range(side) for c in range(side)]
    starts = [free[i] for i in rng.choice(len(free), n, replace=False)]
    seqs = [[free[i] for i in rng.integers(len(free), size=steps)] for _ in range(n)]
    line = {"set": "01-random", "map_name": "open", "num_agents": n, "seed": 0, "max_episode_steps": steps,
            "starts": starts, "goals": [s[0] for s in seqs], "goal_sequences": seqs}
    (root / "lmapf" / "01-random.jsonl").write_text(json.dumps(line) + "\n")


def test_lifelong_shield_defaults_to_argmax_preferences(tmp_path):
    """``railgun eval --mode lmapf``: the shielded policy's default is argmax (stored in the line; the episode
    is the one an explicit ``--action-mode argmax`` run plays), the unshielded one still samples, and an explicit
    ``sample`` is kept."""
    _open_lifelong_suite(tmp_path / "suite")

    def run(out, **sampling):
        config = AlgoConfig(sampling=SamplingConfig(**sampling), precision="fp32")
        runner.evaluate([tmp_path / "suite"], ["railgun-shield", "railgun"], "lmapf", tmp_path / out, config,
                        progress=False)
        return {r["algorithm"]: r for r in results.read_results(tmp_path / out / results.RESULTS_FILE)}

    default, argmax, sample = run("default"), run("argmax", action_mode="argmax"), run("sample", action_mode="sample")
    assert default["railgun-shield"]["action_mode"] == "argmax" and default["railgun"]["action_mode"] == "sample"
    assert sample["railgun-shield"]["action_mode"] == "sample"
    assert default["railgun-shield"]["avg_throughput"] == argmax["railgun-shield"]["avg_throughput"]
    assert default["railgun"]["avg_throughput"] == sample["railgun"]["avg_throughput"]
    assert default["railgun-shield"]["checkpoint"] == "shipped-lifelong"
    # the stored default is a setting like any other: the same folder refuses lifelong runs that sample
    with pytest.raises(runner.SettingsMismatchError, match="action_mode"):
        run("default", action_mode="sample")
