"""Cost-to-go with a price on pushing settled agents (the shield's ``push_cost`` routing).

In one-shot MAPF an agent's cost runs to its final arrival, so pushing an agent that reached its goal ``s`` steps
ago costs that agent about ``s + 2`` steps (it leaves, and comes back two steps later at the earliest), while the
pusher may have a detour of a few steps. PIBT sees only distances and gives settled agents the lowest priority,
so agents in transit push them whatever the price: on the POGEMA dev sets most of the shield's sum of costs above
LaCAM's comes from such late pushes (docs/results.md, "Where the shield's SoC goes").

`move_costs_with_push_prices` gives each agent its cost-to-go on a grid where entering cell ``x`` costs
``1 + price[x]``, computed locally: a Dijkstra over the cells within ``radius`` steps of the agent, seeded at the
goal, if inside, with 0 and at the ball's rim with the distance to the goal plus the prices of the ball's priced
cells nearer the goal than that rim cell (its shortest way on may pass them; a rim cell nearer the goal than all
of them cannot, so its seed is exact). Without that surcharge an agent facing a price with no way around it would
walk out to the rim, the price out of sight. Prices beyond the rim are left out. An agent with no priced cell
in its ball that is next to it or nearer its goal than itself gets its distances (exact then) and is skipped.
Distance preferences built on it detour where a detour is cheaper than the push it avoids, and push where there
is no cheaper way (the cost stays finite wherever the distance is).
"""

from __future__ import annotations

import numba
import numpy as np

from railgun_env.distance import UNREACHABLE, DistanceStore, step_delta

INF = np.inf


@numba.njit(cache=True)
def _push(keys, vals, n, key, val):
    """Add (key, val) to the binary min-heap in ``keys[:n]``, ``vals[:n]``; returns the new size."""
    j = n
    while j > 0:
        parent = (j - 1) // 2
        if keys[parent] <= key:
            break
        keys[j], vals[j] = keys[parent], vals[parent]
        j = parent
    keys[j], vals[j] = key, val
    return n + 1


@numba.njit(cache=True)
def _pop(keys, vals, n):
    """Remove the least key of the heap of size ``n``: (key, val, new size)."""
    key, val = keys[0], vals[0]
    n -= 1
    last_key, last_val = keys[n], vals[n]
    j = 0
    while True:
        child = 2 * j + 1
        if child >= n:
            break
        if child + 1 < n and keys[child + 1] < keys[child]:
            child += 1
        if keys[child] >= last_key:
            break
        keys[j], vals[j] = keys[child], vals[child]
        j = child
    if n > 0:
        keys[j], vals[j] = last_key, last_val
    return key, val, n


@numba.njit(cache=True)
def _agent_move_costs(nbr, price, codes, row, start, here, radius, width, out_row):
    """One agent's priced move costs into ``out_row`` (5,), left as they are when no price matters to it."""
    n_actions = nbr.shape[1]
    side = 2 * radius + 1  # the ball lies in the (side x side) square around the agent
    r0, c0 = start // width - radius, start % width - radius
    local = np.full(side * side, -1, np.int64)  # square cell -> index in the ball
    ball = np.empty(side * side, np.int64)
    hop = np.empty(side * side, np.int64)
    rel = np.empty(side * side, np.int64)  # distance to the goal minus the agent's
    # the ball: breadth-first from the agent up to radius steps, with each cell's relative distance
    size = 1
    ball[0], hop[0], rel[0] = start, 0, 0
    local[radius * side + radius] = 0
    priced = False
    head = 0
    while head < size:
        x = ball[head]
        if hop[head] < radius:
            for a in range(1, n_actions):
                y = nbr[x, a]
                if y >= 0:
                    sq = (y // width - r0) * side + (y % width - c0)
                    if local[sq] < 0:
                        local[sq] = size
                        ball[size], hop[size] = y, hop[head] + 1
                        rel[size] = rel[head] + step_delta(codes, row, x, y)
                        # a priced cell no nearer the goal than the agent and not next to it is on none of
                        # the cheapest ways from the agent's cell or its neighbours: with no other, the
                        # costs are the plain distances
                        if price[y] > 0 and (rel[size] < 0 or hop[size] == 1):
                            priced = True
                        size += 1
        head += 1
    if not priced:
        return
    # the ball's priced cells by distance to the goal, with the running sum of their prices
    priced_rel = np.empty(size, np.int64)
    priced_price = np.empty(size, np.float64)
    n_priced = 0
    for k in range(size):
        if price[ball[k]] > 0:
            priced_rel[n_priced] = rel[k]
            priced_price[n_priced] = price[ball[k]]
            n_priced += 1
    order = np.argsort(priced_rel[:n_priced])
    sorted_rel = priced_rel[:n_priced][order]
    running = np.zeros(n_priced + 1)
    for m in range(n_priced):
        running[m + 1] = running[m] + priced_price[order[m]]
    # reverse Dijkstra from the goal (if inside) and the rim, inside the ball. A rim cell's cost is its
    # distance to the goal, plus the prices of the ball's priced cells nearer the goal than it: its shortest
    # way on may pass them (a rim cell nearer than all of them cannot), so walking out to the rim is no way
    # around a price
    cost = np.full(size, INF)
    done = np.zeros(size, np.bool_)
    keys = np.empty(5 * size + 1, np.float64)  # each cell enters once as a seed and once per relaxation
    vals = np.empty(5 * size + 1, np.int64)
    n_heap = 0
    for k in range(size):
        if rel[k] == -here:
            cost[k] = float(rel[k])
        elif hop[k] == radius:
            cost[k] = float(rel[k]) + running[np.searchsorted(sorted_rel, rel[k])]
        if cost[k] < INF:
            n_heap = _push(keys, vals, n_heap, cost[k], k)
    while n_heap > 0:
        c, k, n_heap = _pop(keys, vals, n_heap)
        if done[k]:
            continue
        done[k] = True
        x = ball[k]
        step = 1.0 + price[x]  # the cost of entering x from a neighbour
        for a in range(1, n_actions):
            y = nbr[x, a]
            if y >= 0:
                rr, cc = y // width - r0, y % width - c0
                if 0 <= rr < side and 0 <= cc < side:
                    j = local[rr * side + cc]
                    if j >= 0 and not done[j] and c + step < cost[j]:
                        cost[j] = c + step
                        n_heap = _push(keys, vals, n_heap, c + step, j)
    for a in range(n_actions):
        y = nbr[start, a]
        if y >= 0:
            j = local[(y // width - r0) * side + (y % width - c0)]
            out_row[a] = here + cost[j] + (price[y] if a > 0 else 0.0)  # a move pays for its cell


@numba.njit(cache=True, parallel=True)
def _local_move_costs(nbr, price, codes, rows, cells, here, agents, radius, width, out):
    for t in numba.prange(len(agents)):
        i = agents[t]
        if here[i] < UNREACHABLE:
            _agent_move_costs(nbr, price, codes, rows[i], cells[i], here[i], radius, width, out[i])


def distance_move_costs(store: DistanceStore, nbr: np.ndarray, goal_cells: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """``(N, 5)`` float: each agent's distance to its goal after each action (`DistanceStore.neighbour_costs`), inf
    where the action is blocked or the goal unreachable: the unpriced costs."""
    dist = store.neighbour_costs(goal_cells, cells)
    return np.where(nbr[cells] >= 0, np.where(dist >= UNREACHABLE, INF, dist.astype(np.float64)), INF)


def move_costs_with_push_prices(store: DistanceStore, nbr: np.ndarray, price: np.ndarray, goal_cells: np.ndarray,
                                cells: np.ndarray, agents: np.ndarray, radius: int,
                                base: np.ndarray | None = None) -> np.ndarray:
    """``(N, 5)`` float: for each agent in ``agents`` (indices), the cost of each action followed by the cheapest
    way to its goal, where entering cell ``x`` costs ``1 + price[x]`` (``price`` ``(H*W,)`` >= 0; a move pays for
    the cell it enters, waiting pays nothing), prices counted within ``radius`` steps of the agent; inf where the
    action is blocked (``nbr``: `neighbor_table`). Agents outside ``agents``, with no price in their ball, or with
    an unreachable goal get their distances (`DistanceStore.neighbour_costs`). ``goal_cells`` and ``cells``: the
    agents' flat goal and current cells; ``store``: the grid's distance store; ``base``: those distances
    (`distance_move_costs`), when the caller has them already."""
    price = np.ascontiguousarray(price, dtype=np.float64)
    if price.shape != (len(nbr),) or (price < 0).any():
        raise ValueError(f"price must be a non-negative ({len(nbr)},) array, got shape {price.shape}")
    if int(radius) < 1:
        raise ValueError(f"radius must be >= 1, got {radius}")
    goal_cells = np.asarray(goal_cells, np.int64)
    cells = np.asarray(cells, np.int64)
    if base is None:
        base = distance_move_costs(store, nbr, goal_cells, cells)
    out = np.array(base, dtype=np.float64, copy=True)
    rows = store.slots(goal_cells)
    _local_move_costs(nbr, price, store.codes, rows, cells, out[:, 0].copy(), np.asarray(agents, np.int64), int(radius),
                      store.width, out)
    return out


class PushPrices:
    """One episode's push prices: the step each agent last reached its goal, and the priced move costs.

    ``move_costs(store, nbr, cells, goal_cells, clock, base, active=None, new_episode=False)`` returns ``base``
    ``(N, 5)`` (the agents' distances after each action, inf where blocked) with the rows of the agents off their
    goal replaced by `move_costs_with_push_prices`, where an agent that has stood on its goal since step ``s``
    prices its cell at ``push_cost * (clock - s + 2)``: pushing it now costs it about that many steps. Agents off
    the map (``active`` False) are neither priced nor re-costed. ``clock``: the episode's step.
    """

    def __init__(self, push_cost: float, radius: int) -> None:
        if push_cost <= 0 or int(radius) < 1:
            raise ValueError(f"push prices need push_cost > 0 and radius >= 1, got {push_cost} and {radius}")
        self.push_cost, self.radius = float(push_cost), int(radius)
        self.since: np.ndarray | None = None

    def move_costs(self, store: DistanceStore, nbr: np.ndarray, cells: np.ndarray, goal_cells: np.ndarray,
                   clock: int, base: np.ndarray, active: np.ndarray | None = None,
                   new_episode: bool = False) -> np.ndarray:
        on_goal = np.asarray(cells) == np.asarray(goal_cells)
        if active is not None:
            on_goal &= np.asarray(active, dtype=bool)
        since = self.since
        if new_episode or since is None or len(since) != len(on_goal):
            since = np.full(len(on_goal), -1, np.int64)
        self.since = since = np.where(on_goal, np.where(since >= 0, since, clock), -1)
        movers = np.flatnonzero(~on_goal if active is None else ~on_goal & np.asarray(active, dtype=bool))
        if not on_goal.any() or not len(movers):
            return base
        price = np.zeros(len(nbr))
        price[np.asarray(cells)[on_goal]] = self.push_cost * (clock - since[on_goal] + 2)
        return move_costs_with_push_prices(store, nbr, price, goal_cells, cells, movers, self.radius, base=base)
