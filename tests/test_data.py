"""Expert data: tiny preset end to end, resume after a kill, corrupt shards, augmentation against the simulator."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from railgun_env import Instance, Simulator
from railgun_policy.data import DatasetError, Shard, ShardError, generate_dataset, get_preset
from railgun_policy.data.dataset import ExpertDataset, split_maps, symmetry_of
from railgun_policy.data.generate import shard_name
from railgun_policy.features import NUM_SYMMETRIES, transform_grid, transform_positions
from railgun_policy.planners import actions_from_moves, validate_solution

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tiny")
    generate_dataset(get_preset("tiny"), out, seed=0, workers=1, progress=False)
    return out


def _shard_contents(path: Path) -> list[tuple]:
    shard = Shard.load(path)
    return [shard.grid.obstacles.tobytes()] + [
        (t.starts.tobytes(), t.goals.tobytes(), t.actions.tobytes(), t.solved, t.soc, t.lower_bound, t.seed)
        for t in shard.trajectories
    ]


def test_tiny_end_to_end(tiny):
    import json

    manifest = json.loads((tiny / "manifest.json").read_text())
    preset = get_preset("tiny")
    assert manifest["totals"]["instances"] == preset.num_instances == 16
    assert len(manifest["shards"]) == preset.num_maps
    assert 0 < manifest["solve_rate"] <= 1 and manifest["soc_over_lower_bound"] >= 1.0
    assert manifest["bytes_per_sample"] > 0
    ds = ExpertDataset(tiny, split="all")
    assert len(ds) == manifest["totals"]["samples"]
    feats, target, mask = ds[0]
    assert feats.shape[1:] == (12, 12) and target.shape == mask.shape == (12, 12)
    assert int(mask.sum()) == 4  # the first scenario has 4 agents


def test_every_stored_trajectory_is_a_valid_solution(tiny):
    for path in sorted(tiny.glob("map-*.npz")):
        shard = Shard.load(path)
        for t in shard.trajectories:
            assert t.solved
            inst = Instance(shard.grid, t.starts, t.goals)
            validate_solution(inst, t.positions())
            p = t.positions()
            assert actions_from_moves(p[:-1], p[1:]).tolist() == t.actions.tolist()


def test_split_is_by_map_and_deterministic(tiny):
    train, val = split_maps(40, 0.1, seed=3)
    assert len(val) == 4 and not set(train) & set(val) and sorted({*train, *val}) == list(range(40))
    assert np.array_equal(split_maps(40, 0.1, seed=3)[1], val)
    tr, va = ExpertDataset(tiny, split="train"), ExpertDataset(tiny, split="val")
    assert not set(tr.map_indices) & set(va.map_indices)
    assert len(tr) + len(va) == len(ExpertDataset(tiny, split="all"))


def test_labels_match_the_stored_plan(tiny):
    ds = ExpertDataset(tiny, split="all")
    e, t = ds.locate(5)
    ep = ds.episodes[e]
    _, target, mask = ds[5]
    pos = ep.positions[t].astype(int)
    assert target.numpy()[pos[:, 0], pos[:, 1]].tolist() == ep.actions[t].tolist()
    assert int(mask.sum()) == len(pos)


def test_augmented_label_moves_agent_to_rotated_next_cell(tiny):
    """For each symmetry: the label at an agent's transformed cell, executed in the simulator on the
    transformed map, lands on the transformed expert next cell."""
    ds = ExpertDataset(tiny, split="all", augment=True)
    base = ExpertDataset(tiny, split="all", augment=False)
    checked = set()
    for index in range(0, len(ds), 3):
        sym = symmetry_of(ds.seed, ds.epoch, index)
        e, t = ds.locate(index)
        ep = ds.episodes[e]
        h, w = ep.obstacles.shape
        pos, nxt = ep.positions[t].astype(np.int64), ep.positions[t + 1].astype(np.int64)
        _, target, mask = ds[index]
        tpos = transform_positions(pos, h, w, sym)
        tnext = transform_positions(nxt, h, w, sym)
        tobs = transform_grid(ep.obstacles, sym)
        assert mask.numpy()[tpos[:, 0], tpos[:, 1]].all() and int(mask.sum()) == len(pos)
        actions = target.numpy()[tpos[:, 0], tpos[:, 1]]
        goals = transform_positions(ep.goals, h, w, sym)
        sim = Simulator(Instance(tobs, tpos, goals), collision_system="strict", validate=False)
        assert sim.step(actions).positions.tolist() == tnext.tolist()
        # the untransformed sample agrees with the stored plan
        assert base[index][1].numpy()[pos[:, 0], pos[:, 1]].tolist() == ep.actions[t].tolist()
        checked.add(sym)
    assert checked == set(range(NUM_SYMMETRIES))


def test_batched_samples_equal_single_samples_and_follow_the_symmetry(tiny):
    """The DataLoader's batched path gives the per-index samples; and since the default feature set is exactly
    equivariant, an augmented sample's features are the transformed features of the plain sample."""
    from railgun_policy.features import transform_features

    ds = ExpertDataset(tiny, split="all", augment=True)
    base = ExpertDataset(tiny, split="all", augment=False)
    indices = list(range(0, len(ds), 2))
    batch = ds.__getitems__(indices)
    assert len(batch) == len(indices)
    for index, (feats, target, mask) in zip(indices, batch):
        single = ds[index]
        for got, want in zip((feats, target, mask), single):
            assert torch.equal(got, want)
        sym = symmetry_of(ds.seed, ds.epoch, index)
        plain = base[index][0].numpy()
        np.testing.assert_allclose(feats.numpy(), transform_features(plain, sym, ds.feature_set), atol=1e-6)
    loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=False)
    feats, target, mask = next(iter(loader))
    assert torch.equal(feats, torch.stack([ds[i][0] for i in range(8)]))
    with pytest.raises(IndexError, match="out of range"):
        ds.__getitems__([0, len(ds)])


def test_symmetry_draw_is_uniform_and_varies_with_seed_and_epoch():
    draws = np.array([symmetry_of(0, 0, i) for i in range(16000)])
    counts = np.bincount(draws, minlength=NUM_SYMMETRIES)
    assert counts.min() > 1800 and counts.max() < 2200  # 2000 expected per symmetry, sd about 42
    assert (draws[1:] != draws[:-1]).mean() > 0.8  # consecutive indices are not correlated
    other_epoch = np.array([symmetry_of(0, 1, i) for i in range(2000)])
    other_seed = np.array([symmetry_of(1, 0, i) for i in range(2000)])
    assert (other_epoch != draws[:2000]).mean() > 0.8 and (other_seed != draws[:2000]).mean() > 0.8


def test_corrupt_shard_gives_clear_error(tiny, tmp_path):
    bad = tmp_path / "map-00000.npz"
    data = (tiny / shard_name(0)).read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(ShardError, match="corrupt shard .*map-00000.npz"):
        Shard.load(bad)
    bad.write_bytes(b"not a zip at all")
    with pytest.raises(ShardError, match="corrupt shard"):
        Shard.load(bad)
    with pytest.raises(ShardError, match="not found"):
        Shard.load(tmp_path / "missing.npz")


def test_incomplete_or_mismatched_dataset_folders(tiny, tmp_path):
    with pytest.raises(DatasetError, match="no manifest.json"):
        ExpertDataset(tmp_path)
    with pytest.raises(DatasetError, match="other settings"):
        generate_dataset(get_preset("tiny"), tiny, seed=1, progress=False)


def test_resume_after_kill_gives_identical_dataset(tmp_path):
    """A run killed right after its second shard (the generator's ``on_shard`` hook ends the process with
    ``os._exit``: no clean-up, no manifest) and then resumed gives the shards of an uninterrupted run."""
    preset = get_preset("tiny", num_maps=10, height=16, width=16, scenarios=((8, 3),))
    reference = tmp_path / "ref"
    generate_dataset(preset, reference, seed=5, workers=1, progress=False)
    killed = tmp_path / "killed"
    code = (
        "import os\n"
        "from railgun_policy.data import generate_dataset, get_preset\n"
        "done = []\n"
        "def stop(map_index):\n"
        "    done.append(map_index)\n"
        "    if len(done) == 2:\n"
        "        os._exit(9)\n"
        "generate_dataset(get_preset('tiny', num_maps=10, height=16, width=16, scenarios=((8, 3),)), "
        f"{str(killed)!r}, seed=5, workers=1, progress=False, on_shard=stop)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 9, proc.stderr[-2000:]
    assert sorted(p.name for p in killed.glob("map-*.npz")) == [shard_name(0), shard_name(1)]
    assert not (killed / "manifest.json").exists()
    (killed / ".map-00009.npz.half.tmp").write_bytes(b"half-written shard of a killed run")
    finished = []
    generate_dataset(preset, killed, seed=5, progress=False, on_shard=finished.append)
    assert finished == list(range(2, 10))  # only the missing shards were made
    assert not list(killed.glob(".*.tmp")) and (killed / "manifest.json").exists()
    for m in range(10):
        assert _shard_contents(killed / shard_name(m)) == _shard_contents(reference / shard_name(m))


def test_every_damaged_shard_read_is_a_shard_error_naming_the_file(tiny, tmp_path):
    # single-bit flips anywhere in the file: zlib, the zip directory, the .npy headers, the arrays
    data = (tiny / shard_name(0)).read_bytes()
    bad = tmp_path / "flipped.npz"
    rng = np.random.default_rng(1)
    refused = 0
    for _ in range(200):
        flipped = bytearray(data)
        bit = int(rng.integers(len(flipped) * 8))
        flipped[bit // 8] ^= 1 << (bit % 8)
        bad.write_bytes(bytes(flipped))
        try:
            shard = Shard.load(bad)
        except ShardError as exc:
            assert str(bad) in str(exc)
            refused += 1
        else:  # a flip the format cannot see (e.g. in a solve time) still gives paths on free cells
            for t in shard.trajectories:
                assert shard.grid.is_free(t.positions()).all()
    assert refused > 100


def _rewrite(src: Path, dst: Path, **replace) -> None:
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(replace)
    np.savez_compressed(dst, **arrays)


def test_shards_with_paths_off_the_map_or_short_arrays_are_refused(tiny, tmp_path):
    src = tiny / shard_name(0)
    shard = Shard.load(src)
    obstacle = np.argwhere(shard.grid.obstacles)[0]
    bad = tmp_path / "map-00000.npz"
    with np.load(src) as z:
        starts, actions, status = z["starts"].copy(), z["actions"].copy(), z["status"]
    starts[0] = obstacle
    _rewrite(src, bad, starts=starts)
    with pytest.raises(ShardError, match=r"map-00000.npz.*start of agent 0 .* obstacle"):
        Shard.load(bad)
    first = next(i for i, t in enumerate(shard.trajectories) if t.horizon > 0)
    offset = sum(t.horizon * t.num_agents for t in shard.trajectories[:first])
    traj = shard.trajectories[first]
    # agent 0 of that instance walks up from its start until it leaves the map
    moves_up = actions.copy()
    moves_up[offset:offset + traj.horizon * traj.num_agents:traj.num_agents] = 1
    assert traj.starts[0, 0] < traj.horizon  # so the walk does leave the map
    _rewrite(src, bad, actions=moves_up)
    with pytest.raises(ShardError, match=rf"map-00000.npz: instance {first} .*path leaves the free cells"):
        Shard.load(bad)
    _rewrite(src, bad, status=status[:-1])
    with pytest.raises(ShardError, match="map-00000.npz.*'status'"):
        Shard.load(bad)


def test_generate_remakes_a_damaged_or_foreign_shard(tiny, tmp_path):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(tiny, out)
    (out / "manifest.json").unlink()
    data = (out / shard_name(1)).read_bytes()
    (out / shard_name(1)).write_bytes(data[: len(data) // 2])
    shutil.copy(tiny / shard_name(3), out / shard_name(2))  # a whole, valid shard of another map
    with pytest.warns(RuntimeWarning) as caught:
        generate_dataset(get_preset("tiny"), out, seed=0, progress=False)
    warned = " ".join(str(w.message) for w in caught)
    assert shard_name(1) in warned and shard_name(2) in warned
    for m in range(4):
        assert _shard_contents(out / shard_name(m)) == _shard_contents(tiny / shard_name(m))


def test_shards_and_manifest_have_one_file_mode(tiny):
    modes = {(p.stat().st_mode & 0o777) for p in [tiny / "manifest.json", *tiny.glob("map-*.npz")]}
    assert modes == {0o644}


@pytest.mark.parametrize("override, problem", [
    ({"time_limit": 0}, "time_limit"), ({"time_limit": float("nan")}, "time_limit"), ({"node_limit": -1}, "node_limit"),
    ({"num_maps": 0}, "num_maps"), ({"scenarios": [[4, 0]]}, "scenarios"), ({"scenarios": []}, "scenarios"),
    ({"height": 1}, "height"), ({"map_kind": "cave"}, "map_kind"),
])
def test_presets_refuse_budgets_and_sizes_that_make_no_data(override, problem):
    with pytest.raises(ValueError, match=problem):
        get_preset("tiny", **override)


def test_small_preset_is_a_subset_of_the_paper_data():
    """`small` sits between `tiny` and `paper`: the paper preset's first 48 maps and a prefix of its scenarios."""
    from railgun_policy.data import map_for, scenario_seeds

    tiny, small, paper = get_preset("tiny"), get_preset("small"), get_preset("paper")
    assert tiny.num_instances < small.num_instances == 960 < paper.num_instances
    assert small.expert_options == paper.expert_options and small.deterministic
    for m in (0, small.num_maps - 1):
        assert np.array_equal(map_for(small, m, 0).obstacles, map_for(paper, m, 0).obstacles)
        assert set(scenario_seeds(small, m, 0)) < set(scenario_seeds(paper, m, 0))


# ------------------------------------------------------------------ your own maps (railgun data generate --maps)

ROOMS = ["......", "..@...", "..@...", "......", "@@..@@", "......", "......"]  # 7 x 6, not square
OPEN = ["......", "......", "......", "......", "......"]  # 5 x 6


def _own_maps(tmp_path: Path) -> tuple[Path, Path]:
    import json

    from railgun_env import parse_pogema_map
    from railgun_env.grid import write_movingai_map

    folder = tmp_path / "maps"
    folder.mkdir()
    write_movingai_map(parse_pogema_map("\n".join(ROOMS).replace("@", "#")), folder / "rooms.map")
    maps_json = tmp_path / "pogema-maps.json"
    maps_json.write_text(json.dumps({"open-a": OPEN, "open-b": ["....", "....", "...."], "other": ["...."]}))
    return folder, maps_json


def test_own_maps_end_to_end(tmp_path):
    import json

    from railgun_env import load_pogema_instances
    from railgun_policy.cli import main

    folder, maps_json = _own_maps(tmp_path)
    out = tmp_path / "data"
    assert main(["data", "generate", "--maps", str(folder), str(maps_json), "--map-names", "rooms,open-a",
                 "--scenarios", "3:2,5:1", "--node-limit", "2000", "--held-out", "2", "--out", str(out),
                 "--workers", "1"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["maps"]["names"] == ["rooms", "open-a"]  # what was really generated, in order
    assert manifest["description"].startswith("2 given maps (rooms, open-a); per map 2 x 3 agents, 1 x 5 agents")
    assert manifest["preset"]["map_kind"] == "files" and "RAILGUN's training set" not in json.dumps(manifest)
    assert manifest["totals"]["instances"] == 6
    want = {"rooms": np.array([[c == "@" for c in r] for r in ROOMS]), "open-a": np.zeros((5, 6), dtype=bool)}
    train_cells = set()
    for m, name in enumerate(["rooms", "open-a"]):
        shard = Shard.load(out / shard_name(m))
        assert np.array_equal(shard.grid.obstacles, want[name])  # the maps given, not generated ones
        for t in shard.trajectories:
            assert t.solved
            inst = Instance(shard.grid, t.starts, t.goals)
            validate_solution(inst, t.positions())
            train_cells.add((name, t.starts.tobytes(), t.goals.tobytes()))
    held = load_pogema_instances(out / "held-out.jsonl")
    assert len(held) == 2 * 2 * 2 and {h.set_name for h in held} == {"held-out"}
    assert not any((h.map_name, h.starts.tobytes(), h.goals.tobytes()) in train_cells for h in held)
    # a resumed run with other maps is refused
    with pytest.raises(SystemExit, match="other settings"):
        main(["data", "generate", "--maps", str(maps_json), "--map-names", "open-*", "--scenarios", "3:2,5:1",
              "--node-limit", "2000", "--out", str(out), "--workers", "1"])
    # batches mixing the two sizes (and the rotated non-square map): each sample is the one built alone, padded
    # at the bottom and right as the U-Net pads (obstacle channel 1, zeros elsewhere, no target there)
    ds = ExpertDataset(out, split="all", augment=True, seed=3)
    batch = ds.__getitems__(list(range(len(ds))))
    hmax, wmax = batch[0][0].shape[1:]
    assert (hmax, wmax) == (7, 7)
    k = ds.feature_set.obstacle_channel
    for i, (f, t, m) in enumerate(batch):
        f1, t1, m1 = ds[i]
        h, w = f1.shape[1:]
        assert torch.equal(f[:, :h, :w], f1) and torch.equal(t[:h, :w], t1) and torch.equal(m[:h, :w], m1)
        pad = torch.ones(hmax, wmax, dtype=torch.bool)
        pad[:h, :w] = False
        assert bool((f[k][pad] == 1).all()) and not bool(m[pad].any())
        others = [c for c in range(f.shape[0]) if c != k]
        assert bool((f[others][:, pad] == 0).all())


def test_own_maps_train_from_shipped_then_solve_and_eval_with_the_weights(tmp_path):
    import json

    from railgun_policy.cli import main

    folder, _ = _own_maps(tmp_path)
    out = tmp_path / "data"
    assert main(["data", "generate", "--maps", str(folder / "rooms.map"), "--scenarios", "3:2", "--node-limit", "2000",
                 "--held-out", "1", "--out", str(out), "--workers", "1"]) == 0
    assert main(["train", "--data", str(out), "--preset", "small", "--init", "shipped", "--epochs", "1",
                 "--batch-size", "4", "--max-steps-per-epoch", "1", "--workers", "0", "--rollout-instances", "0",
                 "--no-bf16", "--out", str(tmp_path / "run")]) == 0
    weights = tmp_path / "run" / "best"
    assert RailgunPolicy_loads(weights)
    assert main(["solve", "--instances", str(out / "held-out.jsonl"), "--algo", "railgun-shield", "--weights",
                 str(weights), "--out", str(tmp_path / "solve.jsonl"), "--no-progress"]) == 0
    assert len((tmp_path / "solve.jsonl").read_text().splitlines()) == 1
    assert main(["eval", "--suite", str(out / "held-out.jsonl"), "--algos", "railgun-shield", "--weights", str(weights),
                 "--out", str(tmp_path / "eval"), "--workers", "1", "--no-report", "--no-progress"]) == 0
    rec = json.loads((tmp_path / "eval" / "results.jsonl").read_text().splitlines()[0])
    assert rec["checkpoint"] == str(weights.resolve())


def RailgunPolicy_loads(path: Path) -> bool:
    from railgun_policy.policy import RailgunPolicy

    return RailgunPolicy.from_pretrained(path).model is not None


def test_own_maps_bad_input_and_honest_preset_names(tmp_path):
    from railgun_policy.cli import main

    folder, maps_json = _own_maps(tmp_path)
    with pytest.raises(SystemExit, match="not found"):
        main(["data", "generate", "--maps", str(tmp_path / "nope.map"), "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="map 'other' .* too few for 5 agents"):
        main(["data", "generate", "--maps", str(maps_json), "--scenarios", "5:1", "--out", str(tmp_path / "y")])
    with pytest.raises(SystemExit, match="no map matches --map-names zzz"):
        main(["data", "generate", "--maps", str(folder), "--map-names", "zzz", "--out", str(tmp_path / "z")])
    # a changed named preset says what it makes
    assert get_preset("paper").description.startswith("RAILGUN's training set")
    changed = get_preset("paper", num_maps=12)
    assert changed.description.startswith("paper, changed: 12 maze maps 32x32") and "180" not in changed.description


# ------------------------------------------------------------------------------------------ map mixtures


def test_mix_preset_maps_sizes_and_agent_densities():
    from railgun_policy.data.generate import map_for, scenario_seeds
    from railgun_policy.data.presets import DatasetPreset

    preset = get_preset("mix")
    assert DatasetPreset.from_json(preset.to_json()) == preset
    shapes, counts = set(), []
    for m in range(30):
        grid = map_for(preset, m, seed=0)
        assert np.array_equal(grid.obstacles, map_for(preset, m, seed=0).obstacles)  # seeded
        lo, hi = preset.size_range
        assert lo <= min(grid.shape) and max(grid.shape) <= hi
        shapes.add(grid.shape)
        labels = grid.components()
        usable = int(np.bincount(labels[labels >= 0]).max())
        scen = scenario_seeds(preset, m, 0, grid)
        assert len(scen) == preset.instances_per_map == 14
        for (frac, count), level_agents in zip(preset.agent_densities, _levels(scen, preset)):
            assert all(a == level_agents[0] for a in level_agents) and len(level_agents) == count
            n = level_agents[0]
            assert n <= preset.max_agents and n <= usable
            if n < preset.max_agents and n > 2:
                assert abs(n / usable - frac) <= 0.5 / usable + 1e-9
            counts.append(n)
        assert len({s for _, s in scen}) == len(scen)  # distinct instance seeds
    assert len(shapes) > 20 and max(counts) == 256 and min(counts) <= 10


def _levels(scen, preset):
    out, i = [], 0
    for _, count in preset.agent_densities:
        out.append([a for a, _ in scen[i : i + count]])
        i += count
    return out


def test_mix_preset_draws_every_kind():
    # the kinds leave recognisable marks: a rooms map has full wall lines split only by one-cell doors, a
    # warehouse-like map has every obstacle in 1-cell-high shelf rows; count maps of each shape of evidence
    from railgun_policy.data.generate import map_for

    preset = get_preset("tiny-mix", num_maps=40, size_range=(24, 40))
    shelves = sum(1 for m in range(40) if _is_warehouse(map_for(preset, m, 0).obstacles))
    assert 2 <= shelves <= 20
    with pytest.raises(ValueError, match="map_mix"):
        get_preset("tiny", map_kind="mix")
    with pytest.raises(ValueError, match="map_mix entries"):
        get_preset("tiny-mix", map_mix=[["lava", 1.0]])
    with pytest.raises(ValueError, match="agent_densities"):
        get_preset("tiny-mix", agent_densities=[[1.5, 1]])


def _is_warehouse(obs: np.ndarray) -> bool:
    rows = np.flatnonzero(obs.any(axis=1))
    return len(rows) > 0 and not (obs[1:] & obs[:-1]).any() and obs.mean() > 0.05


def test_mixed_sizes_train_in_one_padded_batch(tmp_path):
    from torch.utils.data import DataLoader

    out = tmp_path / "mix"
    manifest = generate_dataset(get_preset("tiny-mix"), out, seed=0, workers=1, progress=False)
    assert manifest["totals"]["instances"] == 10
    ds = ExpertDataset(out, split="all", augment=True)
    shapes = {e.obstacles.shape for e in ds.episodes}
    assert len(shapes) > 1
    loader = DataLoader(ds, batch_size=len(ds), shuffle=False)
    x, y, m = next(iter(loader))
    h, w = x.shape[2:]
    assert (h, w) == (max(ds[b][0].shape[1] for b in range(len(ds))), max(ds[b][0].shape[2] for b in range(len(ds))))
    for b in range(len(ds)):  # each padded sample equals its own unpadded sample, the rest is obstacle, no target
        xb, yb, mb = ds[b]
        hb, wb = xb.shape[1:]
        assert torch.equal(x[b, :, :hb, :wb], xb) and torch.equal(m[b, :hb, :wb], mb)
        assert int(m[b].sum()) == int(mb.sum())
        pad = torch.ones(h, w, dtype=torch.bool)
        pad[:hb, :wb] = False
        assert bool((x[b, ds.feature_set.obstacle_channel][pad] == 1).all())
        assert bool((x[b][:, pad].abs().sum(0) == 1).all())  # only the obstacle channel is set in the pad


def test_size_batches_cover_every_sample_once_and_group_similar_sizes():
    """Extents 16..64 in random order, batches of 8, pools of 4 batches: every index once per epoch, each batch
    inside one pool's sorted run (so its extents span less than a random batch's), epochs differ, a seed repeats;
    two ranks split the batches between them."""
    from railgun_policy.data.dataset import SizeBatchSampler

    rng = np.random.default_rng(0)
    extents = rng.integers(16, 65, size=203)
    sampler = SizeBatchSampler(extents, batch_size=8, seed=1, pool=4)
    batches = list(sampler)
    assert len(batches) == len(sampler) == 26  # 6 pools of 32 samples (4 batches each), then 11: 8 + 3
    flat = sorted(i for b in batches for i in b)
    assert flat == list(range(203))
    spread = np.mean([np.ptp(extents[b]) for b in batches if len(b) == 8])
    random_spread = np.mean([np.ptp(extents[rng.permutation(203)[:8]]) for _ in range(200)])
    assert spread < 0.5 * random_spread
    assert list(SizeBatchSampler(extents, batch_size=8, seed=1, pool=4)) == batches
    sampler.set_epoch(1)
    assert list(sampler) != batches
    dropped = SizeBatchSampler(extents, batch_size=8, seed=1, pool=4, drop_last=True)
    assert len(list(dropped)) == len(dropped) == 25 and all(len(b) == 8 for b in dropped)
    ranks = [list(SizeBatchSampler(extents, 8, seed=1, pool=4, rank=r, world=2)) for r in (0, 1)]
    assert [len(r) for r in ranks] == [13, 13] and sorted(i for r in ranks for b in r for i in b) == list(range(203))
    uneven = [SizeBatchSampler(extents, 8, seed=1, pool=4, drop_last=True, rank=r, world=2) for r in (0, 1)]
    assert [len(list(u)) for u in uneven] == [len(u) for u in uneven] == [12, 12]  # 25 batches: one left out


def test_sample_extents_follow_the_maps(tmp_path):
    out = tmp_path / "mix"
    generate_dataset(get_preset("tiny-mix"), out, seed=0, workers=1, progress=False)
    ds = ExpertDataset(out, split="all", augment=True)
    extents = ds.sample_extents()
    assert len(extents) == len(ds)
    for i in range(0, len(ds), 7):
        e, _ = ds.locate(i)
        assert extents[i] == max(ds.episodes[e].obstacles.shape) == max(ds[i][0].shape[1:])
