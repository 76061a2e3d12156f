"""BFS distance fields (cost-to-go) and connected components, in numba.

A distance field is an ``(H, W)`` int32 array: the number of moves from each cell to the source
cell; obstacles and cells that cannot reach the source hold `UNREACHABLE`.

`DistanceStore` keeps one field per distinct goal cell (what policies, planners, instances and observations use,
through the one accessor `distance_store`): 2 bits per cell, a memory budget with least-recently-used eviction,
exact per-agent distances and neighbour costs in O(N) per step. 10,000 distinct goals on a 512x512 map take 640 MiB.
"""

from __future__ import annotations

import time
from collections import OrderedDict

import numba as nb
import numpy as np

UNREACHABLE = np.int32(1 << 30)
"""Distance of obstacle cells and of cells disconnected from the source (large, but safe to add a few)."""

_DR = np.array([-1, 1, 0, 0], dtype=np.int64)
_DC = np.array([0, 0, -1, 1], dtype=np.int64)


@nb.njit(cache=True, nogil=True)
def _components(obstacles: np.ndarray) -> np.ndarray:
    h, w = obstacles.shape
    labels = np.full((h, w), -1, dtype=np.int32)
    queue = np.empty(h * w, dtype=np.int64)
    nxt = 0
    for r0 in range(h):
        for c0 in range(w):
            if obstacles[r0, c0] or labels[r0, c0] >= 0:
                continue
            labels[r0, c0] = nxt
            queue[0] = r0 * w + c0
            head, tail = 0, 1
            while head < tail:
                cur = queue[head]
                head += 1
                r, c = cur // w, cur % w
                for k in range(4):
                    nr, nc = r + _DR[k], c + _DC[k]
                    if 0 <= nr < h and 0 <= nc < w and not obstacles[nr, nc] and labels[nr, nc] < 0:
                        labels[nr, nc] = nxt
                        queue[tail] = nr * w + nc
                        tail += 1
            nxt += 1
    return labels


def component_labels(obstacles: np.ndarray) -> np.ndarray:
    """Label 4-connected components of free cells: ``(H, W)`` int32, obstacles -1."""
    return _components(np.ascontiguousarray(obstacles, dtype=np.bool_))


def distance_field(obstacles: np.ndarray, source: tuple[int, int] | np.ndarray) -> np.ndarray:
    """BFS distance from every cell to ``source`` (row, col): ``(H, W)`` int32."""
    return distance_fields(obstacles, np.asarray(source, dtype=np.int64).reshape(1, 2))[0]


def distance_fields(obstacles: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """BFS distance fields for each of ``sources`` ``(N, 2)``: ``(N, H, W)`` int32."""
    obstacles = np.ascontiguousarray(obstacles, dtype=np.bool_)
    h, w = obstacles.shape
    sources = np.asarray(sources, dtype=np.int64).reshape(-1, 2)
    out = np.empty((sources.shape[0], h * w), dtype=np.int32)
    if len(sources):
        _bfs_dense_many(_bfs_init(obstacles), w + 2, w, _padded_sources(sources, w), out)
    return out.reshape((sources.shape[0],) + obstacles.shape)


# ----------------------------------------------------------------------------------------- compact store
#
# On a 4-connected grid the graph is bipartite, so the BFS distances of two adjacent free cells differ by
# exactly one. A field is therefore kept as ``d mod 3`` per cell (2 bits; code 3 = obstacle or unreachable):
# for adjacent cells u, v the codes say which one is closer, and an agent's exact distance follows from one
# known value by adding +-1 along any path (or from a walk down the codes to the goal).

CODE_BLOCKED = 3
"""Code of obstacle cells and of cells that cannot reach the goal."""

DEFAULT_BUDGET_BYTES = 2 << 30
"""Default memory budget of a `DistanceStore`'s code pool (2 GiB: 32,768 fields of a 512x512 map)."""


class DistanceBudgetError(MemoryError):
    """The distinct goals needed at once do not fit a `DistanceStore`'s memory budget."""


_UNSEEN = np.uint8(255)
_WALL = np.uint8(251)
"""BFS labels of unseen and blocked cells: both above the codes 0..2 and both with low bits 3 (`CODE_BLOCKED`), so
a label's code is ``label & 3``."""


def _bfs_init(obstacles: np.ndarray) -> np.ndarray:
    """The padded map (one blocked ring) the BFS kernels start from: `_WALL` blocked, `_UNSEEN` free, flat."""
    h, w = obstacles.shape
    if (h + 2) * (w + 2) >= 1 << 32:
        raise ValueError(f"a {h}x{w} map is too large for the BFS kernels (at most 2**32 padded cells)")
    blocked = np.pad(obstacles, 1, constant_values=True).ravel()
    return np.where(blocked, _WALL, _UNSEEN).astype(np.uint8)


def _padded_sources(cells: np.ndarray, w: int) -> np.ndarray:
    """``(K, 2)`` (row, col) cells as flat cells of the padded map (row stride ``w + 2``)."""
    return np.ascontiguousarray((cells[:, 0] + 1) * (w + 2) + cells[:, 1] + 1, dtype=np.int64)


@nb.njit(cache=True, nogil=True)
def _bfs_levels(init, wp, src, lab, queue, level_end):
    """BFS from padded cell ``src`` over a padded map ``init`` (row stride ``wp``, `_WALL` / `_UNSEEN`). Leaves
    the cells in BFS order in ``queue`` (uint32), ``level_end[d]`` = end in ``queue`` of the cells at distance
    ``d``, and ``lab`` = ``d mod 3`` on reached cells (`_UNSEEN` / `_WALL` elsewhere). Returns the number of levels.
    Level by level, one byte per cell; the neighbour test is branch-free (every neighbour is written to the
    queue's next slot, which only advances for unseen ones; the padded queue always has a spare slot). Indices
    are unsigned (the padding keeps every neighbour in range), which spares numba's negative-index wraparound."""
    lab[:] = init
    if lab[src] == _WALL:
        return 0
    one = np.uint64(1)
    wpu = np.uint64(wp)
    lab[src] = 0
    queue[0] = np.uint32(src)
    head, tail, levels = np.uint64(0), np.uint64(1), 0
    code = np.uint8(0)
    while head < tail:
        level_end[levels] = tail
        levels += 1
        code = np.uint8(1) if code == 0 else (np.uint8(2) if code == 1 else np.uint8(0))
        end = tail
        while head < end:
            cur = np.uint64(queue[head])
            head += one
            for nb_ in (cur - wpu, cur + wpu, cur - one, cur + one):
                seen = lab[nb_]
                unseen = seen == _UNSEEN
                queue[tail] = nb_
                tail += np.uint64(unseen)
                lab[nb_] = code if unseen else seen
    return levels


@nb.njit(cache=True, nogil=True)
def _pack_lab(lab, wp, w, flat, out):
    """Packed 2-bit codes of the unpadded cells from a BFS's ``lab`` into ``out``: the rows are copied into
    ``flat`` (``4 * len(out)`` bytes whose tail past ``H * W`` holds `CODE_BLOCKED`), then each 4 bytes become one
    (a label's code is its low 2 bits)."""
    h = lab.shape[0] // wp - 2
    for r in range(h):
        s = (r + 1) * wp + 1
        flat[r * w : (r + 1) * w] = lab[s : s + w]
    words = flat.view(np.uint32)
    low = np.uint32(0x03030303)
    for j in range(out.shape[0]):
        x = words[j] & low
        out[j] = np.uint8((x | (x >> 6) | (x >> 12) | (x >> 18)) & np.uint32(0xFF))


@nb.njit(cache=True, nogil=True)
def _bfs_codes_into(init, wp, w, sources, pool, rows, first, step, lab, queue, level_end, flat):
    """Fields ``first, first + step, ...`` of `_bfs_codes_many`, with one thread's buffers."""
    for i in range(first, sources.shape[0], step):
        _bfs_levels(init, wp, sources[i], lab, queue, level_end)
        _pack_lab(lab, wp, w, flat, pool[rows[i]])


@nb.njit(cache=True, nogil=True, parallel=True)
def _bfs_codes_many(init, wp, w, sources, pool, rows, chunks):
    """Packed codes of the fields to padded ``sources`` ``(K,)`` into ``pool[rows[k]]``, in ``chunks`` chunks
    (fields ``t, t + chunks, ...``) handed to the threads one at a time as they come free; each field is one
    serial BFS, so the codes do not depend on the threads."""
    n = init.shape[0]
    nflat = 4 * pool.shape[1]
    for t in nb.prange(chunks):
        lab = np.empty(n, dtype=np.uint8)
        queue = np.empty(n + 1, dtype=np.uint32)
        level_end = np.empty(n + 1, dtype=np.int64)
        flat = np.full(nflat, np.uint8(3), dtype=np.uint8)
        _bfs_codes_into(init, wp, w, sources, pool, rows, t, chunks, lab, queue, level_end, flat)


_CHUNKS_PER_THREAD = 4
"""Chunks of a parallel BFS batch per thread: threads that come free take the next chunk (load balance when other
processes share the cores)."""


def _bfs_codes(init: np.ndarray, w: int, sources: np.ndarray, pool: np.ndarray, rows: np.ndarray,
              threads: int | None = None) -> None:
    """Write the packed codes of the fields to padded ``sources`` ``(K,)`` into ``pool[rows]`` over the padded map
    ``init`` of width ``w`` (`_bfs_init`): on ``min(threads, K)`` threads (default and at most numba's thread
    count), serially in this thread when that is 1. The codes are the same whatever the number of threads."""
    k = len(sources)
    if len(rows) != k:
        raise ValueError(f"{k} sources but {len(rows)} pool rows")
    if threads is not None and threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    most = nb.get_num_threads()
    n = min(most if threads is None else threads, most, k)
    if k == 0:
        return
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    if n == 1:
        lab = np.empty(init.shape[0], np.uint8)
        queue = np.empty(init.shape[0] + 1, np.uint32)
        level_end = np.empty(init.shape[0] + 1, np.int64)
        flat = np.full(4 * pool.shape[1], CODE_BLOCKED, np.uint8)
        _bfs_codes_into(init, w + 2, w, sources, pool, rows, 0, 1, lab, queue, level_end, flat)
        return
    nb.set_num_threads(n)
    try:
        with nb.parallel_chunksize(1):
            _bfs_codes_many(init, w + 2, w, sources, pool, rows, min(k, _CHUNKS_PER_THREAD * n))
    finally:
        nb.set_num_threads(most)


@nb.njit(cache=True, nogil=True)
def _bfs_dense_many(init, wp, w, sources, out):
    """Dense int32 fields ``out`` ``(K, H*W)`` to padded ``sources`` ``(K,)`` (`UNREACHABLE` where not reached)."""
    lab = np.empty(init.shape[0], dtype=np.uint8)
    queue = np.empty(init.shape[0] + 1, dtype=np.uint32)
    level_end = np.empty(init.shape[0] + 1, dtype=np.int64)
    for i in range(sources.shape[0]):
        levels = _bfs_levels(init, wp, sources[i], lab, queue, level_end)
        row = out[i]
        row[:] = UNREACHABLE
        start = 0
        for d in range(levels):
            for j in range(start, level_end[d]):
                p = np.int64(queue[j])
                row[(p // wp - 1) * w + p % wp - 1] = d
            start = level_end[d]


@nb.njit(cache=True, nogil=True, inline="always")
def code_at(codes, row, v):
    """The 2-bit code of flat cell ``v`` in field ``row`` of a packed pool."""
    return (codes[row, v >> 2] >> ((v & 3) * 2)) & 3


@nb.njit(cache=True, nogil=True, inline="always")
def closer(codes, row, u, v):
    """Whether adjacent (or equal) cells ``u`` is strictly closer than ``v`` to field ``row``'s goal; False
    when either cannot reach it (exactly ``dist[u] < dist[v]`` of the int32 field)."""
    cu = code_at(codes, row, u)
    cv = code_at(codes, row, v)
    if cu == 3:
        return False
    if cv == 3:
        return True
    return cu == (cv + 2) % 3


@nb.njit(cache=True, nogil=True)
def _walk_distance(codes, row, v, goal, w, h):
    """Exact distance from cell ``v`` to ``goal`` by walking down the codes (UNREACHABLE if blocked)."""
    c = code_at(codes, row, v)
    if c == 3:
        return np.int64(UNREACHABLE)
    d = 0
    limit = w * h
    while v != goal and d < limit:
        want = (c + 2) % 3
        r, col = v // w, v % w
        if r > 0 and code_at(codes, row, v - w) == want:
            v -= w
        elif r < h - 1 and code_at(codes, row, v + w) == want:
            v += w
        elif col > 0 and code_at(codes, row, v - 1) == want:
            v -= 1
        elif col < w - 1 and code_at(codes, row, v + 1) == want:
            v += 1
        else:
            return np.int64(UNREACHABLE)  # not a BFS field (cannot happen for codes written by `_bfs_codes`)
        c = want
        d += 1
    return np.int64(d)


@nb.njit(cache=True, nogil=True)
def step_delta(codes, row, u, v):
    """``dist[v] - dist[u]`` for adjacent reachable cells ``u``, ``v`` (0 when ``u == v``)."""
    if u == v:
        return 0
    return -1 if code_at(codes, row, v) == (code_at(codes, row, u) + 2) % 3 else 1


@nb.njit(cache=True, nogil=True)
def _agent_distances(codes, rows, cells, goals, memo_cells, memo_goals, memo_d, use_memo, w, h, out):
    """Exact distances of ``cells`` to ``goals`` (field rows ``rows``): from the memo where the goal is the same
    and the cell the same or adjacent, else by a walk; the memo is updated in place."""
    for i in range(cells.shape[0]):
        v, g, row = cells[i], goals[i], rows[i]
        d = np.int64(-1)
        if use_memo and memo_goals[i] == g and memo_d[i] >= 0:
            m = memo_cells[i]
            diff = v - m
            adjacent = diff == 0 or ((diff == 1 or diff == -1) and v // w == m // w) or diff == w or diff == -w
            if adjacent:
                if memo_d[i] >= UNREACHABLE:
                    d = np.int64(UNREACHABLE)
                elif code_at(codes, row, v) != 3:
                    d = memo_d[i] + step_delta(codes, row, m, v)
        if d < 0:
            d = _walk_distance(codes, row, v, g, w, h)
        out[i] = d
        memo_cells[i] = v
        memo_goals[i] = g
        memo_d[i] = d


@nb.njit(cache=True, nogil=True)
def _neighbour_costs(codes, rows, cells, here, w, h, out):
    """``out`` ``(N, 5)``: distance at each agent's cell (``here``) and after each move (UNREACHABLE when the
    move leaves the map, hits an obstacle, or the goal is unreachable)."""
    big = np.int64(UNREACHABLE)
    for i in range(cells.shape[0]):
        v, row, d = cells[i], rows[i], here[i]
        out[i, 0] = d
        r, c = v // w, v % w
        for a in range(1, 5):
            if a == 1:
                ok, u = r > 0, v - w
            elif a == 2:
                ok, u = r < h - 1, v + w
            elif a == 3:
                ok, u = c > 0, v - 1
            else:
                ok, u = c < w - 1, v + 1
            if not ok or code_at(codes, row, u) == 3:
                out[i, a] = big
            elif d >= big:
                out[i, a] = big
            else:
                out[i, a] = d + step_delta(codes, row, v, u)


def pack_codes(fields: np.ndarray) -> np.ndarray:
    """Packed 2-bit codes ``(K, ceil(H*W/4))`` uint8 of int32 distance fields ``(K, H, W)`` or ``(K, H*W)``
    (`UNREACHABLE` -> `CODE_BLOCKED`), for callers that hold dense fields already (small instances)."""
    f = np.asarray(fields).reshape(len(fields), -1)
    codes = np.where(f >= UNREACHABLE, CODE_BLOCKED, f % 3).astype(np.uint8)
    v = f.shape[1]
    pad = (-v) % 4
    if pad:
        codes = np.concatenate([codes, np.full((len(f), pad), CODE_BLOCKED, np.uint8)], axis=1)
    c = codes.reshape(len(f), -1, 4)
    return np.ascontiguousarray(c[..., 0] | (c[..., 1] << 2) | (c[..., 2] << 4) | (c[..., 3] << 6))


class DistanceStore:
    """BFS distance fields of one grid, one per distinct goal cell, in 2 bits per cell, under a memory budget.

    Field ``k`` of ``codes`` ``(capacity, ceil(H*W/4))`` uint8 holds ``d mod 3`` of every cell (`CODE_BLOCKED`
    for obstacles and cells that cannot reach the goal), 4 cells per byte (cell ``v = r * W + c`` in byte
    ``v >> 2``, bits ``2 * (v & 3)``): adjacent cells' distances differ by exactly one, so `closer` compares
    any two adjacent cells, and exact distances come from a walk down the codes, remembered per agent and
    updated by +-1 as agents move (`cell_distances`).

    `slots` maps goal cells to rows, computing missing fields in one numba call, the goals spread over ``threads``
    threads (default numba's; the codes are the same on any number; a lifelong goal change costs one BFS per new
    distinct goal). The pool grows on demand up to ``budget_bytes``; when full,
    the least recently used fields outside the goals asked for are overwritten. Rows of fields in use do not
    move. `DistanceBudgetError` when the goals asked for at once need more than the budget.
    """

    def __init__(self, obstacles: np.ndarray, budget_bytes: int = DEFAULT_BUDGET_BYTES,
                 threads: int | None = None) -> None:
        obstacles = np.ascontiguousarray(obstacles, dtype=np.bool_)
        if threads is not None and threads < 1:
            raise ValueError(f"threads must be >= 1 (or None for numba's thread count), got {threads}")
        if obstacles.ndim != 2 or obstacles.size == 0:
            raise ValueError(f"obstacles must be a non-empty (H, W) array, got shape {obstacles.shape}")
        self.obstacles = obstacles
        self.height, self.width = obstacles.shape
        self.field_bytes = -(-self.height * self.width // 4)
        self.budget_bytes = int(budget_bytes)
        self.capacity = self.budget_bytes // self.field_bytes
        if self.capacity < 1:
            raise DistanceBudgetError(
                f"a budget of {self.budget_bytes} bytes cannot hold one field of a {self.height}x{self.width} map "
                f"({self.field_bytes} bytes)")
        self._bfs_init = _bfs_init(obstacles)
        self.codes = np.empty((0, self.field_bytes), dtype=np.uint8)
        self._slot_of = np.full(self.height * self.width, -1, dtype=np.int64)
        self._goal_of = np.empty(0, dtype=np.int64)
        self._used_at = np.empty(0, dtype=np.int64)
        self._clock = 0
        self._memo: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.threads = threads
        """Threads the BFS of a batch of new goals runs on (None: numba's thread count; 1: serially)."""
        self.bfs_count = 0
        """Fields computed so far (each one BFS)."""
        self.bfs_seconds = 0.0
        """Wall seconds spent computing them."""

    def __len__(self) -> int:
        return int((self._goal_of >= 0).sum())

    @property
    def nbytes(self) -> int:
        """Bytes held by the code pool."""
        return int(self.codes.nbytes)

    def flat(self, cells: np.ndarray) -> np.ndarray:
        """``(..., 2)`` (row, col) cells to flat indices ``row * W + col``."""
        cells = np.asarray(cells, dtype=np.int64)
        return cells[..., 0] * self.width + cells[..., 1]

    def slots(self, goal_cells: np.ndarray) -> np.ndarray:
        """Pool row of each goal's field, for flat goal cells ``(N,)``: ``(N,)`` int64 (valid until the next call
        that asks for other goals)."""
        goal_cells = np.asarray(goal_cells, dtype=np.int64).reshape(-1)
        if goal_cells.size and (goal_cells.min() < 0 or goal_cells.max() >= self._slot_of.size):
            raise ValueError(f"goal cells must lie on the {self.height}x{self.width} map")
        slots = self._slot_of[goal_cells]
        missing = slots < 0
        if missing.any():
            self._add(np.unique(goal_cells[missing]), goal_cells)
            slots = self._slot_of[goal_cells]
        self._clock += 1
        self._used_at[slots] = self._clock
        return slots

    def _add(self, new_goals: np.ndarray, needed: np.ndarray) -> None:
        k = len(new_goals)
        free_rows = np.flatnonzero(self._goal_of < 0)
        if len(free_rows) < k and len(self._goal_of) < self.capacity:
            size = min(self.capacity, max(len(self._goal_of) + k - len(free_rows), 2 * len(self._goal_of), 16))
            grown = np.empty((size, self.field_bytes), dtype=np.uint8)
            grown[: len(self.codes)] = self.codes
            old = len(self._goal_of)
            self.codes = grown
            self._goal_of = np.concatenate([self._goal_of, np.full(size - old, -1, np.int64)])
            self._used_at = np.concatenate([self._used_at, np.zeros(size - old, np.int64)])
            free_rows = np.flatnonzero(self._goal_of < 0)
        if len(free_rows) < k:  # evict the least recently used fields no goal asked for now needs
            in_use = np.zeros(len(self._goal_of), dtype=bool)
            held = self._slot_of[np.unique(needed)]
            in_use[held[held >= 0]] = True
            candidates = np.flatnonzero(~in_use & (self._goal_of >= 0))
            short = k - len(free_rows)
            if len(candidates) < short:
                working = len(np.unique(needed))
                raise DistanceBudgetError(
                    f"{working} distinct goals need {working * self.field_bytes / 2**20:.1f} MiB of distance fields "
                    f"({self.field_bytes} bytes each on a {self.height}x{self.width} map), more than the budget of "
                    f"{self.budget_bytes / 2**20:.1f} MiB; raise budget_bytes")
            victims = candidates[np.argsort(self._used_at[candidates], kind="stable")[:short]]
            self._slot_of[self._goal_of[victims]] = -1
            self._goal_of[victims] = -1
            free_rows = np.sort(np.concatenate([free_rows, victims]))
        rows = free_rows[:k]
        sources = _padded_sources(np.stack([new_goals // self.width, new_goals % self.width], axis=1), self.width)
        t0 = time.perf_counter()
        _bfs_codes(self._bfs_init, self.width, sources, self.codes, rows, self.threads)
        self.bfs_seconds += time.perf_counter() - t0
        self.bfs_count += k
        self._slot_of[new_goals] = rows
        self._goal_of[rows] = new_goals

    def cell_distances(self, goal_cells: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """Exact distance from flat ``cells[i]`` to flat ``goal_cells[i]`` ``(N,)``: ``(N,)`` int64 (`UNREACHABLE`
        when disconnected). Remembers the answers: the next call with as many agents, each on the same or an
        adjacent cell with the same goal, costs O(N); other agents walk to their goal once (O(distance))."""
        goal_cells = np.asarray(goal_cells, dtype=np.int64).reshape(-1)
        cells = np.ascontiguousarray(cells, dtype=np.int64).reshape(-1)
        if cells.shape != goal_cells.shape:
            raise ValueError(f"{len(cells)} cells but {len(goal_cells)} goals")
        if cells.size and (cells.min() < 0 or cells.max() >= self._slot_of.size):
            raise ValueError(f"cells must lie on the {self.height}x{self.width} map")
        rows = self.slots(goal_cells)
        n = len(cells)
        memo = self._memo
        use = memo is not None and len(memo[0]) == n
        if not use:
            memo = (np.full(n, -1, np.int64), np.full(n, -1, np.int64), np.full(n, -1, np.int64))
            self._memo = memo
        out = np.empty(n, dtype=np.int64)
        _agent_distances(self.codes, rows, cells, goal_cells, memo[0], memo[1], memo[2], use, self.width, self.height, out)
        return out

    def distances(self, goals: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """Distance from each ``cells[i]`` to ``goals[i]`` (both ``(N, 2)`` row, col): ``(N,)`` int64."""
        return self.cell_distances(self.flat(goals).reshape(-1), self.flat(cells).reshape(-1))

    def neighbour_costs(self, goal_cells: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """``(N, 5)`` int64: each agent's distance to its goal at its cell (column 0) and after each move
        (1 up, 2 down, 3 left, 4 right); `UNREACHABLE` for moves off the map or into obstacles and for agents
        whose goal is unreachable. Flat ``cells`` and ``goal_cells`` ``(N,)``."""
        here = self.cell_distances(goal_cells, cells)
        rows = self.slots(goal_cells)
        out = np.empty((len(here), 5), dtype=np.int64)
        _neighbour_costs(self.codes, rows, np.asarray(cells, dtype=np.int64).reshape(-1), here, self.width,
                         self.height, out)
        return out

    def field(self, goal: tuple[int, int] | np.ndarray) -> np.ndarray:
        """The dense ``(H, W)`` int32 field to one goal cell (computed by BFS, not kept)."""
        return distance_field(self.obstacles, goal)

    def fields(self, goals: np.ndarray) -> np.ndarray:
        """Dense ``(N, H, W)`` int32 fields to ``goals`` ``(N, 2)`` (one BFS per distinct goal, not kept): for
        small instances only (planners' heuristics); hot paths use the codes."""
        goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
        uniq, inverse = np.unique(goals, axis=0, return_inverse=True)
        return distance_fields(self.obstacles, uniq)[inverse.reshape(-1)]

    def __getitem__(self, cell: tuple[int, int]) -> np.ndarray:
        """The ``(H, W)`` field to one goal cell."""
        return self.field(cell)


class DistanceStores:
    """Distance stores of several grids, least recently used dropped beyond ``max_grids``: the one accessor
    every policy uses (`distance_store` is the process-wide instance). Grids are matched by content; new stores get
    ``budget_bytes`` and ``threads``."""

    def __init__(self, max_grids: int = 16, budget_bytes: int = DEFAULT_BUDGET_BYTES,
                 threads: int | None = None) -> None:
        if max_grids < 1:
            raise ValueError(f"max_grids must be >= 1, got {max_grids}")
        self.max_grids, self.budget_bytes, self.threads = int(max_grids), int(budget_bytes), threads
        self._stores: OrderedDict[tuple, DistanceStore] = OrderedDict()
        self._last: tuple[np.ndarray, DistanceStore] | None = None

    def __call__(self, obstacles: np.ndarray) -> DistanceStore:
        """The store of this grid (made on first use)."""
        last = self._last
        if last is not None and (last[0] is obstacles or (last[0].shape == np.shape(obstacles)
                                                         and np.array_equal(last[0], obstacles))):
            return last[1]
        obs = np.ascontiguousarray(obstacles, dtype=np.bool_)
        key = (obs.shape, obs.tobytes())
        store = self._stores.get(key)
        if store is None:
            store = self._stores[key] = DistanceStore(obs, self.budget_bytes, self.threads)
            while len(self._stores) > self.max_grids:
                self._stores.popitem(last=False)
        else:
            self._stores.move_to_end(key)
        self._last = (obstacles, store)
        return store


distance_store = DistanceStores()
"""``distance_store(obstacles) -> DistanceStore``: the process-wide store per grid."""
