"""Instance generators: maze, random, warehouse, puzzle, rooms and city-like maps, and seeded start/goal sampling.

Every generator is deterministic in its arguments (``numpy.random.default_rng(seed)``): the same call
gives the same grid. `make_instance` builds a validated `Instance`; with ``goal_sequence_length`` it is
a lifelong-MAPF instance. Starts and goals are drawn as prefixes of seeded permutations, so
``make_instance(k, 32, s).subset(16)`` has the same agents as ``make_instance(k, 16, s)`` (save for a
rare swap that keeps a goal off its own agent's start).
"""

from __future__ import annotations

import inspect
from typing import Callable

import numba as nb
import numpy as np

from .distance import component_labels
from .grid import Grid
from .instance import Instance
from .simulator import generate_goal_sequences


class GeneratorError(ValueError):
    """Bad generator arguments, or a map that cannot hold the requested agents."""


def _check_size(height: int, width: int, minimum: int = 1) -> tuple[int, int]:
    for what, v in (("height", height), ("width", width)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise GeneratorError(f"{what} must be an integer, got {v!r}")
        if v < minimum:
            raise GeneratorError(f"{what} must be >= {minimum}, got {v}")
    return int(height), int(width)


def _check_unit(what: str, v: float, upper_open: bool = False) -> float:
    v = float(v)
    if not (0.0 <= v <= 1.0) or (upper_open and v >= 1.0):
        raise GeneratorError(f"{what} must be in [0, 1{')' if upper_open else ']'}, got {v}")
    return v


# --------------------------------------------------------------------------------------------- maze


@nb.njit(cache=True)
def _dfs_tree(nr: int, nc: int, start: int, straightness: float, u: np.ndarray) -> np.ndarray:
    """Randomized depth-first spanning tree of an ``nr x nc`` node lattice.

    Returns the open cells in lattice coordinates, ``(2 nr - 1, 2 nc - 1)`` bool: nodes at even
    (row, col), the tree's edges at the cell between two nodes. At each node the walk keeps its
    direction with probability ``straightness`` (when that neighbour is unvisited), otherwise it picks
    an unvisited neighbour uniformly. ``u`` holds ``2 nr nc`` uniform draws.
    """
    dr = (-1, 1, 0, 0)
    dc = (0, 0, -1, 1)
    open_ = np.zeros((2 * nr - 1, 2 * nc - 1), dtype=np.bool_)
    visited = np.zeros(nr * nc, dtype=np.bool_)
    stack = np.empty(nr * nc, dtype=np.int64)
    came = np.empty(nr * nc, dtype=np.int64)  # direction the walk arrived by, -1 at the root
    cand = np.empty(4, dtype=np.int64)
    top = 0
    stack[0] = start
    came[0] = -1
    visited[start] = True
    open_[2 * (start // nc), 2 * (start % nc)] = True
    k = 0
    while top >= 0:
        node = stack[top]
        r, c = node // nc, node % nc
        m = 0
        straight_ok = False
        for d in range(4):
            rr, cc = r + dr[d], c + dc[d]
            if 0 <= rr < nr and 0 <= cc < nc and not visited[rr * nc + cc]:
                cand[m] = d
                m += 1
                if d == came[top]:
                    straight_ok = True
        if m == 0:
            top -= 1
            continue
        if straight_ok and u[k] < straightness:
            d = came[top]
        else:
            d = cand[min(int(u[k + 1] * m), m - 1)]
        k += 2
        rr, cc = r + dr[d], c + dc[d]
        nxt = rr * nc + cc
        visited[nxt] = True
        open_[2 * rr, 2 * cc] = True
        open_[r + rr, c + cc] = True  # the edge cell between the two nodes (lattice coordinates)
        top += 1
        stack[top] = nxt
        came[top] = d
    return open_


def maze_grid(
    height: int = 32,
    width: int = 32,
    wall_density: float | None = None,
    straightness: float | None = None,
    seed: int = 0,
) -> Grid:
    """A maze whose free cells form one 4-connected component: ``(height, width)`` grid.

    Nodes sit at (even, even) cells; a randomized depth-first spanning tree opens the wall between
    connected nodes (``straightness`` in [0, 1]: probability of going on in the same direction). Every
    other wall segment between two nodes is then kept with probability ``wall_density`` (1: a perfect
    maze, a tree; 0: an open map without obstacles). A pillar (odd, odd) is kept when a wall segment
    next to it is, and otherwise with probability ``wall_density``. With an even size the last row /
    column holds dead-end stubs and pillars under the same rule. ``None`` draws the parameter from the
    seed: ``wall_density`` uniform in [0.2, 1], ``straightness`` uniform in [0, 0.9] (the training
    distribution of "varying wall density and corridor straightness"). For a fixed seed the obstacle
    set only grows with ``wall_density``.
    """
    height, width = _check_size(height, width)
    rng = np.random.default_rng(seed)
    drawn_density, drawn_straight = rng.uniform(0.2, 1.0), rng.uniform(0.0, 0.9)  # drawn always: same stream
    density = drawn_density if wall_density is None else _check_unit("wall_density", wall_density)
    straight = drawn_straight if straightness is None else _check_unit("straightness", straightness)
    nr, nc = (height + 1) // 2, (width + 1) // 2
    start = int(rng.integers(nr * nc))
    u_tree = rng.random(2 * nr * nc)
    u_walls = rng.random((height, width))
    lattice = _dfs_tree(nr, nc, start, straight, u_tree)

    free = np.zeros((height, width), dtype=bool)
    free[: lattice.shape[0], : lattice.shape[1]] = lattice
    rows, cols = np.indices((height, width))
    odd_r, odd_c = rows % 2 == 1, cols % 2 == 1
    segment = odd_r ^ odd_c  # cells between two nodes (or stubs in a trailing row / column)
    pillar = odd_r & odd_c
    free |= segment & (u_walls >= density)
    wall = ~free
    pad = np.pad(wall, 1, constant_values=False)
    wall_next = pad[:-2, 1:-1] | pad[2:, 1:-1] | pad[1:-1, :-2] | pad[1:-1, 2:]
    # pillars are never next to another pillar, so this looks at wall segments only
    free |= pillar & ~wall_next & (u_walls >= density)
    return Grid(~free, name=f"maze-{height}x{width}-seed-{seed}")


# ------------------------------------------------------------------------------------------- random


def random_grid(height: int = 32, width: int = 32, density: float = 0.3, seed: int = 0) -> Grid:
    """Each cell an obstacle independently with probability ``density`` in [0, 1): ``(height, width)`` grid.

    Free cells need not be connected; `sample_starts_goals` uses one connected component.
    """
    height, width = _check_size(height, width)
    density = _check_unit("density", density, upper_open=True)
    obstacles = np.random.default_rng(seed).random((height, width)) < density
    if obstacles.all():
        obstacles[0, 0] = False  # a tiny map with an unlucky draw: keep one free cell
    return Grid(obstacles, name=f"random-{height}x{width}-d{density:g}-seed-{seed}")


# ---------------------------------------------------------------------------------------- warehouse


def _warehouse_layout(shelf_rows: int, shelves_per_row: int, shelf_length: int, shelf_gap: int, aisle_rows: int,
                      margin_rows: int, side_width: int) -> tuple[np.ndarray, np.ndarray]:
    for what, v, lo in (("shelf_rows", shelf_rows, 1), ("shelves_per_row", shelves_per_row, 1),
                        ("shelf_length", shelf_length, 1), ("shelf_gap", shelf_gap, 1), ("aisle_rows", aisle_rows, 1),
                        ("margin_rows", margin_rows, 1), ("side_width", side_width, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise GeneratorError(f"{what} must be an integer >= {lo}, got {v!r}")
    height = 2 * margin_rows + shelf_rows + (shelf_rows - 1) * aisle_rows
    width = 2 * side_width + shelves_per_row * shelf_length + (shelves_per_row - 1) * shelf_gap
    shelf_row_idx = margin_rows + np.arange(shelf_rows) * (aisle_rows + 1)
    shelf_cols = np.zeros(width, dtype=bool)
    for k in range(shelves_per_row):
        c0 = side_width + k * (shelf_length + shelf_gap)
        shelf_cols[c0 : c0 + shelf_length] = True
    obstacles = np.zeros((height, width), dtype=bool)
    obstacles[np.ix_(shelf_row_idx, np.flatnonzero(shelf_cols))] = True
    return obstacles, shelf_row_idx


def warehouse_grid(
    shelf_rows: int = 8,
    shelves_per_row: int = 3,
    shelf_length: int = 10,
    shelf_gap: int = 1,
    aisle_rows: int = 3,
    margin_rows: int = 2,
    side_width: int = 7,
) -> Grid:
    """A warehouse: ``shelf_rows`` rows of ``shelves_per_row`` shelves (1 x ``shelf_length`` obstacle
    blocks, ``shelf_gap`` free cells apart), ``aisle_rows`` free rows between shelf rows, ``margin_rows``
    free rows above and below, and ``side_width`` free columns left and right. Height
    ``2 margin + shelf_rows + (shelf_rows - 1) aisle_rows``; the defaults give POGEMA's 33x46
    ``wfi_warehouse``. Start / goal zones: `warehouse_zones`.
    """
    obstacles, _ = _warehouse_layout(shelf_rows, shelves_per_row, shelf_length, shelf_gap, aisle_rows, margin_rows,
                                     side_width)
    h, w = obstacles.shape
    return Grid(obstacles, name=f"warehouse-{h}x{w}")


def warehouse_zones(
    shelf_rows: int = 8,
    shelves_per_row: int = 3,
    shelf_length: int = 10,
    shelf_gap: int = 1,
    aisle_rows: int = 3,
    margin_rows: int = 2,
    side_width: int = 7,
) -> tuple[np.ndarray, np.ndarray]:
    """POGEMA's start and goal zones of `warehouse_grid` (same arguments): two ``(H, W)`` bool masks.

    Starts: in the ``side_width`` border columns, the rows of a shelf row and the rows right above and
    below it, in column pairs split by free corridor columns (``.@@.@@.`` for width 7), mirrored on the
    right. Goals: the free cells right above and below every shelf cell.
    """
    obstacles, shelf_row_idx = _warehouse_layout(shelf_rows, shelves_per_row, shelf_length, shelf_gap, aisle_rows,
                                                 margin_rows, side_width)
    h, w = obstacles.shape
    start_rows = np.zeros(h, dtype=bool)
    for d in (-1, 0, 1):
        start_rows[shelf_row_idx + d] = True
    side = np.arange(side_width)
    side_cols = side[(side % 3 != 0) & (side < side_width - 1)]
    start_cols = np.zeros(w, dtype=bool)
    start_cols[side_cols] = True
    start_cols[w - 1 - side_cols] = True
    starts = start_rows[:, None] & start_cols[None, :] & ~obstacles
    return starts, shelf_side_cells(obstacles)


def shelf_side_cells(obstacles: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: the free cells right above or below an obstacle cell (a warehouse's shelves), POGEMA's
    03-warehouse goal zone."""
    obstacles = np.asarray(obstacles, dtype=bool)
    goals = np.zeros(obstacles.shape, dtype=bool)
    goals[:-1] |= obstacles[1:]
    goals[1:] |= obstacles[:-1]
    shelf_col = obstacles.any(axis=0)
    return goals & ~obstacles & shelf_col[None, :]


# -------------------------------------------------------------------------------------- rooms, city


def _split_lengths(total: int, low: int, high: int, rng: np.random.Generator) -> list[int]:
    """Lengths in ``[low, high]`` of segments that, each followed by a one-cell separator except the last,
    fill exactly ``total`` cells (the last segment takes what is left, at least 1)."""
    out: list[int] = []
    left = total
    while left > high:
        k = int(rng.integers(low, high + 1))
        if left - k - 1 < 1:  # no room for a separator and one more cell: this segment takes the rest
            break
        out.append(k)
        left -= k + 1
    out.append(left)
    return out


def rooms_grid(height: int = 32, width: int = 32, room_size: tuple[int, int] = (3, 8), extra_doors: float = 0.3,
               seed: int = 0) -> Grid:
    """Rectangular rooms separated by one-cell walls, joined by one-cell doors: ``(height, width)`` grid.

    Wall rows and columns split the map into rooms whose sides are drawn from ``room_size`` (the last room
    of a row or column takes what is left). Every pair of neighbouring rooms shares a wall segment; a
    random spanning tree of the rooms gets one door per tree edge, so all free cells form one 4-connected
    component, and each other neighbouring pair gets a door with probability ``extra_doors``. Wall
    crossings are always obstacles.
    """
    height, width = _check_size(height, width)
    lo, hi = (int(v) for v in room_size)
    if not 1 <= lo <= hi:
        raise GeneratorError(f"room_size must be (low, high) with 1 <= low <= high, got {room_size!r}")
    extra = _check_unit("extra_doors", extra_doors)
    rng = np.random.default_rng(seed)
    rows, cols = _split_lengths(height, lo, hi, rng), _split_lengths(width, lo, hi, rng)
    r0 = np.concatenate([[0], np.cumsum(np.array(rows[:-1]) + 1)]).astype(int)  # first row of each room band
    c0 = np.concatenate([[0], np.cumsum(np.array(cols[:-1]) + 1)]).astype(int)
    obstacles = np.zeros((height, width), dtype=bool)
    obstacles[r0[1:] - 1, :] = True
    obstacles[:, c0[1:] - 1] = True
    nr, nc = len(rows), len(cols)
    # edges between neighbouring rooms: (room a, room b, door cells along their shared wall)
    edges = []
    for i in range(nr):
        for j in range(nc):
            if j + 1 < nc:  # wall column between (i, j) and (i, j + 1)
                edges.append((i * nc + j, i * nc + j + 1, [(r, c0[j + 1] - 1) for r in range(r0[i], r0[i] + rows[i])]))
            if i + 1 < nr:
                edges.append((i * nc + j, (i + 1) * nc + j, [(r0[i + 1] - 1, c) for c in range(c0[j], c0[j] + cols[j])]))
    parent = list(range(nr * nc))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for k in rng.permutation(len(edges)):  # Kruskal with random weights: a uniform-ish random spanning tree
        a, b, cells = edges[k]
        u = rng.random()
        ra, rb = find(a), find(b)
        if ra != rb or u < extra:
            parent[ra] = rb
            r, c = cells[int(rng.integers(len(cells)))]
            obstacles[r, c] = False
    return Grid(obstacles, name=f"rooms-{height}x{width}-seed-{seed}")


def city_grid(height: int = 64, width: int = 64, block_size: tuple[int, int] = (4, 12), street_width: tuple[int, int] = (1, 3),
              building_fill: float = 0.75, open_blocks: float = 0.1, seed: int = 0) -> Grid:
    """A city-like map: blocks of irregular buildings between streets, ``(height, width)`` grid.

    Streets (``street_width`` cells wide, drawn per street) run across the map at intervals drawn from
    ``block_size``; within each row of blocks the cross streets are drawn anew, so blocks are staggered as
    in an old town. The map border is inside a block. Each block is an open square with probability
    ``open_blocks``; otherwise it is covered by overlapping random rectangles until about ``building_fill``
    of it is built, which leaves alleys and courtyards. Free cells cut off from the street network are
    then built up, so all free cells form one 4-connected component (the streets always connect).
    """
    height, width = _check_size(height, width, minimum=3)
    blo, bhi = (int(v) for v in block_size)
    slo, shi = (int(v) for v in street_width)
    if not 1 <= blo <= bhi:
        raise GeneratorError(f"block_size must be (low, high) with 1 <= low <= high, got {block_size!r}")
    if not 1 <= slo <= shi:
        raise GeneratorError(f"street_width must be (low, high) with 1 <= low <= high, got {street_width!r}")
    fill = _check_unit("building_fill", building_fill)
    open_p = _check_unit("open_blocks", open_blocks)
    rng = np.random.default_rng(seed)

    def bands(total: int) -> list[tuple[int, int]]:
        """Blocks ``[start, end)`` along one axis, separated by streets; at least one street."""
        out, pos = [], -int(rng.integers(0, bhi))  # the first block may start off the map
        while pos < total:
            end = pos + int(rng.integers(blo, bhi + 1))
            out.append((max(pos, 0), min(end, total)))
            pos = end + int(rng.integers(slo, shi + 1))
        out = [(a, b) for a, b in out if b > a]
        if len(out) == 1:  # a map smaller than one block: split it by one street in the middle
            mid = total // 2
            out = [(0, mid), (mid + 1, total)]
        return out

    obstacles = np.zeros((height, width), dtype=bool)
    street = np.ones((height, width), dtype=bool)
    for ra, rb in bands(height):
        for ca, cb in bands(width):
            street[ra:rb, ca:cb] = False
            if rng.random() < open_p:
                continue
            bh, bw = rb - ra, cb - ca
            block = np.zeros((bh, bw), dtype=bool)
            for _ in range(64):
                if block.mean() >= fill:
                    break
                h = int(rng.integers(1, bh + 1))
                w = int(rng.integers(1, bw + 1))
                r, c = int(rng.integers(0, bh - h + 1)), int(rng.integers(0, bw - w + 1))
                block[r : r + h, c : c + w] = True
            obstacles[ra:rb, ca:cb] = block
    labels = component_labels(obstacles)
    network = labels[street][0]  # the streets are one component: every cross street meets a long one
    obstacles |= labels != network  # courtyards walled in by buildings: built up
    return Grid(obstacles, name=f"city-{height}x{width}-seed-{seed}")


# ------------------------------------------------------------------------------------------- puzzle


def _connected(free: np.ndarray) -> bool:
    labels = component_labels(~free)
    return int(labels.max()) == 0


def puzzle_grid(seed: int = 0, height: int = 5, width: int = 5, min_free: int = 9, max_free: int = 20) -> Grid:
    """A small, tight map like POGEMA's 05-puzzles: ``(height, width)`` (5x5 by default) whose free cells
    form one component of ``min_free..max_free`` cells (drawn from the seed).

    Built from a perfect `maze_grid` (a tree of corridors), then cells are closed (only those whose
    closing keeps the rest connected) or opened (only next to free cells) until the drawn count is met.
    """
    height, width = _check_size(height, width)
    cells = height * width
    if not (1 <= min_free <= max_free <= cells):
        raise GeneratorError(f"need 1 <= min_free <= max_free <= {cells} (height*width), got {min_free}, {max_free}")
    rng = np.random.default_rng(seed)
    target = int(rng.integers(min_free, max_free + 1))
    base = maze_grid(height, width, wall_density=1.0, straightness=float(rng.uniform(0.0, 0.8)),
                     seed=int(rng.integers(1 << 31)))
    free = ~base.obstacles
    while int(free.sum()) > target:
        order = rng.permutation(np.flatnonzero(free.ravel()))
        for flat in order:
            trial = free.copy()
            trial.flat[flat] = False
            if _connected(trial):
                free = trial
                break
        else:  # no closable cell (cannot happen for a connected set of >= 2 cells); keep what we have
            break
    while int(free.sum()) < target:
        pad = np.pad(free, 1, constant_values=False)
        near = pad[:-2, 1:-1] | pad[2:, 1:-1] | pad[1:-1, :-2] | pad[1:-1, 2:]
        cand = np.flatnonzero((near & ~free).ravel())
        free.flat[cand[rng.integers(len(cand))]] = True
    return Grid(~free, name=f"puzzle-{height}x{width}-seed-{seed}")


# ----------------------------------------------------------------------------------- starts / goals


def _component_for(grid: Grid, start_mask: np.ndarray, goal_mask: np.ndarray, num_agents: int) -> np.ndarray:
    labels = grid.components()
    k = int(labels.max()) + 1
    flat = labels.ravel()
    ok = flat >= 0
    n_start = np.bincount(flat[ok & start_mask.ravel()], minlength=k)
    n_goal = np.bincount(flat[ok & goal_mask.ravel()], minlength=k)
    fit = np.minimum(n_start, n_goal)
    best = int(np.argmax(fit))
    if fit[best] < num_agents:
        restricted = (start_mask != ~grid.obstacles).any() or (goal_mask != ~grid.obstacles).any()
        where = "start/goal cells of any connected component" if restricted else "free cells in any connected component"
        raise GeneratorError(
            f"cannot place {num_agents} agents on {grid!r}: at most {int(fit[best])} {where} "
            f"(largest component: {int(np.bincount(flat[ok]).max())} cells)"
        )
    return labels == best


def _goals_avoiding_starts(starts: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """Give agent i the first unused cell of ``perm`` that is not ``starts[i]`` (skipped cells wait in a
    queue for later agents). The last agent may find only its own start left: it then swaps goals with
    the agent before it. Agent i's goal depends on agents 0..i only (prefix property)."""
    n = len(starts)
    goals = np.empty(n, dtype=np.int64)
    skipped: list[int] = []
    p = 0
    for i in range(n):
        s = int(starts[i])
        k = next((k for k, c in enumerate(skipped) if c != s), None)
        if k is not None:
            goals[i] = skipped.pop(k)
            continue
        if p < len(perm) and perm[p] == s:
            skipped.append(s)
            p += 1
        if p < len(perm):
            goals[i] = perm[p]
            p += 1
        elif i == 0:
            goals[i] = skipped.pop()  # a one-cell pool: the start is the only goal
        else:
            goals[i], goals[i - 1] = goals[i - 1], skipped.pop()
    return goals


def sample_starts_goals(
    grid: Grid,
    num_agents: int,
    rng: np.random.Generator | int,
    start_mask: np.ndarray | None = None,
    goal_mask: np.ndarray | None = None,
    goal_differs_from_start: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Distinct starts and distinct goals, all in one connected component: two ``(N, 2)`` int64 arrays.

    The component is the one with the most usable cells (the largest, without masks). Starts are a
    prefix of a seeded permutation of its start cells (``start_mask``, default all free), goals likewise
    of its goal cells (``goal_mask``), skipping a cell equal to the agent's own start when
    ``goal_differs_from_start`` (POGEMA never gives an agent its start as goal). Raises `GeneratorError`
    when the component cannot hold ``num_agents``.
    """
    if isinstance(num_agents, bool) or not isinstance(num_agents, (int, np.integer)) or num_agents < 1:
        raise GeneratorError(f"num_agents must be a positive integer, got {num_agents!r}")
    num_agents = int(num_agents)
    rng = np.random.default_rng(rng) if not isinstance(rng, np.random.Generator) else rng
    free = ~grid.obstacles
    smask = free if start_mask is None else np.asarray(start_mask, dtype=bool)
    gmask = free if goal_mask is None else np.asarray(goal_mask, dtype=bool)
    for what, m in (("start_mask", smask), ("goal_mask", gmask)):
        if m.shape != grid.shape:
            raise GeneratorError(f"{what} has shape {m.shape}, the grid is {grid.shape}")
    smask, gmask = smask & free, gmask & free
    comp = _component_for(grid, smask, gmask, num_agents)
    w = grid.width
    start_cells = np.flatnonzero((smask & comp).ravel())
    goal_cells = np.flatnonzero((gmask & comp).ravel())
    starts = rng.permutation(start_cells)[:num_agents]
    perm = rng.permutation(goal_cells)
    goals = perm[:num_agents].copy()
    if goal_differs_from_start and (goals == starts).any():
        goals = _goals_avoiding_starts(starts, perm)
    return np.stack([starts // w, starts % w], axis=1), np.stack([goals // w, goals % w], axis=1)


# ------------------------------------------------------------------------------------ make_instance


GRID_GENERATORS: dict[str, Callable[..., Grid]] = {
    "maze": maze_grid,
    "random": random_grid,
    "warehouse": warehouse_grid,
    "puzzle": puzzle_grid,
    "rooms": rooms_grid,
    "city": city_grid,
}
"""Grid generator of each instance kind."""


def make_instance(
    kind: str = "random",
    num_agents: int = 16,
    seed: int = 0,
    *,
    zones: bool | None = None,
    goal_sequence_length: int | None = None,
    max_episode_steps: int | None = None,
    **grid_kwargs,
) -> Instance:
    """A seeded, validated instance of ``kind`` (a key of `GRID_GENERATORS`: ``"maze"``, ``"random"``,
    ``"warehouse"``, ``"puzzle"``, ``"rooms"``, ``"city"``).

    ``grid_kwargs`` go to the kind's grid generator (`maze_grid`, `random_grid`, `warehouse_grid`,
    `puzzle_grid`), which gets ``seed`` too when it takes one. ``zones`` (warehouse only, default True):
    starts in the border zones and goals next to shelves, as POGEMA's 03-warehouse. With
    ``goal_sequence_length`` the instance is lifelong: ``goal_sequences`` of that many goals per agent
    (`railgun_env.simulator.generate_goal_sequences`; warehouse with zones: drawn from the goal zone).
    The starts/goals stream is ``default_rng([seed, 1])``, independent of the map's stream.
    """
    if kind not in GRID_GENERATORS:
        raise GeneratorError(f"unknown instance kind {kind!r}; choose one of {sorted(GRID_GENERATORS)}")
    gen = GRID_GENERATORS[kind]
    params = inspect.signature(gen).parameters
    unknown = sorted(set(grid_kwargs) - set(params))
    if unknown:
        allowed = sorted(set(params) - {"seed"}) + ["zones", "goal_sequence_length", "max_episode_steps"]
        raise GeneratorError(f"unknown argument(s) {unknown} for kind {kind!r}; allowed: {allowed}")
    if "seed" in params:
        grid_kwargs["seed"] = seed
    grid = gen(**grid_kwargs)
    if zones is None:
        zones = kind == "warehouse"
    if zones and kind != "warehouse":
        raise GeneratorError(f"zones=True is only defined for kind 'warehouse', not {kind!r}")
    start_mask = goal_mask = None
    if zones:
        start_mask, goal_mask = warehouse_zones(**grid_kwargs)
    rng = np.random.default_rng([seed, 1])
    starts, goals = sample_starts_goals(grid, num_agents, rng, start_mask, goal_mask)
    inst = Instance(grid, starts, goals, name=grid.name, seed=seed, max_episode_steps=max_episode_steps,
                    set_name=kind)
    if goal_sequence_length is not None:
        if isinstance(goal_sequence_length, bool) or not isinstance(goal_sequence_length, (int, np.integer)) \
                or goal_sequence_length < 1:
            raise GeneratorError(f"goal_sequence_length must be a positive integer, got {goal_sequence_length!r}")
        if goal_mask is not None:
            labels = grid.components()
            comp = labels == labels[starts[0, 0], starts[0, 1]]
            zone = np.argwhere(goal_mask & comp)
            inst.goal_sequences = generate_goal_sequences(inst, int(goal_sequence_length), seed, cells=zone)
        else:
            inst.goal_sequences = generate_goal_sequences(inst, int(goal_sequence_length), seed)
    return inst.validate()
