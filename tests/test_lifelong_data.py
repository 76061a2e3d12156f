"""Lifelong expert labels (`railgun_policy.data.lifelong`): goal pools, instances, the teacher's episodes and
their storage, checked against hand-worked cells, the simulator's own rules and POGEMA's warehouse zones."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from railgun_env import Simulator, load_map
from railgun_env.generators import maze_grid, warehouse_grid, warehouse_zones
from railgun_env.grid import MOVES
from railgun_policy.data import Shard, ShardError, generate_dataset, get_preset
from railgun_policy.data.dataset import ExpertDataset
from railgun_policy.data.generate import episodes_file, shard_name
from railgun_policy.data.lifelong import goal_pool, lifelong_instance, teacher_episode
from railgun_policy.data.shards import Trajectory


def test_goal_pool_of_a_hand_drawn_warehouse_is_the_cells_beside_the_shelves():
    grid = load_map([".....", ".###.", ".....", ".....", ".##..", "....."])
    expected = {(0, 1), (0, 2), (0, 3), (2, 1), (2, 2), (2, 3), (3, 1), (3, 2), (5, 1), (5, 2)}
    assert {tuple(c) for c in goal_pool(grid, "warehouse").tolist()} == expected
    assert goal_pool(grid, "maze") is None


def test_goal_pool_equals_pogemas_warehouse_goal_zone():
    grid = warehouse_grid()
    _, zone = warehouse_zones()
    assert {tuple(c) for c in goal_pool(grid, "warehouse").tolist()} == {tuple(c) for c in np.argwhere(zone).tolist()}


def test_lifelong_instance_goals_come_from_the_pool_and_never_sit_on_the_start():
    grid = warehouse_grid(shelf_rows=3, shelves_per_row=2, shelf_length=4, aisle_rows=2, side_width=2)
    pool = {tuple(c) for c in goal_pool(grid, "warehouse").tolist()}
    inst = lifelong_instance(grid, "warehouse", 30, seed=5, steps=40)
    assert len({tuple(s) for s in inst.starts.tolist()}) == 30
    assert all(len(seq) == 41 for seq in inst.goal_sequences)
    for i, seq in enumerate(inst.goal_sequences):
        assert {tuple(c) for c in seq.tolist()} <= pool
        assert tuple(seq[0]) != tuple(inst.starts[i])
        assert (np.abs(np.diff(seq, axis=0)).sum(axis=1) > 0).all()  # a next goal differs from the last one
    maze = maze_grid(15, 15, seed=1)
    inst = lifelong_instance(maze, "maze", 12, seed=2, steps=20)
    labels = maze.components()
    comp = labels[inst.starts[0, 0], inst.starts[0, 1]]
    assert all((labels[seq[:, 0], seq[:, 1]] == comp).all() for seq in inst.goal_sequences)


LNS_TEACHER = {"teacher_algo": "pibt-lns", "expert_options": {"lns_window": 6, "lns_rounds": 8, "lns_subset": 4}}
"""A small pibt-lns teacher for the tiny-lifelong preset."""


@pytest.mark.parametrize("teacher", [{}, LNS_TEACHER], ids=["lacam-lifelong", "pibt-lns"])
def test_teacher_episode_labels_replay_to_the_episode_under_strict_rules(teacher):
    preset = get_preset("tiny-lifelong", episode_steps=24, label_stride=1, **teacher)
    grid = warehouse_grid(shelf_rows=3, shelves_per_row=2, shelf_length=4, aisle_rows=2, side_width=2)
    inst = lifelong_instance(grid, "warehouse", 12, seed=3, steps=24)
    trajs, stats = teacher_episode(inst, preset, seed=3)
    assert len(trajs) == 24 == stats["steps"] == stats["labelled"]
    # the stored states and actions are one episode: replaying the actions under the strict rule (any
    # conflict raises) gives every next stored state and the same goals and arrivals
    sim = Simulator(inst, collision_system="strict", on_target="restart", max_episode_steps=24)
    for t, traj in enumerate(trajs):
        assert traj.partial and traj.horizon == 1
        np.testing.assert_array_equal(traj.starts, sim.positions)
        np.testing.assert_array_equal(traj.goals, sim.goals)
        before = sim.arrivals
        sim.step(traj.actions[0].astype(np.int64))
        assert traj.soc == sim.arrivals - before
        np.testing.assert_array_equal(traj.positions()[1], sim.positions)
    assert sim.metrics()["avg_throughput"] == pytest.approx(stats["throughput"])
    assert stats["throughput"] > 0


def test_label_stride_keeps_every_kth_state():
    preset = get_preset("tiny-lifelong", episode_steps=12, label_stride=3)
    grid = maze_grid(11, 11, seed=4)
    trajs, stats = teacher_episode(lifelong_instance(grid, "maze", 6, seed=1, steps=12), preset, seed=1)
    full, _ = teacher_episode(lifelong_instance(grid, "maze", 6, seed=1, steps=12),
                              get_preset("tiny-lifelong", episode_steps=12), seed=1)
    assert len(trajs) == 4 == stats["labelled"]
    for k, traj in enumerate(trajs):
        np.testing.assert_array_equal(traj.starts, full[3 * k].starts)
        np.testing.assert_array_equal(traj.actions, full[3 * k].actions)


@pytest.mark.parametrize("teacher", [{}, LNS_TEACHER], ids=["lacam-lifelong", "pibt-lns"])
def test_lifelong_dataset_end_to_end_and_resumable(tmp_path, teacher):
    preset = get_preset("tiny-lifelong", **teacher)
    out = tmp_path / "ll"
    manifest = generate_dataset(preset, out, workers=1, progress=False)
    assert manifest["expert"]["algo"] == preset.teacher_algo
    assert manifest["expert"]["options"] == dataclasses.asdict(preset.teacher())
    assert f"labelled by {preset.teacher_algo} (" in manifest["description"]
    steps = preset.episode_steps // preset.label_stride
    assert manifest["totals"]["samples"] == preset.num_maps * preset.instances_per_map * steps
    episodes = [ep for m in range(preset.num_maps)
                for ep in json.loads(episodes_file(out, m).read_text())["episodes"]]
    by_kind: dict = {}
    for ep in episodes:
        by_kind.setdefault(ep["kind"], []).append(ep["throughput"])
    assert manifest["teacher_throughput"] == {k: {"episodes": len(v), "mean": pytest.approx(np.mean(v))}
                                              for k, v in by_kind.items()}
    ds = ExpertDataset(out, split="all")
    assert len(ds) == manifest["totals"]["samples"]
    feats, target, mask = ds[0]
    first = Shard.load(out / shard_name(0)).trajectories[0]
    assert int(mask.sum()) == first.num_agents
    assert target[first.starts[:, 0], first.starts[:, 1]].tolist() == first.actions[0].tolist()
    # a removed shard is made again, identical (the teacher's budget ends by nodes: deterministic)
    path = out / shard_name(1)
    before = Shard.load(path)
    path.unlink()
    generate_dataset(preset, out, workers=1, progress=False)
    after = Shard.load(path)
    assert [t.seed for t in after.trajectories] == [t.seed for t in before.trajectories]
    for a, b in zip(after.trajectories, before.trajectories):
        np.testing.assert_array_equal(a.starts, b.starts)
        np.testing.assert_array_equal(a.actions, b.actions)


def test_partial_trajectories_need_not_end_on_their_goals_but_solved_ones_must(tmp_path):
    grid = load_map(["....", "...."])
    starts, goals = np.array([[0, 0]]), np.array([[1, 3]])
    right = np.array([[4]], dtype=np.uint8)  # one step right: (0, 1), not the goal
    Shard(grid, [Trajectory(starts, goals, right, True, 0, 4, 0.0, 1, partial=True)]).save(tmp_path / "a.npz")
    loaded = Shard.load(tmp_path / "a.npz").trajectories[0]
    assert loaded.partial and loaded.solved
    assert (loaded.positions()[1] == np.array([0, 0]) + MOVES[4]).all()
    Shard(grid, [Trajectory(starts, goals, right, True, 0, 4, 0.0, 1)]).save(tmp_path / "b.npz")
    with pytest.raises(ShardError, match="not its goal"):
        Shard.load(tmp_path / "b.npz")


@pytest.mark.parametrize("algo, options, problem", [
    ("lacam-lifelong", {"replan_evry": 4}, "replan_evry"), ("lacam-lifelong", {"replan_every": 0}, "replan_every"),
    ("pibt-lns", {"replan_every": 4}, "WindowLNSConfig"), ("pibt-lns", {"lns_window": 0}, "lns_window"),
    ("pibt-lns", {"lns_window": 2, "lns_replan_every": 3}, "must not exceed"), ("pibt-lnss", {}, "teacher_algo")])
def test_lifelong_preset_refuses_unknown_or_bad_teacher_options(algo, options, problem):
    with pytest.raises(ValueError, match=problem):
        get_preset("tiny-lifelong", teacher_algo=algo, expert_options=options)
    with pytest.raises(ValueError, match="mode"):
        get_preset("tiny-lifelong", mode="lifelng")


def test_training_on_lifelong_labels_logs_a_lifelong_throughput_check(tmp_path):
    """`railgun train` on a lifelong dataset also rolls the policy out in lifelong episodes of held-out maps;
    an untrained U-Net under the shield (PIBT's distance order) reaches goals, so the throughput is positive and
    at most one goal per agent per step."""
    from railgun_policy.train import TrainConfig, train

    data = tmp_path / "ll"
    generate_dataset(get_preset("tiny-lifelong"), data, workers=1, progress=False)
    cfg = TrainConfig(data=str(data), out=str(tmp_path / "run"), preset="tiny", epochs=1, batch_size=8, workers=0,
                      rollout_instances=2, rollout_agents=4, val_fraction=0.34, max_steps_per_epoch=2)
    row = train(cfg, progress=False)
    assert 0.0 < row["rollout_throughput"] <= 4.0
    assert "rollout_CSR" in row and "rollout_CSR_unshielded" in row


@pytest.mark.parametrize("algo", ["lacam-lifelong", "pibt-lns"])
def test_first_action_of_a_fresh_plan_in_a_hand_worked_corridor(algo):
    """A 1x6 corridor, agent 0 at column 0 heading for column 5, agent 1 at column 2 heading for column 4: the
    teacher's plan from this state moves both right at once (following is allowed)."""
    from railgun_env import Instance
    from railgun_policy.planners.lifelong import LifelongLaCAM, WindowLNS

    grid = load_map(["......"])
    inst = Instance(grid, [[0, 0], [0, 2]], [[0, 5], [0, 4]], goal_sequences=[[[0, 5], [0, 0]], [[0, 4], [0, 1]]])
    sim = Simulator(inst, on_target="restart", max_episode_steps=8)
    teacher = LifelongLaCAM(replan_node_limit=500, replan_refine_turns=2) if algo == "lacam-lifelong" else \
        WindowLNS(window=4, lns_rounds=4)
    assert teacher.first_action(sim, np.array([3, 0])).tolist() == [4, 4]
    with pytest.raises(ValueError, match="shape"):
        teacher.first_action(sim, np.array([1, 2, 3]))


def test_lifelong_dagger_round_labels_the_policys_own_states(tmp_path):
    """A lifelong round: the stored states are states of the policy's episodes (replayed here), the labels are
    conflict-free joint moves from them, and the round joins training as extra data."""
    import torch

    from railgun_env.simulator import find_conflict
    from railgun_policy.data.dagger import DaggerConfig, run_dagger
    from railgun_policy.data.generate import map_for, map_kind_of
    from railgun_policy.data.lifelong import lifelong_rollout
    from railgun_policy.features import get_feature_set
    from railgun_policy.policy import RailgunPolicy
    from railgun_policy.unet import UNet, UNetConfig

    data = tmp_path / "ll"
    preset = get_preset("tiny-lifelong")
    generate_dataset(preset, data, workers=1, progress=False)
    torch.manual_seed(0)
    fs = get_feature_set(None)
    model = UNet(UNetConfig.preset("tiny", in_channels=fs.num_channels, obstacle_channel=fs.obstacle_channel))
    RailgunPolicy(model, fs.name, "cpu", meta={"preset": "tiny"}).save(tmp_path / "model")
    out = tmp_path / "round"
    cfg = DaggerConfig(data=str(data), out=str(out), model=str(tmp_path / "model"), episodes_per_map=2,
                       states_per_episode=3, max_steps=12, val_fraction=0.34)
    manifest = run_dagger(cfg, progress=False)
    assert manifest["rollouts"]["shielded"]["throughput"] > 0
    policy = RailgunPolicy.from_pretrained(str(tmp_path / "model"))
    for m in manifest["map_indices"]:
        shard = Shard.load(out / shard_name(m))
        stats = json.loads((out / (shard_name(m)[:-4] + ".json")).read_text())
        grid = map_for(preset, m, 0)
        assert len(shard.trajectories) == sum(len(ep["states"]) for ep in stats["episodes"]) > 0
        labels = iter(shard.trajectories)
        for k, ep in enumerate(stats["episodes"]):
            inst = lifelong_instance(grid, map_kind_of(preset, m, 0), ep["num_agents"],
                                     _episode_seed(cfg, m, k), 12)
            pos, goals, _ = lifelong_rollout(policy, inst, ep["shield"], _episode_seed(cfg, m, k), 12)
            for t in ep["states"]:
                traj = next(labels)
                assert traj.partial
                np.testing.assert_array_equal(traj.starts, pos[t])
                np.testing.assert_array_equal(traj.goals, goals[t])
                assert find_conflict(grid.obstacles, traj.starts, traj.actions[0]) is None
    union = ExpertDataset(data, "train", val_fraction=0.34, extra_roots=[out])
    assert len(union) == len(ExpertDataset(data, "train", val_fraction=0.34)) + manifest["totals"]["samples"]


def _episode_seed(cfg, map_index: int, k: int) -> int:
    return int(np.random.SeedSequence([cfg.seed, cfg.round, map_index, k]).generate_state(1)[0])


def test_held_out_instances_of_a_lifelong_preset_are_lifelong_and_unseen(tmp_path):
    from railgun_env.instance import load_pogema_instances
    from railgun_policy.data.generate import scenario_seeds, write_held_out

    preset = get_preset("tiny-lifelong")
    path = write_held_out(preset, tmp_path, seed=0, per_cell=2, steps=16)
    insts = load_pogema_instances(path)
    assert len(insts) == preset.num_maps * 2
    train_seeds = {s for m in range(preset.num_maps) for _, s in scenario_seeds(preset, m, 0)}
    for inst in insts:
        assert inst.lifelong and inst.set_name == "held-out" and inst.max_episode_steps == 16
        assert inst.seed not in train_seeds
        assert all(len(seq) == 17 for seq in inst.goal_sequences)


def test_a_rival_policy_gives_the_labels_where_its_episode_reaches_more_goals(tmp_path):
    """Best of two per scenario: the stored states replay (strict rules) to an episode whose goals reached are
    the larger of the teacher's and the shielded rival's counts, and the source is recorded."""
    preset = get_preset("tiny-lifelong", episode_steps=24, agent_densities=((0.1, 1), (0.2, 1)))
    out = tmp_path / "ll"
    manifest = generate_dataset(preset, out, workers=1, progress=False, rival="shipped")
    assert manifest["rival"]["path"] == "shipped" and len(manifest["rival"]["sha256"]) == 64
    sources = set()
    for m in range(preset.num_maps):
        shard = Shard.load(out / shard_name(m)).trajectories
        episodes = json.loads(episodes_file(out, m).read_text())["episodes"]
        for k, ep in enumerate(episodes):
            states = shard[k * 24:(k + 1) * 24]
            best = max(ep["throughput"], ep["rival_throughput"])
            assert ep["labels"] == ("rival" if ep["rival_throughput"] > ep["throughput"] else "teacher")
            sources.add(ep["labels"])
            inst = lifelong_instance(Shard.load(out / shard_name(m)).grid, ep["kind"], ep["num_agents"], ep["seed"], 24)
            sim = Simulator(inst, collision_system="strict", on_target="restart", max_episode_steps=24)
            for traj in states:
                np.testing.assert_array_equal(traj.starts, sim.positions)
                sim.step(traj.actions[0].astype(np.int64))
            assert sim.metrics()["avg_throughput"] == pytest.approx(best)
    assert manifest["teacher_throughput"]
    with pytest.raises(Exception, match="other settings"):
        generate_dataset(preset, out, workers=1, progress=False)  # the same folder without the rival is refused
    from railgun_policy.data import DatasetError
    with pytest.raises(DatasetError, match="one rival episode"):  # K rollouts per instance are MAPF's
        generate_dataset(preset, tmp_path / "k", workers=1, progress=False, rival="shipped", rival_rollouts=2)


def test_cli_generates_lifelong_labels_and_names_what_it_made(tmp_path, capsys):
    from railgun_policy.cli import main

    out = tmp_path / "ll"
    assert main(["data", "generate", "--preset", "tiny-lifelong", "--rival", "shipped", "--out", str(out),
                 "--workers", "1", "--held-out", "1", "--held-out-steps", "8"]) == 0
    printed = capsys.readouterr().out
    assert "labelled states" in printed and "teacher throughput" in printed and "rival" in printed
    assert (out / "held-out.jsonl").exists()
    with pytest.raises(SystemExit, match="needs --rival"):
        main(["data", "generate", "--preset", "tiny", "--rival-rollouts", "2", "--out", str(tmp_path / "m"),
              "--workers", "1"])


def test_lifelong_runs_default_to_the_shipped_lifelong_model(tmp_path):
    """Without a checkpoint, lifelong runs of the learned algorithms use the second shipped model and say so in
    every record; MAPF runs keep the default weights; the two models are different weights."""
    import torch

    from railgun_env import Instance
    from railgun_policy.evaluation import results, runner
    from railgun_policy.policy import RailgunPolicy

    default, lifelong = RailgunPolicy.from_pretrained(), RailgunPolicy.from_pretrained("shipped-lifelong")
    pairs = zip(default.model.state_dict().values(), lifelong.model.state_dict().values())
    assert any(not torch.equal(a, b) for a, b in pairs)
    grid = load_map(["......", "......"])
    inst = Instance(grid, [[0, 0], [1, 5]], [[1, 5], [0, 0]], name="swap", seed=0, max_episode_steps=8,
                    goal_sequences=[[[1, 5], [0, 0]] * 5, [[0, 0], [1, 5]] * 5])
    for mode, name in (("lmapf", "shipped-lifelong"), ("mapf", "shipped")):
        out = tmp_path / f"{mode}.jsonl"
        runner.run([inst], ["railgun-shield"], mode, out, progress=False, workers=1, warm=False)
        assert [r["checkpoint"] for r in results.read_results(out)] == [name]
