"""Supervised training: the loss, the schedule, a short run with checkpoints, resume, and one DDP step (gloo)."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from railgun_policy.cli import main as cli_main
from railgun_policy.data import generate_dataset, get_preset
from railgun_policy.policy import RailgunPolicy, load_checkpoint
from railgun_policy.features import get_feature_set
from railgun_policy.train import TrainConfig, _append_csv, load_trainer_state, lr_at, masked_cross_entropy, rollout_check, train
from railgun_policy.unet import UNet, UNetConfig

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("data")
    generate_dataset(get_preset("tiny"), out, seed=0, progress=False)
    return out


def test_masked_cross_entropy_counts_agent_cells_only():
    logits = torch.zeros(1, 5, 2, 2)
    logits[0, 3, 0, 0] = 10.0  # confident "left" at (0, 0)
    target = torch.tensor([[[3, 0], [0, 0]]])
    mask = torch.tensor([[[True, False], [False, False]]])
    loss, correct = masked_cross_entropy(logits, target, mask)
    expected = -torch.log_softmax(logits[0, :, 0, 0], 0)[3]
    assert torch.isclose(loss, expected) and int(correct) == 1
    mask[0, 1, 1] = True  # an agent with uniform logits and label 0: adds log(5), argmax 0 is correct
    loss, correct = masked_cross_entropy(logits, target, mask)
    assert torch.isclose(loss, (expected + torch.log(torch.tensor(5.0))) / 2) and int(correct) == 2


def test_schedule():
    assert lr_at(0, 100, 1.0, 10) == pytest.approx(0.1)
    assert lr_at(9, 100, 1.0, 10) == pytest.approx(1.0)
    assert lr_at(10, 100, 1.0, 10) == pytest.approx(1.0)
    assert lr_at(100, 100, 1.0, 10) == pytest.approx(0.0, abs=1e-12)


class StopAfterEpoch(Exception):
    """Raised by the test's epoch hook: an interruption right after an epoch's checkpoint was written."""


def _stop_after(epoch: int):
    def hook(row: dict) -> None:
        if row["epoch"] == epoch:
            raise StopAfterEpoch

    return hook


TIMING_COLUMNS = ("samples_per_s", "epoch_seconds")


def _run_state(folder: Path) -> tuple[dict, dict, list[dict]]:
    _, weights = load_checkpoint(folder / "last")
    trainer = load_trainer_state(folder / "last" / "trainer.pt")
    rows = [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(open(folder / "log.csv"))]
    return weights, trainer, rows


def test_short_run_checkpoints_and_resume(data, tmp_path):
    """A 2-epoch run interrupted after epoch 1 and resumed ends bitwise where the same run without the
    interruption ends: weights, optimizer state, counters and log (timings aside)."""
    cfg = TrainConfig(data=str(data), out=str(tmp_path / "whole"), preset="tiny", epochs=2, batch_size=16, workers=0,
                      rollout_instances=1, rollout_agents=4, lr=3e-3, warmup_steps=2)
    whole = train(cfg, progress=False)
    assert whole["epoch"] == 2 and 0.0 <= whole["val_acc"] <= 1.0 and 0.0 <= whole["rollout_CSR"] <= 1.0
    assert 0.0 <= whole["rollout_CSR_unshielded"] <= 1.0 and whole["rollout_SoC_unshielded"] > 0
    for sub in ("last", "best"):
        RailgunPolicy.from_pretrained(tmp_path / "whole" / sub)

    cut = replace(cfg, out=str(tmp_path / "cut"))
    with pytest.raises(StopAfterEpoch):
        train(cut, progress=False, on_epoch_end=_stop_after(1))
    first = load_trainer_state(tmp_path / "cut" / "last" / "trainer.pt")
    assert (first["epoch"], 2 * first["step"]) == (0, whole["step"])  # stopped after epoch 1 of 2
    resumed = train(replace(cut, resume=True), progress=False)
    assert resumed["epoch"] == 2 and resumed["step"] == whole["step"]

    w_whole, t_whole, rows_whole = _run_state(tmp_path / "whole")
    w_cut, t_cut, rows_cut = _run_state(tmp_path / "cut")
    assert set(w_whole) == set(w_cut) and all(torch.equal(w_whole[k], w_cut[k]) for k in w_whole)
    assert (t_whole["epoch"], t_whole["step"], t_whole["best"]) == (t_cut["epoch"], t_cut["step"], t_cut["best"])
    opt_whole, opt_cut = t_whole["optimizer"]["state"], t_cut["optimizer"]["state"]
    assert set(opt_whole) == set(opt_cut)
    for k in opt_whole:
        assert all(torch.equal(opt_whole[k][name], opt_cut[k][name]) for name in opt_whole[k])
    assert rows_cut == rows_whole and [int(r["epoch"]) for r in rows_cut] == [1, 2]
    # training lowers the loss on the training data
    assert float(rows_whole[1]["train_loss"]) < 1.609  # below the loss of uniform logits, log(5)


def _ddp_reference_step(data: Path, init: Path, world: int, per_rank: int, lr: float,
                        average: bool) -> tuple[dict, dict]:
    """One training step by hand: the U-Net from ``init`` in training mode, each rank's batch (the samples
    torch's DistributedSampler gives it in epoch 0) through it on its own (BatchNorm statistics per rank, as
    DDP without SyncBatchNorm), the ranks' gradients averaged (``average``; else rank 0's alone, as without
    synchronisation), clipped, one AdamW step at the schedule's first rate. Returns the parameters and the
    clipped gradients (one thread, as the torchrun ranks)."""
    from railgun_policy.data.dataset import ExpertDataset

    cfg = TrainConfig(data=str(data), out="", preset="tiny", lr=lr, warmup_steps=1)
    ds = ExpertDataset(data, "train", None, augment=cfg.augment, val_fraction=cfg.val_fraction, seed=cfg.seed)
    ds.set_epoch(0)
    model = RailgunPolicy.from_pretrained(init, device="cpu").model.train()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _reference_step(ds, model, cfg, world, per_rank, lr, average)
    finally:
        torch.set_num_threads(threads)


def _reference_step(ds, model, cfg, world: int, per_rank: int, lr: float, average: bool) -> tuple[dict, dict]:
    from torch.utils.data import DistributedSampler

    grads = []
    for rank in range(world if average else 1):
        sampler = DistributedSampler(ds, world, rank, shuffle=True, seed=cfg.seed)
        sampler.set_epoch(0)
        x, y, m = next(iter(torch.utils.data.DataLoader(ds, batch_size=per_rank, sampler=sampler)))
        model.zero_grad(set_to_none=True)
        loss, _ = masked_cross_entropy(model(x), y, m)
        loss.backward()
        grads.append([p.grad.clone() for p in model.parameters()])
    for p, *g in zip(model.parameters(), *grads):
        p.grad = sum(g) / len(g)
    torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
    opt = torch.optim.AdamW(model.parameters(), lr=lr_at(0, 1, lr, 1), betas=(0.9, 0.999), weight_decay=cfg.weight_decay)
    clipped = {k: v.grad.detach().clone() for k, v in model.named_parameters()}
    opt.step()
    return {k: v.detach() for k, v in model.named_parameters()}, clipped


def test_one_ddp_step_with_two_cpu_processes(data, tmp_path):
    """torchrun with 2 gloo processes, 4 samples each: the weights after one step are those of one step on the
    two ranks' averaged gradients, computed here by hand from the same starting weights, and not those of
    rank 0's gradient alone. ``--standalone`` lets torchrun pick a free port."""
    common = ["--data", str(data), "--preset", "tiny", "--epochs", "1", "--batch-size", "4", "--workers", "0",
              "--rollout-instances", "0", "--lr", "1e-2", "--warmup-steps", "1", "--no-bf16", "--no-channels-last"]
    # the weights a run starts from: a run of no steps saves them
    assert cli_main(["train", "--out", str(tmp_path / "init"), "--max-steps-per-epoch", "0"] + common) == 0
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "railgun_policy.train", "--out", str(tmp_path / "ddp"), "--max-steps-per-epoch", "1"] + common
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    policy = RailgunPolicy.from_pretrained(tmp_path / "ddp" / "last")
    assert policy.meta["metrics"]["step"] == 1
    got = {k: v.detach() for k, v in policy.model.named_parameters()}
    start = {k: v.detach() for k, v in RailgunPolicy.from_pretrained(tmp_path / "init" / "last").model.named_parameters()}
    expected, grad = _ddp_reference_step(data, tmp_path / "init" / "last", 2, 4, 1e-2, average=True)
    alone, _ = _ddp_reference_step(data, tmp_path / "init" / "last", 2, 4, 1e-2, average=False)
    moved = max(float((got[k] - start[k]).abs().max()) for k in got)
    assert moved > 5e-3  # the step did change the weights (about lr = 1e-2 per weight: AdamW's first step)
    for k in expected:
        # AdamW's first step moves a weight by lr * g / (|g| + eps): where |g| is near eps (1e-8) the
        # summation order of the two processes' gradients decides it, elsewhere it is lr * sign(g)
        firm = grad[k].abs() > 1e-6
        torch.testing.assert_close(got[k][firm], expected[k][firm], atol=1e-5, rtol=1e-4)
        assert float((got[k] - start[k]).abs().max()) <= 1.01e-2 + 1e-6  # no weight moves more than lr
    assert max(float((alone[k] - expected[k]).abs().max()) for k in expected) > 5e-3  # synchronisation matters


def test_resume_refuses_a_pickled_payload(tmp_path):
    """Regression: the trainer state was unpickled with weights_only=False, so a payload placed there ran."""
    import pickle

    from railgun_policy.policy import CheckpointError
    from railgun_policy.train import load_trainer_state

    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    bad = tmp_path / "trainer.pt"
    bad.write_bytes(pickle.dumps({"optimizer": Payload(), "epoch": 0, "step": 0, "best": 0.0}))
    with pytest.raises(CheckpointError, match="trainer.pt"):
        load_trainer_state(bad)
    assert not marker.exists()

    good = tmp_path / "good.pt"
    opt = torch.optim.AdamW(torch.nn.Linear(2, 2).parameters())
    torch.save({"optimizer": opt.state_dict(), "epoch": 1, "step": 4, "best": 0.5}, good)
    assert load_trainer_state(good)["step"] == 4


def test_cli_run_shows_validation_and_rollout_bars_and_plots_its_log(data, tmp_path, capsys):
    from railgun_policy.cli import main

    out = tmp_path / "watched"
    main(["train", "--data", str(data), "--out", str(out), "--preset", "tiny", "--epochs", "2", "--batch-size", "16",
          "--workers", "0", "--max-steps-per-epoch", "2", "--rollout-instances", "2", "--plot"])
    err = capsys.readouterr().err
    for bar in ("epoch 1/2", "epoch 2/2", "validation", "rollout check"):
        assert bar in err, f"no {bar!r} progress bar in:\n{err[-2000:]}"
    png = (out / "log.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
    assert (width, height) == (1000, 400)
    main(["train", "--data", str(data), "--out", str(tmp_path / "quiet"), "--preset", "tiny", "--epochs", "1",
          "--batch-size", "16", "--workers", "0", "--max-steps-per-epoch", "1", "--rollout-instances", "1",
          "--no-progress"])
    assert "validation" not in capsys.readouterr().err


def test_rollout_check_measures_the_policy_with_and_without_the_shield(data):
    """An untrained U-Net (near-uniform moves) reaches the goals only with the shield's PIBT distance order:
    the unshielded check sees what the shielded one hides."""
    torch.manual_seed(0)
    fs = get_feature_set(None)
    model = UNet(UNetConfig.preset("tiny", in_channels=fs.num_channels, obstacle_channel=fs.obstacle_channel))
    policy = RailgunPolicy(model, fs.name, "cpu")
    shielded = rollout_check(policy, str(data), 4, 4, seed=0)
    bare = rollout_check(policy, str(data), 4, 4, seed=0, shield=False)
    assert shielded["rollout_CSR"] == 1.0 and bare["rollout_CSR"] == 0.0
    assert bare["rollout_SoC"] > shielded["rollout_SoC"]
    assert rollout_check(policy, str(data), 4, 4, seed=0, shield=False) == bare  # seeded


def test_log_of_an_older_run_keeps_its_columns(tmp_path):
    """A resumed run whose log began without the unshielded columns appends rows under the old header."""
    log = tmp_path / "log.csv"
    _append_csv(log, {"epoch": 1, "val_acc": 0.5, "rollout_CSR": 1.0})
    _append_csv(log, {"epoch": 2, "val_acc": 0.6, "rollout_CSR": 0.5, "rollout_CSR_unshielded": 0.25})
    _append_csv(log, {"epoch": 3, "val_acc": 0.7})
    assert log.read_text().splitlines() == ["epoch,val_acc,rollout_CSR", "1,0.5,1.0", "2,0.6,0.5", "3,0.7,"]


def test_a_run_on_mixed_map_sizes_uses_size_batches(tmp_path):
    """On data of several map sizes an epoch is the size sampler's batches (each of one pool's sorted run);
    with size_batches off, the random sampler's."""
    from railgun_policy.data.dataset import ExpertDataset, SizeBatchSampler

    out = tmp_path / "mix"
    generate_dataset(get_preset("tiny-mix"), out, seed=0, workers=1, progress=False)
    ds = ExpertDataset(out, "train", augment=True)
    assert len(set(ds.sample_extents().tolist())) > 1
    cfg = TrainConfig(data=str(out), out=str(tmp_path / "run"), preset="tiny", epochs=1, batch_size=8, workers=0,
                      rollout_instances=0, warmup_steps=1)
    row = train(cfg, progress=False)
    assert row["step"] == len(SizeBatchSampler(ds.sample_extents(), 8, drop_last=len(ds) >= 8))
    plain = train(replace(cfg, out=str(tmp_path / "plain"), size_batches=False), progress=False)
    assert plain["step"] == len(ds) // 8


def test_masked_kl_by_hand():
    """KL(anchor || model) on agent cells only: 0 for equal logits, the hand-worked value for two known ones."""
    from railgun_policy.train import masked_kl

    anchor = torch.zeros(1, 5, 1, 2)
    anchor[0, 0, 0, 0] = float(torch.log(torch.tensor(4.0)))  # p = (1/2, 1/8, 1/8, 1/8, 1/8) at the agent cell
    model = torch.zeros(1, 5, 1, 2)  # uniform: q = 1/5 everywhere
    model[0, 2, 0, 1] = 50.0  # the non-agent cell disagrees wildly and must not count
    mask = torch.tensor([[[True, False]]])
    expected = 0.5 * torch.log(torch.tensor(0.5 / 0.2)) + 4 * 0.125 * torch.log(torch.tensor(0.125 / 0.2))
    assert torch.isclose(masked_kl(anchor, model, mask), expected)
    assert float(masked_kl(anchor, anchor, mask)) == pytest.approx(0.0, abs=1e-7)
    assert float(masked_kl(anchor, model, torch.zeros_like(mask))) == 0.0  # no agent cells


def test_anchor_keeps_the_model_near_its_checkpoint(data, tmp_path):
    """A run anchored with a large weight ends nearer its anchor (validation KL) than the same run with weight 0,
    whose weights equal those of a run without an anchor; an anchor of another feature set is refused."""
    from railgun_policy.policy import CheckpointError

    base = TrainConfig(data=str(data), out=str(tmp_path / "base"), preset="tiny", epochs=1, batch_size=16, workers=0,
                       rollout_instances=0, lr=3e-3, warmup_steps=1, max_steps_per_epoch=3)
    train(base, progress=False)
    anchor = str(tmp_path / "base" / "last")
    later = replace(base, init=anchor, lr=3e-2, max_steps_per_epoch=6)
    free = train(replace(later, out=str(tmp_path / "free"), anchor=anchor, anchor_weight=0.0), progress=False)
    held = train(replace(later, out=str(tmp_path / "held"), anchor=anchor, anchor_weight=50.0), progress=False)
    plain = train(replace(later, out=str(tmp_path / "plain")), progress=False)
    assert "val_anchor_kl" not in plain and "train_anchor_kl" not in plain
    assert free["val_anchor_kl"] > 0.0 and held["val_anchor_kl"] < 0.5 * free["val_anchor_kl"]
    _, w_free = load_checkpoint(tmp_path / "free" / "last")
    _, w_plain = load_checkpoint(tmp_path / "plain" / "last")
    assert all(torch.allclose(w_free[k], w_plain[k], atol=1e-6) for k in w_plain)

    fs = get_feature_set("paper")
    other = RailgunPolicy(UNet(UNetConfig.preset("tiny", in_channels=fs.num_channels,
                                                 obstacle_channel=fs.obstacle_channel)), "paper", "cpu")
    other.save(tmp_path / "paper-features")
    with pytest.raises(CheckpointError, match="--anchor .*paper"):
        train(replace(later, out=str(tmp_path / "refused"), anchor=str(tmp_path / "paper-features")), progress=False)
