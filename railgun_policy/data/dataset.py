"""Torch dataset over expert shards: one sample per (instance, timestep), features built on the fly.

At construction every solved trajectory's per-step neighbour costs ``(T, N, 5)`` (cost-to-go at each
agent's cell and after each of its four moves) are computed once from BFS fields and kept as int16, so
a sample needs no BFS: ``__getitem__`` rebuilds the state at step t, builds the feature map, and
returns ``(features (C, H, W) float32, target (H, W) int64, mask (H, W) bool)``: the expert's action at
every agent's cell and where agents stand. With ``augment=True`` one of the 8 symmetries of the square
is applied (labels remapped), drawn from ``(seed, epoch, index)`` so runs are reproducible; call
`set_epoch` each epoch. The symmetry is applied to the state (map, cells, move costs, the expert's action)
before the features are built, and a DataLoader batch is built in one vectorized pass (``__getitems__``,
`FeatureSet.build_flat`): 6,800-8,800 samples/s with 2 workers on the `paper` data, against 4,500 for one
sample at a time with rotated feature maps (`benchmarks/data.py`, this 2-core machine). The train/validation
split is by map: no map is in both.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from railgun_env.distance import UNREACHABLE, distance_fields
from railgun_env.grid import MOVES

from ..features import NUM_SYMMETRIES, TRANSFORMED_ACTION, get_feature_set, transform_grid, transform_positions
from .generate import DAGGER_FORMAT, MANIFEST_FILE, DatasetError
from .shards import Shard

_BLOCKED = np.int16(-1)
_MASK64 = (1 << 64) - 1


def symmetry_of(seed: int, epoch: int, index: int) -> int:
    """The augmentation symmetry (0..7) of a sample: a splitmix64 hash of ``(seed, epoch, index)`` (far cheaper
    than a ``numpy.random.default_rng`` per sample)."""
    x = (int(seed) * 0x9E3779B97F4A7C15 + int(epoch) * 0xD1B54A32D192ED03 + int(index) * 0x8CB92BA72F3D8DD7
         + 0x2545F4914F6CDD1D) & _MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK64
    return (x ^ (x >> 31)) % NUM_SYMMETRIES


def split_maps(num_maps: int, val_fraction: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic split of map indices into (train, validation); at least one map each when possible."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    perm = np.random.default_rng([seed, 7]).permutation(num_maps)
    n_val = int(round(num_maps * val_fraction))
    if val_fraction > 0 and num_maps > 1:
        n_val = min(max(n_val, 1), num_maps - 1)
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def step_costs(obstacles: np.ndarray, positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Neighbour costs of every agent at every step: ``positions (S, N, 2)`` -> ``(S, N, 5)`` int16,
    -1 for moves off the map or into obstacles (distances must fit int16)."""
    h, w = obstacles.shape
    fields = distance_fields(obstacles, goals)  # (N, H, W)
    rr = positions[..., 0, None] + MOVES[:, 0]  # (S, N, 5)
    cc = positions[..., 1, None] + MOVES[:, 1]
    inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    agent = np.broadcast_to(np.arange(goals.shape[0])[None, :, None], rr.shape)
    vals = fields[agent, np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)]
    blocked = ~inside | (vals >= UNREACHABLE)
    if vals[~blocked].size and vals[~blocked].max() > np.iinfo(np.int16).max:
        raise DatasetError("distances exceed int16; maps this large are not supported by the dataset loader")
    out = vals.astype(np.int16)
    out[blocked] = _BLOCKED
    return out


@dataclass
class _Episode:
    map_index: int
    obstacles: np.ndarray
    positions: np.ndarray  # (T+1, N, 2) int16
    goals: np.ndarray  # (N, 2)
    actions: np.ndarray  # (T, N) uint8
    costs: np.ndarray  # (T, N, 5) int16


class ExpertDataset(Dataset):
    """Samples of an expert dataset folder (made by ``railgun data generate``).

    Args:
        root: the dataset folder (with ``manifest.json``).
        split: ``"train"``, ``"val"`` or ``"all"``; maps are split by `split_maps`.
        feature_set: feature set name (default: the project default).
        augment: apply a random symmetry of the square per sample.
        val_fraction, split_seed: the map split.
        seed: the augmentation stream.
        max_maps: use only the first maps of the split (quick experiments).
        extra_roots: on-policy rounds (``railgun data dagger`` folders made from ``root``) whose samples join
            the ``"train"`` and ``"all"`` splits; they hold training maps only, so ``"val"`` stays unchanged.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        feature_set: str | None = None,
        augment: bool = False,
        val_fraction: float = 0.1,
        split_seed: int = 0,
        seed: int = 0,
        max_maps: int | None = None,
        extra_roots: tuple[str | Path, ...] | list[str | Path] = (),
    ) -> None:
        self.root = Path(root)
        manifest_path = self.root / MANIFEST_FILE
        if not manifest_path.exists():
            raise DatasetError(f"{self.root} has no {MANIFEST_FILE}: not a dataset, or its generation has not finished")
        self.manifest = json.loads(manifest_path.read_text())
        shards = self.manifest["shards"]
        train, val = split_maps(len(shards), val_fraction, split_seed)
        chosen = {"train": train, "val": val, "all": np.arange(len(shards))}.get(split)
        if chosen is None:
            raise ValueError(f"split must be 'train', 'val' or 'all', got {split!r}")
        if max_maps is not None:
            chosen = chosen[:max_maps]
        self.map_indices = [int(m) for m in chosen]
        self.feature_set = get_feature_set(feature_set)
        self.augment = augment
        self.seed = seed
        self.epoch = 0
        self.episodes: list[_Episode] = []
        sources = [(m, self.root / shards[m]) for m in self.map_indices]
        if split in ("train", "all"):
            train_set = set(int(m) for m in train)
            for extra in extra_roots:
                sources += self._extra_shards(Path(extra), len(shards), val_fraction, split_seed, train_set)
        for m, path in sources:
            shard = Shard.load(path)
            obs = shard.grid.obstacles
            for traj in shard.trajectories:
                if not traj.solved or traj.horizon == 0:
                    continue
                pos = traj.positions()
                self.episodes.append(_Episode(m, obs, pos.astype(np.int16), traj.goals, traj.actions,
                                              step_costs(obs, pos[:-1], traj.goals)))
        lengths = np.array([e.actions.shape[0] for e in self.episodes], dtype=np.int64)
        self._offsets = np.concatenate([[0], np.cumsum(lengths)])

    def _extra_shards(self, extra: Path, num_maps: int, val_fraction: float, split_seed: int,
                      train_set: set[int]) -> list[tuple[int, Path]]:
        """``(map index, shard path)`` of an on-policy round made from this dataset with the same split."""
        path = extra / MANIFEST_FILE
        if not path.exists():
            raise DatasetError(f"{extra} has no {MANIFEST_FILE}: not a finished `railgun data dagger` round")
        man = json.loads(path.read_text())
        if man.get("format") != DAGGER_FORMAT:
            raise DatasetError(f"{extra}: format {man.get('format')!r}, expected an on-policy round ({DAGGER_FORMAT!r})")
        source_preset = json.loads((self.root / "settings.json").read_text())["preset"]
        if man["source"]["preset"] != source_preset or man["split"] != {"val_fraction": val_fraction, "split_seed": split_seed}:
            raise DatasetError(f"{extra} was made from another dataset or split than {self.root}")
        if not set(man["map_indices"]) <= train_set:
            raise DatasetError(f"{extra} holds states of validation maps")
        return [(int(m), extra / name) for m, name in zip(man["map_indices"], man["shards"])]

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def sample_extents(self) -> np.ndarray:
        """``(len(self),)`` int64: each sample's map extent, ``max(height, width)`` (a symmetry keeps it)."""
        extents = np.array([max(e.obstacles.shape) for e in self.episodes], dtype=np.int64)
        return np.repeat(extents, np.diff(self._offsets))

    def set_epoch(self, epoch: int) -> None:
        """Change the augmentation draw (call once per epoch, before iterating)."""
        self.epoch = int(epoch)

    def locate(self, index: int) -> tuple[int, int]:
        """``(episode, timestep)`` of a sample index."""
        if not 0 <= index < len(self):
            raise IndexError(f"sample {index} out of range (dataset has {len(self)})")
        e = int(np.searchsorted(self._offsets, index, side="right") - 1)
        return e, int(index - self._offsets[e])

    def __getitem__(self, index: int):
        feats, target, mask = self._build([index], self.augment)
        return torch.from_numpy(feats[0]), torch.from_numpy(target[0]), torch.from_numpy(mask[0])

    def __getitems__(self, indices: list[int]) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """A DataLoader batch in one vectorized feature build (the DataLoader calls this instead of
        ``__getitem__`` per index); the same samples as ``[self[i] for i in indices]``."""
        keys = self._keys(indices, self.augment)
        shapes = [self.episodes[e].obstacles.shape if sym % 2 == 0 else self.episodes[e].obstacles.shape[::-1]
                  for e, _, sym in keys]
        if len(set(shapes)) == 1:
            feats, target, mask = (torch.from_numpy(a) for a in self._build_keys(keys))
            return [(feats[b], target[b], mask[b]) for b in range(len(keys))]
        # maps of different sizes (or a non-square map under rotations): one build per size, then each sample
        # padded at the bottom and right to the batch's largest size exactly as the U-Net pads its input
        # (zeros, the obstacle channel 1; no target there), so a padded sample is what the U-Net sees anyway
        hmax, wmax = max(h for h, _ in shapes), max(w for _, w in shapes)
        k_obs = self.feature_set.obstacle_channel
        out: list = [None] * len(keys)
        for shape in sorted(set(shapes)):
            rows = [b for b, sh in enumerate(shapes) if sh == shape]
            feats, target, mask = self._build_keys([keys[b] for b in rows])
            h, w = shape
            for j, b in enumerate(rows):
                f = np.zeros((feats.shape[1], hmax, wmax), dtype=feats.dtype)
                f[k_obs] = 1.0
                f[:, :h, :w] = feats[j]
                t = np.zeros((hmax, wmax), dtype=target.dtype)
                t[:h, :w] = target[j]
                m = np.zeros((hmax, wmax), dtype=bool)
                m[:h, :w] = mask[j]
                out[b] = (torch.from_numpy(f), torch.from_numpy(t), torch.from_numpy(m))
        return out

    def _keys(self, indices, augment: bool) -> list[tuple[int, int, int]]:
        """``(episode, timestep, symmetry)`` of each sample index."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            bad = int(idx[(idx < 0) | (idx >= len(self))][0])
            raise IndexError(f"sample {bad} out of range (dataset has {len(self)})")
        ep = np.searchsorted(self._offsets, idx, side="right") - 1
        t = idx - self._offsets[ep]
        syms = [symmetry_of(self.seed, self.epoch, i) if augment else 0 for i in idx.tolist()]
        return list(zip(ep.tolist(), t.tolist(), syms))

    def _build(self, indices, augment: bool):
        return self._build_keys(self._keys(indices, augment))

    def _build_keys(self, keys) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Features ``(B, C, H, W)``, targets ``(B, H, W)`` and masks of same-sized samples: each symmetry is
        applied to the state (map, cells, the four move costs, the expert's action) before one batched build,
        so no feature map is rotated."""
        obstacles, pos, goals, costs, actions, batch, syms = [], [], [], [], [], [], []
        for b, (e, t, sym) in enumerate(keys):
            ep = self.episodes[e]
            obstacles.append(transform_grid(ep.obstacles, sym))
            pos.append(ep.positions[t])
            goals.append(ep.goals)
            costs.append(ep.costs[t])
            actions.append(ep.actions[t])
            batch.append(np.full(ep.goals.shape[0], b, dtype=np.int64))
            syms.append(np.full(ep.goals.shape[0], sym, dtype=np.int64))
        obs = np.stack(obstacles)
        origin = np.array([self.episodes[e].obstacles.shape for e, _, _ in keys], dtype=np.int64)  # (B, 2)
        bi, sym = np.concatenate(batch), np.concatenate(syms)
        p = np.concatenate(pos).astype(np.int64)
        g = np.concatenate(goals).astype(np.int64)
        c = np.concatenate(costs).astype(np.int64)
        a = np.concatenate(actions).astype(np.int64)
        counts = np.bincount(bi, minlength=len(keys))
        index = np.arange(bi.size) - np.concatenate([[0], np.cumsum(counts)[:-1]])[bi]
        if sym.any():
            # (a batch of one transformed size can mix an H x W map with a W x H one turned by 90 degrees)
            oh, ow = origin[bi, 0], origin[bi, 1]
            for s, h0, w0 in np.unique(np.stack([sym, oh, ow], axis=1)[sym > 0], axis=0).tolist():
                sel = (sym == s) & (oh == h0) & (ow == w0)
                p[sel] = transform_positions(p[sel], h0, w0, s)
                g[sel] = transform_positions(g[sel], h0, w0, s)
            perm = TRANSFORMED_ACTION[sym]  # (K, 5): the action that plays the role of action a
            moved = np.empty_like(c)
            moved[np.arange(c.shape[0])[:, None], perm] = c
            c, a = moved, perm[np.arange(a.size), a]
        c[c < 0] = UNREACHABLE
        feats = self.feature_set.build_flat(obs, bi, p, g, c, index, counts[bi])
        nb, h, w = obs.shape
        target = np.zeros((nb, h, w), dtype=np.int64)
        mask = np.zeros((nb, h, w), dtype=bool)
        target[bi, p[:, 0], p[:, 1]] = a
        mask[bi, p[:, 0], p[:, 1]] = True
        return feats, target, mask


class SizeBatchSampler(torch.utils.data.Sampler):
    """Batches of samples of similar map size, for data of mixed sizes (``mix``): a batch is padded to its largest
    map, so random batches of maps 16-64 cells a side pay for 64x64 nearly every step.

    Each epoch (`set_epoch`) the sample indices are shuffled, cut into pools of ``pool`` batches, each pool sorted
    by map extent (`ExpertDataset.sample_extents`) and cut into batches, and the batches shuffled. Every sample
    appears once per epoch (``drop_last``: the pools' incomplete last batches are left out); with ``world`` > 1
    processes rank ``rank`` takes every ``world``-th batch, and the epoch's last batches beyond a multiple of
    ``world`` are left out so that every rank takes as many steps (DDP waits for all). Reproducible for
    ``(seed, epoch)``."""

    def __init__(self, extents: np.ndarray, batch_size: int, seed: int = 0, drop_last: bool = False, pool: int = 32,
                 rank: int = 0, world: int = 1) -> None:
        if batch_size < 1 or pool < 1:
            raise ValueError(f"batch_size and pool must be >= 1, got {batch_size} and {pool}")
        self.extents = np.asarray(extents, dtype=np.int64)
        self.batch_size, self.seed, self.drop_last, self.pool = int(batch_size), int(seed), drop_last, int(pool)
        self.rank, self.world = int(rank), int(world)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def batches(self) -> list[np.ndarray]:
        """This epoch's batches (all ranks'), in order."""
        rng = np.random.default_rng([self.seed, self.epoch, 0x5A5A])
        order = rng.permutation(len(self.extents))
        span = self.batch_size * self.pool
        out: list[np.ndarray] = []
        for start in range(0, len(order), span):
            chunk = order[start:start + span]
            chunk = chunk[np.argsort(self.extents[chunk], kind="stable")]
            for b in range(0, len(chunk), self.batch_size):
                batch = chunk[b:b + self.batch_size]
                if len(batch) == self.batch_size or not self.drop_last:
                    out.append(batch)
        return [out[i] for i in rng.permutation(len(out))]

    def __iter__(self):
        batches = self.batches()
        for batch in batches[self.rank:len(batches) - len(batches) % self.world:self.world]:
            yield batch.tolist()

    def __len__(self) -> int:
        full, rest = divmod(len(self.extents), self.batch_size * self.pool)
        last = rest // self.batch_size + (0 if self.drop_last or rest % self.batch_size == 0 else 1)
        return (full * self.pool + last) // self.world
