"""PIBT (Okumura et al., AIJ 2022): one numba implementation, three callers.

`pibt_core` plans one collision-free step for all agents from per-agent preference orders over the five
actions, agents taken in descending priority, with priority inheritance and backtracking, and optionally
lacam3's "swap" rule for corridors, and optionally railgun's step-aside rule (a pushed agent prefers cells
off its pusher's way once it cannot get closer to its own goal). It is called by

- `PIBTPolicy` (the PIBT baseline; preferences = ascending cost-to-go with a seeded random tie-break),
- `pibt_step` (the policy shield: preferences from a learned policy's scores, see `preferences_from_scores`),
- `railgun_policy.planners.lacam` (the configuration generator, with some agents' next cells fixed).

Cells are flat indices ``row * W + col``. The neighbour table ``nbr`` ``(H*W, 5)`` int32 holds, for each
cell and action, the cell the action leads to, or -1 when it leaves the map or hits an obstacle.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from railgun_env.baselines import as_agent_state
from railgun_env.distance import UNREACHABLE, DistanceStore, closer, distance_store, pack_codes
from railgun_env.grid import MOVES, NUM_ACTIONS

from .push_cost import PushPrices, distance_move_costs

NO_CELL = -1


class PreferenceError(ValueError):
    """Preference orders or scores of the wrong shape or content."""


# ----------------------------------------------------------------------------------------- tables


def neighbor_table(obstacles: np.ndarray) -> np.ndarray:
    """``(H*W, 5)`` int32: the flat cell reached from each cell by each action, -1 if blocked/off-map.

    Column 0 (wait) holds the cell itself for free cells (-1 for obstacle cells).
    """
    obstacles = np.asarray(obstacles, dtype=bool)
    h, w = obstacles.shape
    rr, cc = np.divmod(np.arange(h * w), w)
    out = np.full((h * w, NUM_ACTIONS), NO_CELL, dtype=np.int32)
    for a in range(NUM_ACTIONS):
        nr, nc = rr + MOVES[a, 0], cc + MOVES[a, 1]
        ok = (nr >= 0) & (nr < h) & (nc >= 0) & (nc < w)
        ok[ok] = ~obstacles[nr[ok], nc[ok]]
        ok &= ~obstacles.ravel()
        out[ok, a] = (nr[ok] * w + nc[ok]).astype(np.int32)
    return out


def degrees(nbr: np.ndarray) -> np.ndarray:
    """``(H*W,)`` int32: number of free 4-neighbours of each cell."""
    return (nbr[:, 1:] >= 0).sum(axis=1).astype(np.int32)


# ----------------------------------------------------------------------------------------- grouped arguments
#
# The kernels take their arrays in four groups (numba compiles namedtuples of arrays like plain arguments):


class Graph(NamedTuple):
    """The map: ``nbr`` ``(V, 5)`` int32 (`neighbor_table`) and ``deg`` ``(V,)`` int32 (`degrees`)."""

    nbr: np.ndarray
    deg: np.ndarray


class Agents(NamedTuple):
    """The agents of one step: ``cur`` ``(N,)`` int32 cells, ``prefs`` ``(N, 5)`` action orders (rows are
    permutations of 0..4, most preferred first), ``swap`` / ``aside`` ``(N,)`` bool: whether each agent applies
    lacam3's swap rule and, when pushed, railgun's step-aside rule."""

    cur: np.ndarray
    prefs: np.ndarray
    swap: np.ndarray
    aside: np.ndarray


class CostToGo(NamedTuple):
    """Each agent's cost-to-go, for the swap and step-aside rules (unused otherwise: any ``(1, 1)`` ``codes``):
    ``codes`` a packed 2-bit field pool (`railgun_env.distance.DistanceStore.codes`), ``row`` ``(N,)`` int64 the
    field of each agent's goal, ``goal`` ``(N,)`` int32 goal cells. Only adjacent cells are ever compared
    (`railgun_env.distance.closer`)."""

    codes: np.ndarray
    row: np.ndarray
    goal: np.ndarray


class Scratch(NamedTuple):
    """Work arrays of one step: ``occ_now`` / ``occ_next`` ``(V,)`` int32 the agent at each current / next cell
    (-1 filled; ``occ_now`` set from ``cur`` by the caller), ``cands`` ``(N, 5)`` each agent's candidate cells in
    order, ``swap_with`` ``(N,)`` its swap partner, ``stack_agent`` / ``stack_k`` ``(N,)`` the explicit stack."""

    occ_now: np.ndarray
    occ_next: np.ndarray
    cands: np.ndarray
    swap_with: np.ndarray
    stack_agent: np.ndarray
    stack_k: np.ndarray


def make_scratch(num_agents: int, num_cells: int) -> Scratch:
    """Fresh `Scratch` for ``num_agents`` agents on ``num_cells`` cells."""
    return Scratch(np.full(num_cells, -1, np.int32), np.full(num_cells, -1, np.int32),
                   np.empty((num_agents, 5), np.int32), np.full(num_agents, -1, np.int32),
                   np.empty(num_agents, np.int32), np.empty(num_agents, np.int32))


# ----------------------------------------------------------------------------------------- swap rule (lacam3)


@nb.njit(cache=True, nogil=True)
def _pull_count(v_pusher, v_puller, g, occ_now, goal):
    """Free neighbours of ``v_puller`` into which it could be pulled (not ``v_pusher``, not a dead end
    holding an agent on its goal); returns (count, the last such neighbour)."""
    n = g.deg[v_puller]
    tmp = -1
    for a in range(1, 5):
        u = g.nbr[v_puller, a]
        if u < 0:
            continue
        ag = occ_now[u]
        if u == v_pusher or (g.deg[u] == 1 and ag >= 0 and goal[ag] == u):
            n -= 1
        else:
            tmp = u
    return n, tmp


@nb.njit(cache=True, nogil=True)
def _swap_required(pusher, puller, v_pusher, v_puller, g, d, occ_now):
    """Whether ``pusher`` (at ``v_pusher``) and ``puller`` (at ``v_puller``) must exchange places along a
    corridor to progress (simulated push along the corridor)."""
    steps = 0
    limit = g.nbr.shape[0]
    while closer(d.codes, d.row[pusher], v_puller, v_pusher) and steps < limit:
        steps += 1
        n, tmp = _pull_count(v_pusher, v_puller, g, occ_now, d.goal)
        if n >= 2:
            return False  # a branch: the agents can pass each other without a swap
        if n <= 0:
            break
        v_pusher = v_puller
        v_puller = tmp
    return closer(d.codes, d.row[puller], v_pusher, v_puller) and (
        v_pusher == d.goal[pusher] or closer(d.codes, d.row[pusher], v_puller, v_pusher)
    )


@nb.njit(cache=True, nogil=True)
def _swap_possible(v_pusher_origin, v_puller_origin, g, occ_now, goal):
    """Whether pulling from ``v_puller_origin`` away from ``v_pusher_origin`` reaches a branch."""
    v_pusher = v_pusher_origin
    v_puller = v_puller_origin
    steps = 0
    limit = g.nbr.shape[0]
    while v_puller != v_pusher_origin and steps < limit:
        steps += 1
        n, tmp = _pull_count(v_pusher, v_puller, g, occ_now, goal)
        if n >= 2:
            return True
        if n <= 0:
            return False
        v_pusher = v_puller
        v_puller = tmp
    return False


@nb.njit(cache=True, nogil=True)
def _swap_agent(i, g, a, d, nxt, s):
    """The agent that ``i`` should swap with (and pull after itself), or -1."""
    cur, occ_now = a.cur, s.occ_now
    c0 = s.cands[i, 0]
    if c0 == cur[i]:
        return -1
    aj = occ_now[c0]
    if aj >= 0 and nxt[aj] < 0:
        if _swap_required(i, aj, cur[i], cur[aj], g, d, occ_now) and _swap_possible(cur[aj], cur[i], g, occ_now, d.goal):
            return aj
    for k in range(1, 5):
        u = g.nbr[cur[i], k]
        if u < 0:
            continue
        ak = occ_now[u]
        if ak < 0 or c0 == cur[ak]:
            continue
        if _swap_required(ak, i, cur[i], c0, g, d, occ_now) and _swap_possible(c0, cur[i], g, occ_now, d.goal):
            return ak
    return -1


# ----------------------------------------------------------------------------------------- PIBT


@nb.njit(cache=True, nogil=True)
def _prepare(i, g, a, d, nxt, s):
    """Fill ``cands[i]`` with i's reachable next cells in preference order (-1 padded); apply the swap rule
    (a swapping agent tries its cells in reverse order, its partner is pulled into its cell, `_pull_partner`)."""
    cands = s.cands
    k = 0
    for j in range(5):
        u = g.nbr[a.cur[i], a.prefs[i, j]]
        if u >= 0:
            cands[i, k] = u
            k += 1
    for j in range(k, 5):
        cands[i, j] = -1
    s.swap_with[i] = -1
    if a.swap[i] and k > 1:
        sa = _swap_agent(i, g, a, d, nxt, s)
        if sa >= 0:
            s.swap_with[i] = sa
            for j in range(k // 2):
                t = cands[i, j]
                cands[i, j] = cands[i, k - 1 - j]
                cands[i, k - 1 - j] = t


@nb.njit(cache=True, nogil=True)
def _step_aside(j, pusher, entered, d, cands):
    """Reorder the candidates of agent ``j``, pushed out of cell ``entered`` by agent ``pusher``, in three
    groups, each in j's own order: the cells that bring j closer to its goal, then the cells that bring the
    pusher no closer to its goal than ``entered`` (off its way), then the rest. A pushed agent that moves on
    along its pusher's way is pushed again at the next step; one that steps aside lets it pass. Plain PIBT
    keeps j's order; this rule is railgun's (the shield's default, and ``pibt-aside``). Candidates are
    ``entered`` or its neighbours, so the comparisons are between adjacent cells."""
    tmp = np.empty(5, dtype=np.int32)
    k = 0
    for group in range(3):
        for a in range(5):
            c = cands[j, a]
            if c < 0:
                continue
            if closer(d.codes, d.row[j], c, entered):
                grp = 0
            elif not closer(d.codes, d.row[pusher], c, entered):
                grp = 1
            else:
                grp = 2
            if grp == group:
                tmp[k] = c
                k += 1
    for a in range(k):
        cands[j, a] = tmp[a]


@nb.njit(cache=True, nogil=True)
def _pull_partner(i, k, cur, nxt, s):
    """After agent ``i`` secured ``cands[i, k]``: if it is swapping (``swap_with[i]``, its reversed first choice
    ``k == 0``) and its partner is unplanned, the partner takes i's current cell."""
    sa = s.swap_with[i]
    if k == 0 and sa >= 0 and nxt[sa] < 0 and s.occ_next[cur[i]] < 0:
        s.occ_next[cur[i]] = sa
        nxt[sa] = cur[i]


@nb.njit(cache=True, nogil=True)
def _pibt_agent(root, g, a, d, nxt, s):
    """PIBT's recursive ``PIBT(i)`` for one unplanned agent, with priority inheritance and backtracking.
    Returns whether ``root`` found a next cell without displacing anyone it could not move.

    The recursion is unrolled onto an explicit stack (no depth limit, no call overhead). A frame is an agent
    ``stack_agent[t]`` and the index ``stack_k[t]`` of the candidate it is trying. In the paper's terms:
    taking candidate ``u`` reserves it (``occ_next[u] = i``); if an unplanned agent ``ak`` stands on ``u``, the
    call ``PIBT(ak)`` is a push of a new frame (``ak`` inherits i's priority); the call's result is ``ret``
    when the frame below resumes: True keeps ``u``, False makes ``i`` try its next candidate. A frame with no
    candidate left stays in place and returns False."""
    cur, occ_now, occ_next, cands = a.cur, s.occ_now, s.occ_next, s.cands
    st_a, st_k = s.stack_agent, s.stack_k
    _prepare(root, g, a, d, nxt, s)
    st_a[0] = root
    st_k[0] = 0
    top = 1
    ret = False
    resume = False
    while top > 0:
        i = st_a[top - 1]
        k = st_k[top - 1]
        if resume:
            resume = False
            if ret:  # the pushed agent moved away: i keeps cands[i, k]
                _pull_partner(i, k, cur, nxt, s)
                top -= 1
                resume = True
                continue
            k += 1
        descended = False
        success = False
        while k < 5:
            u = cands[i, k]
            if u < 0:
                break
            if occ_next[u] >= 0:
                k += 1
                continue
            ak = occ_now[u]
            if ak >= 0 and nxt[ak] == cur[i]:  # would swap with an agent already planned
                k += 1
                continue
            occ_next[u] = i
            nxt[i] = u
            if ak >= 0 and u != cur[i] and nxt[ak] < 0:  # push ak: call PIBT(ak)
                st_k[top - 1] = k
                _prepare(ak, g, a, d, nxt, s)
                if a.aside[ak] and s.swap_with[ak] < 0:
                    _step_aside(ak, i, u, d, cands)
                st_a[top] = ak
                st_k[top] = 0
                top += 1
                descended = True
                break
            success = True
            break
        if descended:
            continue
        if success:
            _pull_partner(i, k, cur, nxt, s)
            ret = True
        else:
            occ_next[cur[i]] = i
            nxt[i] = cur[i]
            ret = False
        top -= 1
        resume = True
    return ret


@nb.njit(cache=True, nogil=True)
def pibt_core(g, a, d, order, nxt, s, stop_on_failure):
    """Plan one PIBT step. THE PIBT implementation: every caller goes through here.

    Args (N agents, V cells): ``g`` `Graph`, ``a`` `Agents`, ``d`` `CostToGo`, ``order`` ``(N,)`` agents in
    descending priority, ``nxt`` ``(N,)`` int32 in/out: -1 for agents to plan, a cell for agents whose next
    cell is fixed (their ``occ_next`` entries already set); on return every agent's next cell. ``s``
    `Scratch`. ``stop_on_failure``: return as soon as an agent at the top level fails (LaCAM: the
    configuration is then invalid because a fixed agent moves into a cell that cannot be vacated).
    Returns True when no top-level agent failed.
    """
    ok = True
    for idx in range(a.cur.shape[0]):
        i = order[idx]
        if nxt[i] >= 0:
            continue
        if not _pibt_agent(i, g, a, d, nxt, s):
            ok = False
            if stop_on_failure:
                return False
    return ok


@nb.njit(cache=True, nogil=True)
def _pibt_step_kernel(g, a, d, order, fixed, active, nxt):
    """Stand-alone step: fresh scratch arrays, fixed agents placed (False if two of them conflict), then
    `pibt_core`. Returns ok. ``active`` ``(N,)`` bool: the agents on the map; the others (removed under
    ``on_target="finish"``) occupy no cell, are never pushed and wait (``nxt[i] = cur[i]``), so the step is
    the one planned for the active agents alone, in the same order."""
    n = a.cur.shape[0]
    v = g.nbr.shape[0]
    s = Scratch(np.full(v, -1, dtype=np.int32), np.full(v, -1, dtype=np.int32), np.empty((n, 5), dtype=np.int32),
                np.full(n, -1, dtype=np.int32), np.empty(n, dtype=np.int32), np.empty(n, dtype=np.int32))
    cur = a.cur
    for i in range(n):
        if active[i]:
            s.occ_now[cur[i]] = i
            nxt[i] = -1
        else:
            nxt[i] = cur[i]  # planned already: pibt_core skips it; occ_next stays free for the others
    for i in range(n):
        if fixed[i] >= 0 and active[i]:
            j = s.occ_now[fixed[i]]
            if s.occ_next[fixed[i]] >= 0 or (j >= 0 and j != i and fixed[j] == cur[i]):
                return False  # two fixed agents in one cell, or swapping
            nxt[i] = fixed[i]
            s.occ_next[fixed[i]] = i
    return pibt_core(g, a, d, order, nxt, s, False)


@nb.njit(cache=True, nogil=True)
def distance_preferences_kernel(cur, nbr, costs, tie, prefs):
    """Fill ``prefs`` ``(N, 5)`` with actions in ascending ``costs[i, a] + tie[i, a]`` order (blocked actions
    last, by ``tie``); ``costs`` ``(N, 5)`` the cost-to-go after each action (`neighbour_costs`), ``tie``
    ``(N, 5)`` in [0, 1)."""
    n = cur.shape[0]
    key = np.empty(5, dtype=np.float64)
    big = np.float64(UNREACHABLE) * 4.0
    for i in range(n):
        for a in range(5):
            u = nbr[cur[i], a]
            key[a] = (big if u < 0 else np.float64(costs[i, a])) + tie[i, a]
            prefs[i, a] = a
        for a in range(1, 5):  # insertion sort of 5 keys
            j = a
            while j > 0 and key[prefs[i, j - 1]] > key[prefs[i, j]]:
                t = prefs[i, j - 1]
                prefs[i, j - 1] = prefs[i, j]
                prefs[i, j] = t
                j -= 1


# ----------------------------------------------------------------------------------------- Python API


def preferences_from_scores(scores: np.ndarray, sample: bool = False, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """Turn an ``(N, 5)`` score or probability array into ``(N, 5)`` int64 action orders.

    ``sample=False``: descending score (ties by action index). ``sample=True``: the scores are
    probabilities (non-negative, rows need not sum to 1) and each row is an order sampled without
    replacement (Gumbel top-k); actions of probability 0 come last, in random order.
    """
    s = np.asarray(scores, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != NUM_ACTIONS:
        raise PreferenceError(f"scores must have shape (N, 5), got {s.shape}")
    if not sample:
        if np.isnan(s).any():
            raise PreferenceError("scores contain NaN")
        return np.argsort(-s, axis=1, kind="stable").astype(np.int64)
    if (s < 0).any() or not np.isfinite(s).all():
        raise PreferenceError("sampling needs finite, non-negative probabilities")
    rng = np.random.default_rng(rng)
    g = rng.gumbel(size=s.shape)
    # log of the smallest positive double is about -745: zero-probability actions (key g - 1e4) come last
    key = np.where(s > 0, np.log(np.where(s > 0, s, 1.0)) + g, g - 1e4)
    return np.argsort(-key, axis=1, kind="stable").astype(np.int64)


def priority_order(priorities: np.ndarray) -> np.ndarray:
    """Agents in descending priority (ties by index): ``(N,)`` int64."""
    return np.argsort(-np.asarray(priorities, dtype=np.float64), kind="stable").astype(np.int64)


def _check_prefs(prefs: np.ndarray, n: int) -> np.ndarray:
    p = np.ascontiguousarray(prefs, dtype=np.int64)
    if p.shape != (n, NUM_ACTIONS):
        raise PreferenceError(f"preferences must have shape ({n}, 5), got {p.shape}")
    if not (np.sort(p, axis=1) == np.arange(NUM_ACTIONS)).all():
        bad = int(np.flatnonzero(~(np.sort(p, axis=1) == np.arange(NUM_ACTIONS)).all(axis=1))[0])
        raise PreferenceError(f"preferences of agent {bad} are not a permutation of 0..4: {p[bad].tolist()}")
    return p


def actions_from_moves(positions: np.ndarray, next_positions: np.ndarray) -> np.ndarray:
    """The actions that take ``positions`` ``(..., 2)`` to ``next_positions`` (4-neighbours or the same
    cells): int64 of shape ``(...)``; e.g. ``(N, 2)`` -> ``(N,)``, or ``paths[:-1], paths[1:]`` -> ``(T, N)``.
    Raises ValueError for any other move."""
    pos = np.asarray(positions, dtype=np.int64)
    nxt = np.asarray(next_positions, dtype=np.int64)
    d = nxt - pos
    bad = np.abs(d).sum(axis=-1) > 1
    if bad.any():
        idx = tuple(int(x) for x in np.argwhere(bad)[0])
        raise ValueError(f"move {idx} from {pos[idx].tolist()} to {nxt[idx].tolist()} is not to a neighbour")
    table = np.full(9, -1, dtype=np.int64)
    for a, (dr, dc) in enumerate(MOVES):
        table[(dr + 1) * 3 + (dc + 1)] = a
    return table[(d[..., 0] + 1) * 3 + (d[..., 1] + 1)]


def _agent_mask(value: bool | np.ndarray, n: int, name: str) -> np.ndarray:
    """A bool or an ``(n,)`` bool array as an ``(n,)`` bool array."""
    mask = np.asarray(value, dtype=np.bool_)
    if mask.ndim == 0:
        mask = np.full(n, bool(mask))
    if mask.shape != (n,):
        raise ValueError(f"{name} must be a bool or an ({n},) bool array, got shape {mask.shape}")
    return mask


def pibt_step(
    obstacles: np.ndarray,
    positions: np.ndarray,
    preferences: np.ndarray,
    priorities: np.ndarray,
    fixed: np.ndarray | None = None,
    goals: np.ndarray | None = None,
    dist: np.ndarray | None = None,
    swap: bool | np.ndarray = False,
    nbr: np.ndarray | None = None,
    aside: bool | np.ndarray = False,
    distances: DistanceStore | None = None,
    active: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One collision-free PIBT step (the policy shield's entry point).

    Args:
        obstacles: ``(H, W)`` bool.
        positions: ``(N, 2)`` free (row, col) cells, distinct among the active agents.
        preferences: ``(N, 5)`` action orders (see `preferences_from_scores`).
        priorities: ``(N,)`` float; higher plans first.
        fixed: optional ``(N, 2)`` next cells to impose (rows of -1 = free); must be neighbours or stays.
        goals: ``(N, 2)`` goals (needed with ``swap``, and with ``distances``).
        dist, distances: the agents' cost-to-go (needed with ``swap`` or ``aside``): ``dist`` ``(N, H, W)`` or
            ``(N, H*W)`` dense fields (small instances), or ``distances`` the grid's
            `railgun_env.distance.DistanceStore` (no per-agent map array).
        swap: apply lacam3's swap rule (meaningful with distance-based preferences); a ``(N,)`` bool array
            applies it for some agents only.
        nbr: a precomputed `neighbor_table` of ``obstacles`` (saves time when called every step).
        aside: a pushed agent tries the cells that bring it closer to its goal first, then the cells off its
            pusher's way, so it steps aside instead of being pushed along (`_step_aside`); bool or ``(N,)``.
        active: optional ``(N,)`` bool, the agents on the map (default all; ``Simulator.active``): the others
            (removed under ``on_target="finish"``) occupy no cell, are never pushed and wait; their
            priorities, preferences and goals do not change the step, and they take no fixed cell.
    Returns ``(next_positions (N, 2) int64, actions (N,) int64)``; no vertex or swap conflicts among the active
    agents, every move to a free neighbour or a wait. Raises ValueError if the fixed cells conflict among
    themselves.
    """
    obstacles = np.asarray(obstacles, dtype=bool)
    h, w = obstacles.shape
    pos = np.asarray(positions, dtype=np.int64).reshape(-1, 2)
    n = len(pos)
    cur = (pos[:, 0] * w + pos[:, 1]).astype(np.int32)
    on_map = _agent_mask(True if active is None else active, n, "active")
    live = np.flatnonzero(on_map)
    if nbr is None:
        nbr = neighbor_table(obstacles)
    if (nbr[cur[live], 0] < 0).any():
        bad = int(live[np.flatnonzero(nbr[cur[live], 0] < 0)[0]])
        raise ValueError(f"agent {bad} stands on an obstacle at {pos[bad].tolist()}")
    if len(np.unique(cur[live])) != len(live):
        raise ValueError("two agents on the map share a cell")
    prefs = _check_prefs(preferences, n)
    pri = np.asarray(priorities, dtype=np.float64)
    if pri.shape != (n,):
        raise ValueError(f"priorities must have shape ({n},), got {pri.shape}")
    order = priority_order(pri)
    fix = np.full(n, -1, dtype=np.int32)
    if fixed is not None:
        f = np.asarray(fixed, dtype=np.int64).reshape(n, 2)
        sel = f[:, 0] >= 0
        if (sel & ~on_map).any():
            raise ValueError(f"agent {int(np.flatnonzero(sel & ~on_map)[0])} is off the map (not active) but has a fixed cell")
        fix[sel] = (f[sel, 0] * w + f[sel, 1]).astype(np.int32)
        ok = (nbr[cur[sel]] == fix[sel][:, None]).any(axis=1)
        if not ok.all():
            bad = int(np.flatnonzero(sel)[np.flatnonzero(~ok)[0]])
            raise ValueError(f"fixed next cell of agent {bad} is not a free neighbour of its cell")
    swap_mask, aside_mask = _agent_mask(swap, n, "swap"), _agent_mask(aside, n, "aside")
    cost = CostToGo(np.zeros((1, 1), dtype=np.uint8), np.zeros(n, dtype=np.int64), np.full(n, -1, dtype=np.int32))
    if (swap_mask & on_map).any() or (aside_mask & on_map).any():
        if dist is None and distances is None:
            raise ValueError("the swap rule and stepping aside need dist (or distances)")
        if goals is None and ((swap_mask & on_map).any() or distances is not None):
            raise ValueError("the swap rule and distances need the goals")
        goal_cell = np.full(n, -1, dtype=np.int32)
        if goals is not None:
            g = np.asarray(goals, dtype=np.int64).reshape(n, 2)
            goal_cell = (g[:, 0] * w + g[:, 1]).astype(np.int32)
        if distances is not None:
            rows = np.zeros(n, dtype=np.int64)  # removed agents' rows are never read
            rows[live] = distances.slots(goal_cell[live])  # may grow the pool: read ``codes`` afterwards
            cost = CostToGo(distances.codes, rows, goal_cell)
        else:
            cost = CostToGo(pack_codes(np.asarray(dist, dtype=np.int32).reshape(n, h * w)), np.arange(n, dtype=np.int64),
                            goal_cell)
    nxt = np.empty(n, dtype=np.int32)
    ok = _pibt_step_kernel(Graph(nbr, degrees(nbr)), Agents(cur, prefs, swap_mask, aside_mask), cost, order, fix,
                           on_map, nxt)
    if not ok and fixed is not None:
        # with fixed agents a failure may leave a conflict: report it instead of returning it
        if (nxt < 0).any() or len(np.unique(nxt[live])) < len(live):
            raise ValueError("the fixed next cells cannot be completed to a collision-free configuration")
    nxt64 = nxt.astype(np.int64)
    new_pos = np.stack([nxt64 // w, nxt64 % w], axis=1)
    return new_pos, actions_from_moves(pos, new_pos)


# ----------------------------------------------------------------------------------------- baseline policy


def initial_priorities(initial_dist: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Tie-break part of PIBT priorities, in [0, 1): by initial distance to goal, then a seeded random value."""
    d = np.minimum(np.asarray(initial_dist, dtype=np.float64), float(UNREACHABLE))
    return (d + rng.random(len(d))) / (d.max(initial=0.0) + 1.0)


def update_priorities(priorities: np.ndarray, on_goal: np.ndarray) -> np.ndarray:
    """PIBT's update: +1 for agents off their goal, back to the tie-break fraction for agents on it."""
    return np.where(on_goal, priorities - np.floor(priorities), priorities + 1.0)


class PIBTPolicy:
    """The PIBT baseline as a step-wise policy: ``act(state) -> (N,)`` actions.

    ``state`` is anything `railgun_env.baselines.as_agent_state` reads: a `Simulator`, a Railgun env, a
    Gymnasium observation dict or ``(obstacles, positions, goals)``. The current goals are read at every
    step (lifelong runs hand out new ones). Preferences: ascending cost-to-go (the grid's
    `railgun_env.distance.DistanceStore`), seeded random tie-break, and lacam3's swap rule unless
    ``swap=False``; ``aside=True`` lets pushed agents step aside (see `pibt_step`; off by default: the
    baseline is plain PIBT). ``push_cost`` > 0 orders the moves by the shield's push prices instead of distances
    (`push_cost.PushPrices`, ``push_radius``; the ``pibt-priced`` ablation). Priorities persist across steps;
    `reset` (or a simulator at ``t == 0``) starts a new episode. The joint action is collision-free. Memory and
    work per step are O(N + H*W).
    """

    def __init__(self, seed: int = 0, swap: bool = True, aside: bool = False, push_cost: float = 0.0,
                 push_radius: int = 16) -> None:
        self.seed = seed
        self.swap = swap
        self.aside = aside
        self.push_cost, self.push_radius = float(push_cost), int(push_radius)
        self._obstacles: np.ndarray | None = None
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Forget priorities and restart the tie-break stream (from ``seed`` if given)."""
        if seed is not None:
            self.seed = seed
        self.rng = np.random.default_rng(self.seed)
        self.priorities: np.ndarray | None = None
        self._push = PushPrices(self.push_cost, self.push_radius) if self.push_cost > 0 else None
        self._clock = 0

    def continue_from(self, priorities: np.ndarray, goal_cells: np.ndarray) -> None:
        """Go on with an episode whose agents have PIBT ``priorities`` ``(N,)`` and flat ``goal_cells`` ``(N,)``
        (the next `act_cells` without ``new_episode`` updates them as after any step)."""
        self.priorities = np.asarray(priorities, dtype=np.float64).copy()
        self._last_goals = np.asarray(goal_cells, dtype=np.int32).copy()

    def act(self, state) -> np.ndarray:
        """Joint action ``(N,)`` int64; agents off the map (``state``'s ``active``, ``on_target="finish"``) wait."""
        st = as_agent_state(state)
        return self.act_cells(st.obstacles, st.cells, st.goal_cells, st.distances, new_episode=st.t == 0,
                              active=st.active)

    def act_cells(self, obstacles: np.ndarray, cells: np.ndarray, goal_cells: np.ndarray,
                  distances: DistanceStore | None = None, new_episode: bool = False,
                  active: np.ndarray | None = None, preferences: np.ndarray | None = None) -> np.ndarray:
        """Actions ``(N,)`` for agents at flat ``cells`` ``(N,)`` heading to flat ``goal_cells`` ``(N,)``; ``active``
        ``(N,)`` bool: the agents on the map (default all); the others wait off the map (`pibt_step`) and keep
        the priorities they had when they left it. ``preferences`` ``(N, 5)``: action orders to plan with instead
        of the distance orders (a guide's; the priorities, swap and step-aside rules stay PIBT's)."""
        if self._obstacles is None or not (self._obstacles is obstacles or np.array_equal(self._obstacles, obstacles)):
            self._obstacles = obstacles
            nbr = neighbor_table(obstacles)
            self._graph = Graph(nbr, degrees(nbr))
        store = distances if distances is not None else distance_store(obstacles)
        w = obstacles.shape[1]
        n = len(cells)
        goal_cell = np.asarray(goal_cells, dtype=np.int32)
        cur = np.asarray(cells, dtype=np.int32)
        on_map = _agent_mask(True if active is None else active, n, "active")
        live = slice(None) if on_map.all() else np.flatnonzero(on_map)
        fresh = new_episode or self.priorities is None or len(self.priorities) != n
        if fresh:
            costs = store.neighbour_costs(goal_cell, cur)
            self.priorities = initial_priorities(costs[:, 0], self.rng)
            self._last_goals = goal_cell.copy()
            costs = costs[live]
        else:
            costs = store.neighbour_costs(goal_cell[live], cur[live])
            # an agent reached its goal if it stands on it, or (lifelong) if it was handed a new one
            reached = (cur == goal_cell) | (goal_cell != self._last_goals)
            self.priorities = np.where(on_map, update_priorities(self.priorities, reached), self.priorities)
            self._last_goals = np.where(on_map, goal_cell, self._last_goals)
        k = len(costs)
        self._clock = 0 if fresh else self._clock + 1
        if preferences is not None:
            prefs = _check_prefs(preferences, n)
        else:
            tie = self.rng.random((k, 5))
            if self._push is not None:  # priced costs (not integers): the tie-break stays below their steps
                base = distance_move_costs(store, self._graph.nbr, goal_cell, cur)
                costs = self._push.move_costs(store, self._graph.nbr, cur, goal_cell, self._clock, base,
                                              active=on_map, new_episode=fresh)[live]
                tie = tie * 1e-3
            prefs = np.tile(np.arange(5, dtype=np.int64), (n, 1))  # removed agents' rows are never read
            live_prefs = np.empty((k, 5), dtype=np.int64)
            distance_preferences_kernel(cur[live], self._graph.nbr, costs, tie, live_prefs)
            prefs[live] = live_prefs
        rows = np.zeros(n, dtype=np.int64)
        rows[live] = store.slots(goal_cell[live])  # may grow the pool: read ``codes`` afterwards
        nxt = np.empty(n, dtype=np.int32)
        agents = Agents(cur, prefs, np.full(n, self.swap), np.full(n, self.aside))
        _pibt_step_kernel(self._graph, agents, CostToGo(store.codes, rows, goal_cell), priority_order(self.priorities),
                          np.full(n, -1, dtype=np.int32), on_map, nxt)
        cur64, nxt64 = cur.astype(np.int64), nxt.astype(np.int64)
        return actions_from_moves(np.stack([cur64 // w, cur64 % w], axis=1), np.stack([nxt64 // w, nxt64 % w], axis=1))
