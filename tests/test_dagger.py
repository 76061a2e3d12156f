"""On-policy data (DAgger): trouble scores by hand, a tiny round end to end (train -> round -> train on the
union), labels that are valid expert moves from the visited states, resume and mismatched folders."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from railgun_env import Instance
from railgun_env.simulator import find_conflict
from railgun_policy.data import DatasetError, Shard, generate_dataset, get_preset
from railgun_policy.data.dagger import DaggerConfig, choose_states, run_dagger, trouble_scores
from railgun_policy.data.dataset import ExpertDataset, split_maps
from railgun_policy.data.generate import map_for, shard_name
from railgun_policy.train import TrainConfig, train


def test_trouble_scores_by_hand():
    # two agents on a line; goals (0, 5) and (0, 0). Agent 0 walks right, waits twice, steps back, steps
    # forward (oscillation); agent 1 stays on its goal all along (never counted).
    cols0 = [1, 2, 2, 2, 1, 2]
    pos = np.array([[[0, c], [0, 0]] for c in cols0])
    goals = np.array([[0, 5], [0, 0]])
    to_go = np.array([5 - c for c in cols0])
    expert = np.array([4, 3, 2, 1, 0, 0])
    s = trouble_scores(pos, goals, to_go, expert)
    # lag (to go minus the expert's to go) by step: 0, 0, 1, 2, 4, 3.
    # t=0: cells 1 -> 2, lag 0 -> 0: 0. t=1: 1, 2, 2 (not stalled: it moved in), lag 0 -> 1: 1.
    # t=2: 2, 2, 2 stalled (+1), lag 1 -> 2 (+1): 2. t=3: 2, 2, 1 (no back-and-forth), lag 2 -> 4: 2.
    # t=4: 2, 1, 2 is a step back (+1), lag 4 -> 3 (no growth): 1.
    assert s.tolist() == [0.0, 1.0, 2.0, 2.0, 1.0]


def test_choose_states_prefers_trouble():
    rng = np.random.default_rng(0)
    score = np.zeros(50)
    score[7] = 1000.0
    hits = sum(7 in choose_states(score, 2, rng) for _ in range(50))
    assert hits >= 45
    picked = choose_states(score, 80, rng)
    assert picked.tolist() == list(range(50))  # at most all, distinct, sorted


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("dagger")
    data = root / "data"
    generate_dataset(get_preset("tiny"), data, seed=0, progress=False)
    cfg = TrainConfig(data=str(data), out=str(root / "run0"), preset="tiny", epochs=1, batch_size=16, workers=0,
                      rollout_instances=0, max_steps_per_epoch=3, warmup_steps=1)
    train(cfg, progress=False)
    return data, root / "run0" / "last"


def test_round_end_to_end_and_training_on_the_union(trained, tmp_path):
    data, model = trained
    out = tmp_path / "round1"
    cfg = DaggerConfig(data=str(data), out=str(out), model=str(model), round=1, episodes_per_map=2,
                       states_per_episode=3, max_steps=24)
    manifest = run_dagger(cfg, progress=False)
    preset = get_preset("tiny")
    train_maps, val_maps = split_maps(preset.num_maps, 0.1)
    assert manifest["round"] == 1 and manifest["map_indices"] == [int(m) for m in train_maps]
    assert manifest["model"]["path"] == str(model) and len(manifest["model"]["sha256"]) == 64
    assert manifest["rollouts"]["shielded"]["episodes"] == manifest["rollouts"]["unshielded"]["episodes"] == len(train_maps)
    assert manifest["totals"]["solved"] > 0
    for m in manifest["map_indices"]:
        shard = Shard.load(out / shard_name(m))
        grid = map_for(preset, m, 0)
        assert np.array_equal(shard.grid.obstacles, grid.obstacles)
        stats = json.loads((out / (shard_name(m)[:-4] + ".json")).read_text())
        assert len(shard.trajectories) == sum(len(ep["states"]) for ep in stats["episodes"])
        for t in shard.trajectories:
            assert t.horizon >= 1 or not t.solved
            assert (t.starts != t.goals).any()  # never a state with every agent home
            paths = t.positions()
            # the labels are moves of a conflict-free plan on the map from the visited state
            Instance(grid, t.starts, t.goals).validate()
            for k in range(t.horizon):
                assert find_conflict(grid.obstacles, paths[k], t.actions[k]) is None
                assert not grid.obstacles[paths[k + 1][:, 0], paths[k + 1][:, 1]].any()
            if t.solved:
                assert (paths[-1] == t.goals).all()
    # the union: the round's samples join the training split only
    base_train = ExpertDataset(data, "train")
    union = ExpertDataset(data, "train", extra_roots=[out])
    assert len(union) == len(base_train) + manifest["totals"]["samples"]
    assert len(ExpertDataset(data, "val", extra_roots=[out])) == len(ExpertDataset(data, "val"))
    cfg2 = TrainConfig(data=str(data), out=str(tmp_path / "run1"), preset="tiny", epochs=1, batch_size=16, workers=0,
                       rollout_instances=0, max_steps_per_epoch=3, warmup_steps=1, init=str(model), extra_data=(str(out),))
    row = train(cfg2, progress=False)
    assert row["epoch"] == 1
    saved = json.loads((tmp_path / "run1" / "last" / "config.json").read_text())
    assert saved["train"]["extra_data"] == [str(out)]
    # a second call finds the round complete and rewrites the same manifest; other settings are refused
    again = run_dagger(cfg, progress=False)
    assert again["totals"] == manifest["totals"]
    with pytest.raises(DatasetError, match="other settings"):
        run_dagger(DaggerConfig(**{**cfg.__dict__, "round": 2}), progress=False)
    with pytest.raises(DatasetError, match="not a finished"):
        ExpertDataset(data, "train", extra_roots=[tmp_path])
    with pytest.raises(ValueError, match="states_per_episode"):
        DaggerConfig(data="x", out="y", states_per_episode=0)


def test_a_round_in_two_worker_processes_equals_the_serial_round(trained, tmp_path):
    """Maps go to worker processes, each loading the policy itself; every map's shard depends only on the
    round's settings and the map, so the shards match a serial round's (visited states and expert labels)."""
    data, model = trained
    rounds = {}
    for workers in (1, 2):
        cfg = DaggerConfig(data=str(data), out=str(tmp_path / f"w{workers}"), model=str(model), episodes_per_map=2,
                           states_per_episode=2, max_steps=16, max_maps=3)
        rounds[workers] = run_dagger(cfg, progress=False, workers=workers)
    assert rounds[1]["totals"] == rounds[2]["totals"] and rounds[1]["map_indices"] == rounds[2]["map_indices"]
    for m in rounds[1]["map_indices"]:
        serial, pooled = (Shard.load(tmp_path / f"w{w}" / shard_name(m)).trajectories for w in (1, 2))
        assert len(serial) == len(pooled) > 0
        for a, b in zip(serial, pooled):
            np.testing.assert_array_equal(a.starts, b.starts)
            np.testing.assert_array_equal(a.actions, b.actions)
    with pytest.raises(ValueError, match="workers"):
        run_dagger(DaggerConfig(data=str(data), out=str(tmp_path / "w0"), model=str(model)), progress=False, workers=0)
