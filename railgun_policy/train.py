"""Supervised training of the U-Net on expert data (one loop; DDP through ``torchrun``).

Loss: cross-entropy over agent cells only. AdamW (betas 0.9/0.999, weight decay 1e-3), linear warm-up then
cosine decay per step, gradient clipping, bf16 autocast (CPU and CUDA) and channels_last. Every epoch:
validation accuracy on agent cells (held-out maps) and a rollout check (CSR and SoC of the policy with and
without the shield on the same fresh instances of held-out maps; on a lifelong dataset also the shielded
policy's throughput in lifelong episodes there, ``rollout_throughput``). Checkpoints: ``OUT/last`` every epoch (with the trainer state, for
``--resume``) and ``OUT/best`` (best validation accuracy); a CSV log ``OUT/log.csv``.

    railgun train --data data/paper --preset small --epochs 4 --out runs/small
    torchrun --nproc_per_node 4 -m railgun_policy.cli train --data data/paper --preset paper --out runs/paper
"""

from __future__ import annotations

import csv
import itertools
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler

from railgun_env.files import atomic_write

from .data.dataset import ExpertDataset, SizeBatchSampler
from .data.generate import DatasetError
from .data.presets import LIFELONG_TEACHERS
from .policy import CheckpointError, RailgunPolicy, native_bf16
from .settings import add_arguments as add_settings_arguments
from .settings import from_arguments, setting
from .unet import UNet, UNetConfig, widen


@dataclass
class TrainConfig:
    """Everything a training run depends on (saved in the checkpoint); the flags of ``railgun train`` are
    generated from these fields (`railgun_policy.settings.add_arguments`)."""

    data: str = setting(help="dataset folder made by `railgun data generate`")
    out: str = setting(help="checkpoint folder (OUT/last, OUT/best, OUT/log.csv)")
    preset: str = setting("small", "U-Net preset: tiny, small, medium, paper")
    base_channels: int | None = setting(None, "override the preset's base channels (first-level width; the levels "
                                              "stay the preset's)", metavar="N")
    feature_set: str | None = setting(None, "feature set (default: railgun_v1)", option="--features")
    epochs: int = setting(4, "passes over the training split")
    batch_size: int = setting(256, "samples per optimizer step (per process under torchrun)")
    lr: float = setting(2e-3, "peak AdamW learning rate (after the warm-up; cosine decay to 0)")
    weight_decay: float = setting(1e-3, "AdamW weight decay")
    warmup_steps: int = setting(200, "optimizer steps of linear learning-rate warm-up")
    grad_clip: float = setting(1.0, "gradient norm clipping")
    bf16: bool = setting(True, "bfloat16 autocast where the device computes it natively (CUDA GPUs with bf16, CPUs "
                               "with AVX-512 BF16 or AMX; elsewhere fp32, as with it off); off: fp32")
    channels_last: bool = setting(True, "channels-last memory format")
    augment: bool = setting(True, "a random symmetry of the square per training sample")
    size_batches: bool = setting(True, "batches of samples of similar map size (less padding on data of mixed "
                                       "sizes; no effect where all maps have one size)")
    workers: int = setting(2, "DataLoader workers")
    val_fraction: float = setting(0.1, "fraction of the maps held out for validation and the rollout check")
    max_steps_per_epoch: int | None = setting(None, "stop each epoch after this many optimizer steps")
    max_maps: int | None = setting(None, "use only the first maps of each split")
    val_batches: int = setting(20, "validation batches per epoch")
    rollout_instances: int = setting(16, "held-out instances of the rollout check per epoch (0: none)")
    rollout_agents: int = setting(32, "agents per rollout-check instance")
    seed: int = setting(0, "seed of the initialisation, the shuffling and the augmentation")
    resume: bool = setting(False, "continue from OUT/last")
    init: str | None = setting(None, "start from this checkpoint's weights ('shipped' / 'shipped-lifelong': a packaged "
                                     "model; a narrower one of the same levels is widened to the preset, computing the same "
                                     "function); ignored on --resume", metavar="CKPT")
    extra_data: tuple[str, ...] = setting((), "on-policy rounds (`railgun data dagger` folders of --data) added to the "
                                              "training split", metavar="DIR")
    anchor: str | None = setting(None, "keep the model's action distributions near this checkpoint's (same feature "
                                       "set; 'shipped': the packaged model): the loss adds --anchor-weight x "
                                       "KL(anchor || model) over agent cells", metavar="CKPT")
    anchor_weight: float = setting(1.0, "weight of the KL term to --anchor")


def _rank() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def init_weights(model: UNet, checkpoint: str | Path, feature_set: str, seed: int = 0) -> None:
    """Start ``model`` from a checkpoint's weights (``"shipped"``: the packaged ones). The checkpoint must have the
    same feature set, levels and inputs, and its map border may differ (borders share all parameters). A checkpoint
    with fewer base channels is widened to the model's (`unet.widen`: the same function, new channels from
    ``seed``)."""
    from .policy import CheckpointError, checkpoint_folder, load_checkpoint

    folder = checkpoint_folder(checkpoint)
    config, state = load_checkpoint(folder)
    if config["feature_set"].get("name") != feature_set:
        raise CheckpointError(f"--init {checkpoint} uses feature set {config['feature_set'].get('name')!r}, "
                              f"this run {feature_set!r}")
    theirs = UNetConfig.from_dict(config["model"])
    ours = model.config
    if (theirs.in_channels, theirs.levels) != (ours.in_channels, ours.levels) or theirs.base_channels > ours.base_channels:
        raise CheckpointError(f"--init {checkpoint} has a U-Net of {theirs.base_channels} base channels, {theirs.levels} "
                              f"levels, {theirs.in_channels} inputs; this run's preset has {ours.base_channels}, "
                              f"{ours.levels}, {ours.in_channels} (a narrower checkpoint of the same levels and "
                              "inputs is widened; nothing else fits)")
    if theirs.base_channels == ours.base_channels:
        model.load_state_dict(state)
        return
    narrow = UNet(replace(ours, base_channels=theirs.base_channels))
    narrow.load_state_dict(state)
    model.load_state_dict(widen(narrow, ours.base_channels, seed=seed).state_dict())
    print(f"railgun train: --init {checkpoint} widened from {theirs.base_channels} to {ours.base_channels} base "
          "channels (the same function; the new channels start from random weights)", file=sys.stderr)


def masked_cross_entropy(logits: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean cross-entropy over agent cells and the number of correct argmax predictions there."""
    ce = F.cross_entropy(logits.float(), target, reduction="none")
    m = mask.float()
    loss = (ce * m).sum() / m.sum().clamp_min(1.0)
    correct = ((logits.argmax(1) == target) & mask).sum()
    return loss, correct


def masked_kl(anchor_logits: torch.Tensor, logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean KL(anchor || model) over agent cells: sum over actions of p_anchor * (log p_anchor - log p_model)."""
    anchor_log_p = F.log_softmax(anchor_logits.float(), dim=1)
    kl = (anchor_log_p.exp() * (anchor_log_p - F.log_softmax(logits.float(), dim=1))).sum(1)
    m = mask.float()
    return (kl * m).sum() / m.sum().clamp_min(1.0)


def load_anchor(checkpoint: str | Path, feature_set: str, device, channels_last: bool) -> UNet:
    """The frozen U-Net of ``--anchor`` (evaluation mode, no gradients); `CheckpointError` if its feature set is
    not the run's (the two networks read the same input tensor)."""
    policy = RailgunPolicy.from_pretrained(checkpoint, device="cpu")
    if policy.feature_set.name != feature_set:
        raise CheckpointError(f"--anchor {checkpoint} uses feature set {policy.feature_set.name!r}, this run "
                              f"{feature_set!r}")
    model = policy.model.to(device).eval().requires_grad_(False)
    return model.to(memory_format=torch.channels_last) if channels_last else model


def load_trainer_state(path: Path, keys: tuple[str, ...] = ("optimizer", "epoch", "step", "best")) -> dict:
    """The optimizer state and counters (``keys``, all required) saved beside ``last/``'s weights.

    Loaded with ``weights_only=True``: tensors, numbers and containers only, so a pickle payload placed in
    the file is refused (`CheckpointError`) instead of being run."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises UnpicklingError / RuntimeError for anything but plain state
        raise CheckpointError(f"{path}: not a trainer state this version can load safely ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else ''})") from exc
    missing = set(keys) - set(state if isinstance(state, dict) else ())
    if missing:
        raise CheckpointError(f"{path}: trainer state lacks {sorted(missing)}")
    return state


def lr_at(step: int, total: int, base: float, warmup: int) -> float:
    """Linear warm-up to ``base`` over ``warmup`` steps, then cosine decay to 0 at ``total``."""
    if step < warmup:
        return base * (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return base * 0.5 * (1.0 + math.cos(math.pi * progress))


def _validation_maps(dataset_root: str, val_fraction: float):
    """A dataset's settings, preset and the map indices `ExpertDataset` holds out for validation (all maps when
    the split leaves none)."""
    import json

    from .data.dataset import split_maps
    from .data.presets import DatasetPreset

    settings = json.loads((Path(dataset_root) / "settings.json").read_text())
    preset = DatasetPreset.from_json(settings["preset"])
    _, val_maps = split_maps(preset.num_maps, val_fraction)
    return settings, preset, (val_maps if len(val_maps) else np.arange(preset.num_maps))


def rollout_check(policy: RailgunPolicy, dataset_root: str, num_instances: int, num_agents: int, seed: int,
                  val_fraction: float = 0.1, progress: bool = False, shield: bool = True) -> dict:
    """CSR and mean SoC of the policy (``shield``: with the default shield, else unshielded, both with their
    default sampling) on fresh instances of held-out (validation) maps under POGEMA's soft collisions;
    ``val_fraction`` must be the training run's, so that the maps are the ones `ExpertDataset` held out.
    ``progress``: a bar over the instances."""
    from tqdm.auto import tqdm

    from railgun_env import Instance, Simulator
    from railgun_env.generators import sample_starts_goals

    from .data.generate import map_for

    settings, preset, val_maps = _validation_maps(dataset_root, val_fraction)
    csr, soc = [], []
    policy.model.eval()
    desc = "rollout check" if shield else "rollout check (unshielded)"
    for k in tqdm(range(num_instances), desc=desc, unit="episode", leave=False, disable=not progress):
        m = int(val_maps[k % len(val_maps)])
        grid = map_for(preset, m, settings["seed"], dataset_root)
        free = int((~grid.obstacles).sum())
        starts, goals = sample_starts_goals(grid, min(num_agents, free // 2), np.random.default_rng([seed, 99, k]))
        sim = Simulator(Instance(grid, starts, goals), max_episode_steps=128)
        episode = policy.episode(shield=True if shield else None, seed=k)
        while not sim.done:
            sim.step(episode.act(sim))
        met = sim.metrics()
        csr.append(met["CSR"])
        soc.append(met["SoC"])
    return {"rollout_CSR": float(np.mean(csr)), "rollout_SoC": float(np.mean(soc))}


def lifelong_rollout_check(policy: RailgunPolicy, dataset_root: str, num_instances: int, num_agents: int, seed: int,
                           val_fraction: float = 0.1, steps: int = 128, progress: bool = False) -> dict:
    """Mean throughput of the shielded policy in lifelong episodes of ``steps`` steps on held-out maps of a
    lifelong dataset (goal streams as the dataset's, `railgun_policy.data.lifelong.lifelong_instance`)."""
    from tqdm.auto import tqdm

    from railgun_env import Simulator

    from .data.generate import map_for, map_kind_of
    from .data.lifelong import lifelong_instance

    settings, preset, val_maps = _validation_maps(dataset_root, val_fraction)
    throughput = []
    policy.model.eval()
    for k in tqdm(range(num_instances), desc="lifelong rollout check", unit="episode", leave=False, disable=not progress):
        m = int(val_maps[k % len(val_maps)])
        grid = map_for(preset, m, settings["seed"], dataset_root)
        free = int((~grid.obstacles).sum())
        inst_seed = int(np.random.SeedSequence([seed, 98, k]).generate_state(1)[0])
        inst = lifelong_instance(grid, map_kind_of(preset, m, settings["seed"]), min(num_agents, free // 2), inst_seed, steps)
        sim = Simulator(inst, on_target="restart", max_episode_steps=steps)
        episode = policy.episode(shield=True, seed=k)
        while not sim.done:
            sim.step(episode.act(sim))
        throughput.append(sim.metrics()["avg_throughput"])
    return {"rollout_throughput": float(np.mean(throughput))}


def train(cfg: TrainConfig, progress: bool = True, plot: bool = False,
          on_epoch_end: Callable[[dict], None] | None = None) -> dict:
    """Run (or resume) training; returns the last epoch's log row. ``progress``: bars for the epoch's steps, the
    validation batches and the rollout check; ``plot``: redraw ``OUT/log.png`` (`training_plot.plot_log`) after
    every epoch. ``on_epoch_end`` (rank 0) is called with each epoch's log row once that epoch's checkpoint and
    log line are written (e.g. to report progress or to stop a run early by raising: ``--resume`` then
    continues after that epoch)."""
    from tqdm.auto import tqdm

    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    if distributed and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    rank, world = _rank()
    device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if torch.cuda.is_available() else "cpu")
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out)

    train_ds = ExpertDataset(cfg.data, "train", cfg.feature_set, augment=cfg.augment, val_fraction=cfg.val_fraction,
                             extra_roots=cfg.extra_data,
                             seed=cfg.seed, max_maps=cfg.max_maps)
    val_ds = ExpertDataset(cfg.data, "val", cfg.feature_set, augment=False, val_fraction=cfg.val_fraction,
                           max_maps=cfg.max_maps)
    if len(train_ds) == 0:
        raise DatasetError(f"{cfg.data}: the training maps hold no solved instance (no sample to train on); "
                           "generate the data with a larger expert budget")
    fs = train_ds.feature_set
    lifelong_data = train_ds.manifest.get("expert", {}).get("algo") in LIFELONG_TEACHERS
    if len(val_ds) == 0 and rank == 0:
        print(f"railgun train: no validation maps (the split is by map, and {cfg.data} has "
              f"{len(train_ds.manifest['shards'])}): val_acc is not measured and OUT/best is the last epoch",
              file=sys.stderr)
    width = {} if cfg.base_channels is None else {"base_channels": cfg.base_channels}
    model = UNet(UNetConfig.preset(cfg.preset, in_channels=fs.num_channels, obstacle_channel=fs.obstacle_channel,
                                   **width)).to(device)
    if cfg.channels_last:
        model = model.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, betas=(0.9, 0.999), weight_decay=cfg.weight_decay)
    start_epoch, step, best = 0, 0, -1.0
    if cfg.init is not None and not (cfg.resume and (out / "last" / "trainer.pt").exists()):
        init_weights(model, cfg.init, fs.name, seed=cfg.seed)
    if cfg.resume and (out / "last" / "trainer.pt").exists():
        policy = RailgunPolicy.from_pretrained(out / "last", device="cpu")
        model.load_state_dict(policy.model.state_dict())
        state = load_trainer_state(out / "last" / "trainer.pt")
        opt.load_state_dict(state["optimizer"])
        start_epoch, step, best = state["epoch"] + 1, state["step"], state["best"]
    ddp_model = torch.nn.parallel.DistributedDataParallel(model) if distributed else model
    anchor = None if cfg.anchor is None else load_anchor(cfg.anchor, fs.name, device, cfg.channels_last)

    drop_last = len(train_ds) >= cfg.batch_size * world
    extents = train_ds.sample_extents()
    if cfg.size_batches and len(np.unique(extents)) > 1:
        sampler = SizeBatchSampler(extents, cfg.batch_size, cfg.seed, drop_last, rank=rank, world=world)
        loader = DataLoader(train_ds, batch_sampler=sampler, num_workers=cfg.workers, persistent_workers=False)
    else:
        sampler = (DistributedSampler(train_ds, world, rank, shuffle=True, seed=cfg.seed) if distributed
                   else RandomSampler(train_ds, generator=torch.Generator().manual_seed(cfg.seed)))
        loader = DataLoader(train_ds, batch_size=cfg.batch_size, sampler=sampler, num_workers=cfg.workers,
                            drop_last=drop_last, persistent_workers=False)
    val_loader = DataLoader(val_ds, batch_size=cfg.batch_size, shuffle=False, num_workers=0)
    steps_per_epoch = len(loader) if cfg.max_steps_per_epoch is None else min(len(loader), cfg.max_steps_per_epoch)
    total_steps = steps_per_epoch * cfg.epochs
    use_bf16 = cfg.bf16 and native_bf16(device)
    if cfg.bf16 and not use_bf16 and rank == 0:
        print(f"railgun train: {device.type} has no native bfloat16 (emulated it was about 14x slower than fp32 on "
              "an AVX2-only CPU): training in fp32", file=sys.stderr)
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_bf16)
    row: dict = {}
    for epoch in range(start_epoch, cfg.epochs):
        if isinstance(sampler, (SizeBatchSampler, DistributedSampler)):
            sampler.set_epoch(epoch)
        else:
            sampler.generator.manual_seed(cfg.seed + epoch)
        train_ds.set_epoch(epoch)
        ddp_model.train()
        t0, seen, loss_sum, kl_sum, correct_sum, cells_sum = time.perf_counter(), 0, 0.0, 0.0, 0, 0
        bar = tqdm(total=steps_per_epoch, desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress or rank != 0)
        for i, (x, y, m) in enumerate(loader):
            if i >= steps_per_epoch:
                break
            x, y, m = x.to(device), y.to(device), m.to(device)
            if cfg.channels_last:
                x = x.contiguous(memory_format=torch.channels_last)
            for g in opt.param_groups:
                g["lr"] = lr_at(step, total_steps, cfg.lr, cfg.warmup_steps)
            with autocast:
                logits = ddp_model(x)
            loss, correct = masked_cross_entropy(logits, y, m)
            objective = loss
            if anchor is not None:
                with torch.no_grad(), autocast:
                    anchor_logits = anchor(x)
                kl = masked_kl(anchor_logits, logits, m)
                objective = loss + cfg.anchor_weight * kl
                kl_sum += kl.item() * x.shape[0]
            opt.zero_grad(set_to_none=True)
            objective.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            step += 1
            seen += x.shape[0]
            loss_sum += loss.item() * x.shape[0]
            correct_sum += int(correct)
            cells_sum += int(m.sum())
            bar.update(1)
            bar.set_postfix(loss=f"{loss.item():.3f}", acc=f"{correct_sum / max(cells_sum, 1):.3f}")
        bar.close()
        train_time = time.perf_counter() - t0
        if rank == 0:
            val = evaluate(model, val_loader, device, cfg.val_batches, autocast, progress=progress, anchor=anchor)
            policy = RailgunPolicy(model, fs.name, device, meta={"preset": cfg.preset})
            roll = {}
            if cfg.rollout_instances:
                roll = rollout_check(policy, cfg.data, cfg.rollout_instances, cfg.rollout_agents, cfg.seed,
                                     cfg.val_fraction, progress=progress)
                bare = rollout_check(policy, cfg.data, cfg.rollout_instances, cfg.rollout_agents, cfg.seed,
                                     cfg.val_fraction, progress=progress, shield=False)
                roll |= {f"{k}_unshielded": v for k, v in bare.items()}
                if lifelong_data:
                    roll |= lifelong_rollout_check(policy, cfg.data, cfg.rollout_instances, cfg.rollout_agents, cfg.seed,
                                                   cfg.val_fraction, progress=progress)
            row = {"epoch": epoch + 1, "step": step, "train_loss": loss_sum / max(seen, 1),
                   "train_acc": correct_sum / max(cells_sum, 1),
                   **({} if anchor is None else {"train_anchor_kl": kl_sum / max(seen, 1)}), **val, **roll,
                   "samples_per_s": seen * world / max(train_time, 1e-9), "epoch_seconds": train_time}
            meta = {"preset": cfg.preset, "train": asdict(cfg), "metrics": row}
            policy.save(out / "last", extra=meta)
            trainer = {"optimizer": opt.state_dict(), "epoch": epoch, "step": step, "best": max(best, val["val_acc"])}
            atomic_write(out / "last" / "trainer.pt", lambda tmp: torch.save(trainer, tmp))
            if val["val_acc"] > best or len(val_ds) == 0:
                best = val["val_acc"]
                policy.save(out / "best", extra=meta)
            _append_csv(out / "log.csv", row)
            if plot:
                from .training_plot import plot_log

                plot_log(out / "log.csv", out / "log.png")
            model.train()
            if on_epoch_end is not None:
                on_epoch_end(row)
        if distributed:
            dist.barrier()
    if distributed:
        dist.destroy_process_group()
    return row


@torch.no_grad()
def evaluate(model: UNet, loader: DataLoader, device, max_batches: int, autocast, progress: bool = False,
             anchor: UNet | None = None) -> dict:
    """Validation loss and accuracy over agent cells (the first ``max_batches`` batches; ``progress``: a bar); with
    ``anchor`` also the mean KL(anchor || model) there (``val_anchor_kl``)."""
    from tqdm.auto import tqdm

    model.eval()
    loss_sum, kl_sum, correct, cells, n = 0.0, 0.0, 0, 0, 0
    batches = itertools.islice(loader, max_batches)
    for x, y, m in tqdm(batches, total=min(len(loader), max_batches), desc="validation", unit="batch", leave=False,
                        disable=not progress):
        x, y, m = x.to(device), y.to(device), m.to(device)
        with autocast:
            logits = model(x)
            anchor_logits = None if anchor is None else anchor(x)
        loss, c = masked_cross_entropy(logits, y, m)
        if anchor is not None:
            kl_sum += float(masked_kl(anchor_logits, logits, m)) * x.shape[0]
        loss_sum += float(loss) * x.shape[0]
        n += x.shape[0]
        correct += int(c)
        cells += int(m.sum())
    row = {"val_loss": loss_sum / max(n, 1), "val_acc": correct / max(cells, 1)}
    return row if anchor is None else row | {"val_anchor_kl": kl_sum / max(n, 1)}


def _append_csv(path: Path, row: dict) -> None:
    """Append ``row``; a log begun with other columns (an older run resumed) keeps its header."""
    new = not path.exists()
    fields = list(row)
    if not new:
        with open(path, newline="") as f:
            fields = next(csv.reader(f), fields)
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, restval="", extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow(row)


# ------------------------------------------------------------------------------------------ command line


def add_arguments(ap) -> None:
    """Arguments of ``railgun train``: the `TrainConfig` fields', ``--plot`` and ``--no-progress``."""
    add_settings_arguments(ap, TrainConfig)
    ap.add_argument("--plot", action="store_true", help="redraw OUT/log.png (loss and accuracy) after every epoch")
    ap.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bars")


def main(args) -> int:
    """``railgun train``."""
    row = train(from_arguments(TrainConfig, args), progress=args.progress, plot=args.plot)
    if row:
        print(", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
    return 0


if __name__ == "__main__":  # torchrun -m railgun_policy.train ...
    import argparse

    _ap = argparse.ArgumentParser(prog="railgun train", description=__doc__,
                                  formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(_ap)
    raise SystemExit(main(_ap.parse_args()))
