"""Vectorized observation builders shared by the environments and the baselines.

Distances come from the grid's `railgun_env.distance.DistanceStore` (one compact field per distinct goal, no
per-agent map array).
- `FovBuilder`: the PettingZoo per-agent local observation, ``(N, 4, 2r+1, 2r+1)`` float32, built for
  all agents by one numba kernel.
- `MapBuilder`: the Gymnasium centralized map observation, ``(4, H, W)`` float32, updated in place
  with numpy fancy indexing at the agents' and goals' cells only.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from gymnasium import spaces

from ..distance import UNREACHABLE, DistanceStore, _walk_distance, code_at, distance_store

FOV_CHANNELS = ("obstacles", "agents", "goal", "cost_to_go")
"""Channels of the PettingZoo field-of-view observation, in order."""

MAP_CHANNELS = ("obstacles", "agents", "goals", "cost_to_go")
"""Channels of the Gymnasium map observation, in order."""


class DescribedBox(spaces.Box):
    """A ``gymnasium.spaces.Box`` whose repr states its per-element bounds in words (``bounds``) instead of
    printing every element of ``low`` and ``high``; in every other respect a plain Box."""

    def __init__(self, low: np.ndarray, high: np.ndarray, dtype, bounds: str, seed=None) -> None:
        super().__init__(low, high, dtype=dtype, seed=seed)
        self.bounds = bounds

    def __repr__(self) -> str:
        return f"Box({self.bounds}, {self.shape}, {self.dtype})"


def cell_space(num_agents: int, height: int, width: int) -> DescribedBox:
    """``(N, 2)`` int64 ``(row, col)`` cells of a ``height x width`` grid."""
    high = np.tile(np.array([[height - 1, width - 1]], dtype=np.int64), (num_agents, 1))
    return DescribedBox(np.zeros((num_agents, 2), dtype=np.int64), high, np.int64,
                        f"row 0..{height - 1}, col 0..{width - 1}")


def fov_space(radius: int) -> DescribedBox:
    """The ``(4, 2r+1, 2r+1)`` float32 field of view (`FOV_CHANNELS`): cost-to-go in [-1, 1], the rest in [0, 1]."""
    s = 2 * radius + 1
    low = np.zeros((len(FOV_CHANNELS), s, s), dtype=np.float32)
    low[FOV_CHANNELS.index("cost_to_go")] = -1.0
    return DescribedBox(low, np.ones_like(low), np.float32,
                        f"{', '.join(FOV_CHANNELS[:-1])} in [0, 1]; cost_to_go in [-1, 1]")


@nb.njit(cache=True, nogil=True)
def _window_costs(codes, row, v, goal, d0, r, w, h, win, rel, seen, stack):
    """``d(cell) - d(centre)`` over the window of radius ``r`` around flat cell ``v`` (exact BFS distances to
    ``goal`` of field ``row``; ``d0`` the centre's), in ``rel`` over the window framed by one blocked cell
    (``P = 2r + 3`` per side, window cell ``[a, b]`` at ``(a + 1) * P + b + 1``); ``seen`` (uint8) is 1 where
    the cell can reach the goal, 0 for obstacles, off-map and unreachable cells; ``win`` (uint8) receives the
    cells' codes, ``stack`` is scratch. Adjacent reachable cells differ by exactly one, which their codes tell,
    so each connected part of the window is filled from one cell of known distance: the centre, or a cell
    whose distance a walk down the codes gives (parts joined only outside the window)."""
    s = 2 * r + 1
    p = s + 2
    vr, vc = v // w, v % w
    for k in range(p * p):
        win[k] = 3
        seen[k] = 0
    for a in range(s):
        cr = vr - r + a
        if cr < 0 or cr >= h:
            continue
        for b in range(max(0, r - vc), min(s, w + r - vc)):
            win[(a + 1) * p + b + 1] = code_at(codes, row, cr * w + vc - r + b)
    centre = (r + 1) * p + r + 1
    for start in range(-1, p * p):
        k0 = centre if start < 0 else start
        if win[k0] == 3 or seen[k0]:
            continue
        if start < 0:
            rel[k0] = 0
        else:
            a0, b0 = k0 // p - 1, k0 % p - 1
            rel[k0] = _walk_distance(codes, row, (vr - r + a0) * w + vc - r + b0, goal, w, h) - d0
        seen[k0] = 1
        stack[0] = k0
        top = 1
        while top > 0:
            top -= 1
            k = stack[top]
            down = (win[k] + 2) % 3  # the code of a neighbour one step closer to the goal
            # without branches: a neighbour already filled gets the same value again (any path gives it), a
            # blocked one (the frame included) a value never read; only new reachable cells are pushed
            for kk in (k - p, k + p, k - 1, k + 1):
                cn = win[kk]
                new = np.uint8(cn != 3) & (np.uint8(1) - seen[kk])
                rel[kk] = rel[k] + 1 - 2 * np.int64(cn == down)
                seen[kk] |= new
                stack[top] = kk
                top += np.int64(new)


@nb.njit(cache=True, nogil=True, fastmath=True)
def _fov_kernel(cells, goals, rows, d0, visible, obstacles, occ, codes, r, w, h, out):
    """Fill ``out`` ``(N, 4, S*S)`` float32 with the field-of-view observations (see `FovBuilder`): ``cells`` /
    ``goals`` flat map cells, ``rows`` the goals' fields in ``codes``, ``d0`` the agents' distances to their
    goals; ``obstacles`` float32 / ``occ`` uint8 over the map padded by ``r`` on every side (``occ`` all zero,
    left all zero on return)."""
    n = cells.shape[0]
    s = 2 * r + 1
    wp = w + 2 * r
    centre = r * s + r
    for i in range(n):
        if visible[i]:
            occ[(cells[i] // w + r) * wp + cells[i] % w + r] = 1
    inv = np.float32(1.0 / (2 * r))
    one = np.float32(1.0)
    p = s + 2
    win = np.empty(p * p, dtype=np.uint8)
    rel = np.zeros(p * p, dtype=np.int64)
    seen = np.zeros(p * p, dtype=np.uint8)
    stack = np.empty(p * p, dtype=np.int64)
    for i in range(n):
        pc = (cells[i] // w + r) * wp + cells[i] % w + r
        top_left = pc - r * wp - r
        o0, o1, o2, o3 = out[i, 0], out[i, 1], out[i, 2], out[i, 3]
        for a in range(s):
            base = top_left + a * wp
            kb = a * s
            for b in range(s):
                o0[kb + b] = obstacles[base + b]
                o1[kb + b] = occ[base + b]
                o2[kb + b] = 0.0
        if d0[i] >= UNREACHABLE:
            o3[:] = one
        else:
            _window_costs(codes, rows[i], cells[i], goals[i], d0[i], r, w, h, win, rel, seen, stack)
            for a in range(s):
                for b in range(s):
                    k = (a + 1) * p + b + 1
                    o3[a * s + b] = min(max(np.float32(rel[k]) * inv, -one), one) if seen[k] else one
        if visible[i]:
            out[i, 1, centre] = 0.0
        # own goal, or where the straight line towards it leaves the window
        rel_r = goals[i] // w - cells[i] // w
        rel_c = goals[i] % w - cells[i] % w
        far = max(abs(rel_r), abs(rel_c))
        if far > r:
            gr = int(np.floor(rel_r * r / far + 0.5))
            gc = int(np.floor(rel_c * r / far + 0.5))
        else:
            gr, gc = rel_r, rel_c
        out[i, 2, (gr + r) * s + gc + r] = 1.0
    for i in range(n):
        occ[(cells[i] // w + r) * wp + cells[i] % w + r] = 0


class FovBuilder:
    """Per-agent local observations ``(N, 4, S, S)`` float32, ``S = 2r + 1``, centred on each agent.

    Channels (`FOV_CHANNELS`), window cell ``[a, b]`` being map cell ``(row - r + a, col - r + b)``:
      0. obstacles: 1 for blocked cells and cells outside the map;
      1. agents: 1 where another agent stands (the observing agent itself is not shown);
      2. goal: 1 at the agent's own goal if it lies in the window, otherwise at the border cell nearest to
         where the straight line from the agent to its goal leaves the window (its direction; at an exact tie
         between two cells the kernel's fast floating point picks one);
      3. cost-to-go: ``clip((d(cell) - d(centre)) / (2r), -1, 1)`` from the agent's BFS distance to its current
         goal, so negative values lie towards the goal; 1 for obstacles, off-map and unreachable cells.

    All agents are handled in one numba kernel; the distances come from the grid's `DistanceStore` (``distances``,
    default `railgun_env.distance.distance_store`): its 2-bit codes give each window's distances relative to the
    centre, so memory is O(N + H*W) whatever the number of distinct goals.
    """

    def __init__(self, obstacles: np.ndarray, num_agents: int, radius: int = 5,
                 distances: DistanceStore | None = None) -> None:
        if radius < 1:
            raise ValueError(f"observation radius must be >= 1, got {radius}")
        self.radius = r = int(radius)
        self.size = 2 * r + 1
        self.num_agents = num_agents
        obstacles = np.ascontiguousarray(obstacles, dtype=np.bool_)
        self.distances = distances if distances is not None else distance_store(obstacles)
        if self.distances.obstacles.shape != obstacles.shape or not np.array_equal(self.distances.obstacles, obstacles):
            raise ValueError("distances must be the DistanceStore of this grid")
        self.height, self.width = obstacles.shape
        padded = np.pad(obstacles, r, constant_values=True)
        self._obstacles = padded.ravel().astype(np.float32)
        self._occ = np.zeros(padded.size, dtype=np.uint8)
        self._all_visible = np.ones(num_agents, dtype=bool)

    def build(self, cells: np.ndarray, goal_cells: np.ndarray, visible: np.ndarray | None = None,
              out: np.ndarray | None = None) -> np.ndarray:
        """Observations for flat agent cells ``(N,)`` and flat goal cells ``(N,)``: ``(N, 4, S, S)`` float32,
        written into ``out`` (C-contiguous, that shape) when given, else into a new array.

        ``visible`` (default all) marks agents shown to the others (``finish`` mode hides removed agents).
        """
        store = self.distances
        n, s = self.num_agents, self.size
        cells = np.ascontiguousarray(cells, dtype=np.int64).reshape(-1)
        goal_cells = np.ascontiguousarray(goal_cells, dtype=np.int64).reshape(-1)
        if cells.shape != (n,) or goal_cells.shape != (n,):
            raise ValueError(f"expected {n} cells and goals, got {cells.shape[0]} and {goal_cells.shape[0]}")
        if out is None:
            out = np.empty((n, 4, s, s), dtype=np.float32)
        elif out.shape != (n, 4, s, s) or out.dtype != np.float32 or not out.flags.c_contiguous:
            raise ValueError(f"out must be a C-contiguous float32 array of shape {(n, 4, s, s)}")
        d0 = store.cell_distances(goal_cells, cells)
        rows = store.slots(goal_cells)  # may grow the pool: read ``codes`` afterwards
        flat = out.reshape(n, 4, s * s)
        vis = self._all_visible if visible is None else np.ascontiguousarray(visible, dtype=bool)
        _fov_kernel(cells, goal_cells, rows, d0, vis, self._obstacles, self._occ, store.codes, self.radius,
                    self.width, self.height, flat)
        return out


class MapBuilder:
    """Centralized map observation ``(4, H, W)`` float32 (channels `MAP_CHANNELS`):

      0. obstacles (1 = blocked);
      1. agents: 1 on every cell holding an agent (``finish`` mode: agents still on the map);
      2. goals: 1 on every cell that is some agent's current goal (``finish``: of agents still on the map);
      3. cost-to-go: at each agent's cell, its BFS distance to its current goal divided by ``H + W``,
         clipped to [0, 1] (1 also for an unreachable goal); 0 elsewhere.

    The map is kept up to date incrementally (only the cells of agents and goals change); `build`
    returns a copy.
    """

    def __init__(self, obstacles: np.ndarray) -> None:
        self.distances = distance_store(obstacles)
        h, w = obstacles.shape
        self.height, self.width = h, w
        self._map = np.zeros((4, h, w), dtype=np.float32)
        self._map[0] = obstacles
        self._flat = self._map.reshape(4, h * w)
        self._agent_cells = np.empty(0, dtype=np.int64)
        self._goal_cells = np.empty(0, dtype=np.int64)
        self._norm = 1.0 / (h + w)

    def build(self, cells: np.ndarray, goal_cells: np.ndarray, visible: np.ndarray | None = None) -> np.ndarray:
        """The map for flat agent cells ``(N,)`` and goal cells ``(N,)``: a new ``(4, H, W)`` array."""
        flat = self._flat
        flat[1, self._agent_cells] = 0.0
        flat[2, self._goal_cells] = 0.0
        flat[3, self._agent_cells] = 0.0
        d = self.distances.cell_distances(goal_cells, cells)
        if visible is not None:
            cells, goal_cells, d = cells[visible], goal_cells[visible], d[visible]
        ctg = np.minimum(d * self._norm, 1.0)
        flat[1, cells] = 1.0
        flat[2, goal_cells] = 1.0
        flat[3, cells] = ctg
        self._agent_cells = np.array(cells, dtype=np.int64)
        self._goal_cells = np.array(goal_cells, dtype=np.int64)
        return self._map.copy()
