"""Compact on-disk storage of expert trajectories.

One shard holds the instances of one map: the map as packed bits, and per instance the starts, goals
and the expert's actions as small integer arrays (positions are rebuilt from starts + actions; no
feature tensor is ever stored). Shards are ``.npz`` files written to a temporary name and renamed, so a
shard on disk is always complete.

Arrays of a shard (``I`` instances, ``sum N`` agents over instances, ``sum T*N`` actions):

``format``        the string ``FORMAT``
``height, width`` map size
``obstacles``     ``np.packbits`` of the ``(H*W)`` obstacle mask
``num_agents``    ``(I,)`` int32
``horizon``       ``(I,)`` int32, number of timesteps of the solution (0 for failures)
``status``        ``(I,)`` int8, 1 solved, 0 not solved (failures are kept, not dropped), 2 a partial expert
                  trajectory: the expert's actions from a state, not to the goals (lifelong labels)
``soc``           ``(I,)`` int32, sum of costs of the stored solution (-1 for failures)
``lower_bound``   ``(I,)`` int32, sum of start-goal distances
``solve_time``    ``(I,)`` float32 seconds
``seed``          ``(I,)`` int64, the instance seed
``starts, goals`` ``(sum N, 2)`` uint16 (row, col)
``actions``       ``(sum T*N,)`` uint8: instance ``i``'s ``(T_i, N_i)`` action array, row-major
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from railgun_env.files import atomic_write
from railgun_env.grid import MOVES, Grid

FORMAT = "railgun-shard-v1"


class ShardError(ValueError):
    """A shard file that is missing, truncated, corrupt or of another format."""


@dataclass
class Trajectory:
    """One expert solution: ``actions`` ``(T, N)`` uint8; ``positions()`` rebuilds ``(T+1, N, 2)``.
    ``partial``: the expert's first actions from a state (a lifelong label), which need not end on the goals."""

    starts: np.ndarray
    goals: np.ndarray
    actions: np.ndarray
    solved: bool
    soc: int
    lower_bound: int
    solve_time: float
    seed: int
    partial: bool = False

    @property
    def num_agents(self) -> int:
        return int(self.starts.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.actions.shape[0])

    def positions(self) -> np.ndarray:
        """``(T+1, N, 2)`` int64 positions: starts, then after each step."""
        steps = MOVES[self.actions.astype(np.int64)]  # (T, N, 2)
        out = np.empty((self.horizon + 1, self.num_agents, 2), dtype=np.int64)
        out[0] = self.starts
        np.cumsum(steps, axis=0, out=out[1:])
        out[1:] += self.starts
        return out


@dataclass
class Shard:
    """All trajectories of one map."""

    grid: Grid
    trajectories: list[Trajectory]

    def save(self, path: str | Path) -> int:
        """Write atomically (temporary file, then rename); returns the file size in bytes."""
        path = Path(path)
        trajs = self.trajectories
        arrays = {
            "format": np.array(FORMAT),
            "height": np.array(self.grid.height, dtype=np.int32),
            "width": np.array(self.grid.width, dtype=np.int32),
            "obstacles": np.packbits(self.grid.obstacles.ravel()),
            "num_agents": np.array([t.num_agents for t in trajs], dtype=np.int32),
            "horizon": np.array([t.horizon for t in trajs], dtype=np.int32),
            "status": np.array([2 if t.partial else int(t.solved) for t in trajs], dtype=np.int8),
            "soc": np.array([t.soc for t in trajs], dtype=np.int32),
            "lower_bound": np.array([t.lower_bound for t in trajs], dtype=np.int32),
            "solve_time": np.array([t.solve_time for t in trajs], dtype=np.float32),
            "seed": np.array([t.seed for t in trajs], dtype=np.int64),
            "starts": _concat([t.starts for t in trajs], (0, 2), np.uint16),
            "goals": _concat([t.goals for t in trajs], (0, 2), np.uint16),
            "actions": _concat([t.actions.ravel() for t in trajs], (0,), np.uint8),
        }
        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:  # a file object: savez would add ".npz" to a name
                np.savez_compressed(f, **arrays)

        atomic_write(path, write)
        return path.stat().st_size

    @classmethod
    def load(cls, path: str | Path) -> "Shard":
        """Read a shard; raise `ShardError` naming the file if it is missing, unreadable, corrupt or
        inconsistent (whatever the decoder raises: a damaged file can fail in zlib, in the ``.npy`` header
        parser or in numpy), including trajectories whose rebuilt paths leave the map or cross obstacles."""
        path = Path(path)
        if not path.is_file():
            raise ShardError(f"shard not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
            return cls._from_arrays(path, data)
        except ShardError:
            raise
        except Exception as exc:  # numpy's zip and npy readers fail in many types: zlib.error, BadZipFile, ValueError
            detail = str(exc).splitlines()[0] if str(exc) else ""
            raise ShardError(f"corrupt shard {path}: {type(exc).__name__}: {detail}") from exc

    @classmethod
    def _from_arrays(cls, path: Path, data: dict[str, np.ndarray]) -> "Shard":
        def bad(problem: str) -> ShardError:
            return ShardError(f"corrupt shard {path}: {problem}")

        missing = [k for k in _ARRAY_KINDS if k not in data]
        if missing:
            raise bad(f"missing array {missing[0]!r}")
        for key, (ndim, kinds) in _ARRAY_KINDS.items():
            arr = data[key]
            if arr.ndim != ndim or arr.dtype.kind not in kinds:
                raise bad(f"array {key!r} has shape {arr.shape} and dtype {arr.dtype}")
        if str(data["format"]) != FORMAT:
            raise ShardError(f"shard {path} has format {str(data['format'])!r}, expected {FORMAT!r}")
        h, w = int(data["height"]), int(data["width"])
        if not (1 <= h <= _MAX_SIDE and 1 <= w <= _MAX_SIDE):
            raise bad(f"map size {h}x{w}")
        bits = np.unpackbits(data["obstacles"])
        if bits.size < h * w:
            raise bad(f"obstacle bits hold {bits.size} cells, map is {h}x{w}")
        grid = Grid(bits[: h * w].reshape(h, w).astype(bool), name=path.stem)
        n, horizon = data["num_agents"].astype(np.int64), data["horizon"].astype(np.int64)
        for key in _PER_INSTANCE:
            if data[key].shape != n.shape:
                raise bad(f"{n.size} instances in 'num_agents', {data[key].shape[0]} in {key!r}")
        if (n < 1).any() or (horizon < 0).any():
            raise bad("agent counts below 1 or negative horizons")
        if not np.isin(data["status"], (0, 1, 2)).all():
            raise bad("status values other than 0, 1 and 2")
        if data["starts"].shape[0] != n.sum() or data["goals"].shape[0] != n.sum():
            raise bad(f"{n.sum()} agents declared, {data['starts'].shape[0]} starts stored")
        if data["actions"].shape[0] != (n * horizon).sum():
            raise bad(f"{(n * horizon).sum()} actions declared, {data['actions'].shape[0]} stored")
        if data["actions"].size and data["actions"].max() > 4:
            raise bad("action values above 4")
        agent_off = np.concatenate([[0], np.cumsum(n)])
        act_off = np.concatenate([[0], np.cumsum(n * horizon)])
        trajs = []
        for i in range(len(n)):
            a, b = agent_off[i], agent_off[i + 1]
            traj = Trajectory(
                starts=data["starts"][a:b].astype(np.int64),
                goals=data["goals"][a:b].astype(np.int64),
                actions=data["actions"][act_off[i]:act_off[i + 1]].reshape(horizon[i], n[i]),
                solved=bool(data["status"][i]),
                partial=bool(data["status"][i] == 2),
                soc=int(data["soc"][i]),
                lower_bound=int(data["lower_bound"][i]),
                solve_time=float(data["solve_time"][i]),
                seed=int(data["seed"][i]),
            )
            problem = _path_problem(grid, traj)
            if problem:
                raise bad(f"instance {i} (seed {traj.seed}): {problem}")
            trajs.append(traj)
        return cls(grid, trajs)


# name -> (ndim, dtype kinds) of every array of a shard
_ARRAY_KINDS = {
    "format": (0, "U"), "height": (0, "iu"), "width": (0, "iu"), "obstacles": (1, "u"),
    "num_agents": (1, "iu"), "horizon": (1, "iu"), "status": (1, "iub"), "soc": (1, "iu"),
    "lower_bound": (1, "iu"), "solve_time": (1, "f"), "seed": (1, "iu"),
    "starts": (2, "u"), "goals": (2, "u"), "actions": (1, "u"),
}
_PER_INSTANCE = ("horizon", "status", "soc", "lower_bound", "solve_time", "seed")
_MAX_SIDE = 1 << 16  # cells are stored as uint16


def _path_problem(grid: Grid, traj: Trajectory) -> str | None:
    """What is wrong with a stored trajectory's cells, or None: starts and goals must be free cells of the
    map, every rebuilt position too, and a solved (not partial) trajectory must end on its goals."""
    if traj.starts.shape[1:] != (2,) or traj.goals.shape != traj.starts.shape:
        return "starts or goals are not (row, col) pairs"
    for what, cells in (("start", traj.starts), ("goal", traj.goals)):
        free = grid.is_free(cells)
        if not free.all():
            j = int(np.flatnonzero(~free)[0])
            return f"{what} of agent {j} at {cells[j].tolist()} is outside the {grid.height}x{grid.width} map or on an obstacle"
    if traj.horizon:
        pos = traj.positions()
        free = grid.is_free(pos)
        if not free.all():
            t, j = (int(v) for v in np.argwhere(~free)[0])
            return f"agent {j}'s path leaves the free cells at step {t} ({pos[t, j].tolist()})"
        if traj.solved and not traj.partial and not np.array_equal(pos[-1], traj.goals):
            j = int(np.flatnonzero((pos[-1] != traj.goals).any(axis=1))[0])
            return f"solved, but agent {j} ends at {pos[-1, j].tolist()}, not its goal {traj.goals[j].tolist()}"
    return None


def _concat(parts: list[np.ndarray], empty_shape: tuple, dtype) -> np.ndarray:
    if not parts:
        return np.zeros(empty_shape, dtype=dtype)
    return np.concatenate([np.asarray(p).astype(dtype) for p in parts])
