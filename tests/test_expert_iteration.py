"""Expert iteration for MAPF labels (`railgun_policy.data.expert_iteration`): the policy's rollouts compete with
the teacher's solution, and the cheaper one gives the labels."""

from __future__ import annotations

import json

import numpy as np
import pytest

from railgun_env import Instance, Simulator
from railgun_env.generators import maze_grid, sample_starts_goals
from railgun_env.grid import Grid
from railgun_policy.data import DatasetError, Shard, generate_dataset, get_preset
from railgun_policy.data.expert_iteration import compete, cost_lower_bound, policy_rollouts
from railgun_policy.data.generate import episodes_file, shard_name, solve_instance
from railgun_policy.data.shards import Trajectory
from railgun_policy.planners import pogema_costs, validate_solution
from railgun_policy.policy import RailgunPolicy


@pytest.fixture(scope="module")
def policy() -> RailgunPolicy:
    return RailgunPolicy.from_pretrained()


def test_cost_lower_bound_by_hand():
    """After 3 steps: an agent on its goal since position 2 (last off at 1) costs >= 2, one that never left its
    goal >= 1, one 4 cells from its goal >= 3 + 4 = 7."""
    on = np.array([True, True, False])
    last_off = np.array([1, -1, 3])
    to_go = np.array([0, 0, 4])
    assert cost_lower_bound(3, on, last_off, to_go) == 2 + 1 + 7


def test_the_bound_never_exceeds_the_final_cost_and_meets_it_at_the_end(policy):
    grid = maze_grid(12, 12, wall_density=0.3, seed=4)
    starts, goals = sample_starts_goals(grid, 8, np.random.default_rng(2))
    inst = Instance(grid, starts, goals, seed=2)
    (paths,) = policy_rollouts(policy, inst, 1, seed=5, max_steps=128)
    assert paths is not None and (paths[-1] == goals).all(axis=1).all()
    validate_solution(inst, paths)
    final = int(pogema_costs(paths, goals).sum())
    last_off = np.full(8, -1)
    for t, pos in enumerate(paths):
        on = (pos == goals).all(axis=1)
        last_off[~on] = t
        bound = cost_lower_bound(t, on, last_off, inst.distances.distances(goals, pos))
        assert bound <= final
    assert bound == final


def _padded(traj: Trajectory, waits: int) -> Trajectory:
    """The teacher's plan after ``waits`` steps of every agent waiting: each agent arrives ``waits`` later."""
    actions = np.concatenate([np.zeros((waits, traj.num_agents), np.uint8), traj.actions])
    return Trajectory(traj.starts, traj.goals, actions, True, traj.soc + waits * traj.num_agents, traj.lower_bound,
                      traj.solve_time, traj.seed)


def test_a_cheaper_rollout_replaces_a_worse_plan(policy):
    grid = Grid(np.zeros((8, 8), dtype=bool))
    starts, goals = np.array([[0, 0], [7, 7], [0, 7]]), np.array([[7, 0], [0, 7], [7, 7]])
    inst = Instance(grid, starts, goals, seed=1)
    preset = get_preset("tiny")
    teacher = _padded(solve_instance(inst, preset, 1), waits=6)
    labels, stats = compete(inst, teacher, policy, rollouts=2, max_steps=64)
    assert stats["labels"] == "rival" and stats["teacher_soc"] == teacher.soc
    paths = labels.positions()
    validate_solution(inst, paths)
    assert (paths[-1] == goals).all()
    assert labels.soc == stats["rival_soc"] == int(pogema_costs(paths, goals).sum()) < teacher.soc
    assert labels.soc >= inst.lower_bound_soc() and labels.lower_bound == teacher.lower_bound
    sim = Simulator(inst, collision_system="strict", on_target="nothing", max_episode_steps=64)
    for a in labels.actions:
        sim.step(a.astype(np.int64))
    assert sim.metrics()["CSR"] == 1.0


def test_an_optimal_teacher_keeps_its_labels(policy):
    """One agent on a free 1x9 corridor: the teacher's 8 steps are the lower bound, no rollout is strictly
    cheaper, so the teacher's trajectory is kept as it is."""
    grid = Grid(np.zeros((1, 9), dtype=bool))
    inst = Instance(grid, np.array([[0, 0]]), np.array([[0, 8]]), seed=3)
    teacher = solve_instance(inst, get_preset("tiny"), 3)
    assert teacher.soc == 8
    labels, stats = compete(inst, teacher, policy, rollouts=3, max_steps=32)
    assert labels is teacher and stats["labels"] == "teacher"
    assert stats["rival_soc"] is None or stats["rival_soc"] >= 8


def test_a_dataset_with_a_rival_stores_the_cheaper_labels_and_sums_them(tmp_path):
    preset = get_preset("tiny", num_maps=2)
    out = tmp_path / "ei"
    manifest = generate_dataset(preset, out, workers=1, progress=False, rival="shipped", rival_rollouts=2)
    assert manifest["rival"]["rollouts"] == 2 and len(manifest["rival"]["sha256"]) == 64
    teacher_total = labels_total = 0
    for m in range(preset.num_maps):
        shard = Shard.load(out / shard_name(m))
        rows = json.loads(episodes_file(out, m).read_text())["episodes"]
        assert len(rows) == len(shard.trajectories)
        for traj, row in zip(shard.trajectories, rows):
            assert (traj.num_agents, traj.seed) == (row["num_agents"], row["seed"])
            inst = Instance(shard.grid, traj.starts, traj.goals, seed=traj.seed)
            paths = traj.positions()
            validate_solution(inst, paths)
            assert traj.soc == int(pogema_costs(paths, traj.goals).sum())
            if row["labels"] == "rival":
                assert row["teacher_soc"] is None or traj.soc == row["rival_soc"] < row["teacher_soc"]
            else:
                assert traj.soc == row["teacher_soc"]
                assert row["rival_soc"] is None or row["rival_soc"] >= row["teacher_soc"]
            if row["teacher_soc"] is not None:
                teacher_total += row["teacher_soc"]
                labels_total += traj.soc
    summary = manifest["rival_labels"]
    assert sum(r["teacher_soc"] for r in summary.values()) == teacher_total
    assert sum(r["labels_soc"] for r in summary.values()) == labels_total <= teacher_total
    with pytest.raises(DatasetError, match="other settings"):
        generate_dataset(preset, out, workers=1, progress=False)  # the same folder without the rival


def test_refusals(tmp_path):
    with pytest.raises(DatasetError, match="rival_rollouts"):
        generate_dataset(get_preset("tiny"), tmp_path / "x", rival="shipped", rival_rollouts=0)
    with pytest.raises(DatasetError, match="needs --rival"):
        generate_dataset(get_preset("tiny"), tmp_path / "x", rival_rollouts=2)


def test_cli_names_the_rival_share(tmp_path, capsys):
    from railgun_policy.cli import main

    out = tmp_path / "ei"
    assert main(["data", "generate", "--preset", "tiny", "--num-maps", "1", "--rival", "shipped",
                 "--rival-rollouts", "2", "--out", str(out), "--workers", "1"]) == 0
    assert "rival labels on" in capsys.readouterr().out
