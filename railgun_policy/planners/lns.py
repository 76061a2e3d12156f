"""Large-neighbourhood refinement of a MAPF solution (as lacam3 refines LaCAM's solutions).

Repeatedly take a few agents out, re-plan each with space-time A* against all other agents' paths (agents
rest on their goals after their paths end), and keep the new paths when their summed POGEMA cost (arrival
steps) does not grow. Every kept state is a valid solution, so the refinement can stop at any time. A round
is given up as soon as it cannot be kept: each agent's search stops once it can no longer arrive within what the
agents planned before it left of the subset's cost (or lateness), less the lower bounds of those after it; the
kept rounds are the same as without the bound, and most rounds are rejected, so the bound saves most of the
search (`benchmarks/lns_speed.py` measures it).

With a ``deadline_step`` (an episode's ``max_episode_steps``: POGEMA counts an arrival after it as a failure) the
refinement is horizon-aware: a re-plan is kept when it lowers the subset's summed lateness (steps of arrival past
the deadline) or keeps it and does not raise the cost, and while any agent is late a neighbourhood re-plans its
agents latest first.

State: ``P`` ``(Hz+1, N)`` int32 cells, agent ``i`` at ``P[t, i]`` (padded with its goal after arrival),
``occ`` ``(Hz+1, V)`` int32 the agent at each (time, cell) or -1, ``arrival`` ``(N,)`` the step after
which each agent stays on its goal.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def _fill_occ(P, occ):
    hz1, n = P.shape
    for t in range(hz1):
        for i in range(n):
            occ[t, P[t, i]] = i


@nb.njit(cache=True, nogil=True)
def _set_path(occ, P, i, value):
    for t in range(P.shape[0]):
        c = P[t, i]
        if value >= 0:
            occ[t, c] = value
        elif occ[t, c] == i:
            occ[t, c] = -1


@nb.njit(cache=True, nogil=True)
def _heap_push(heap, size, key):
    j = size
    heap[j] = key
    while j > 0:
        p = (j - 1) >> 1
        if heap[p] <= heap[j]:
            break
        t = heap[p]
        heap[p] = heap[j]
        heap[j] = t
        j = p
    return size + 1


@nb.njit(cache=True, nogil=True)
def _heap_pop(heap, size):
    top = heap[0]
    size -= 1
    heap[0] = heap[size]
    j = 0
    while True:
        l = 2 * j + 1
        if l >= size:
            break
        r = l + 1
        m = r if r < size and heap[r] < heap[l] else l
        if heap[j] <= heap[m]:
            break
        t = heap[m]
        heap[m] = heap[j]
        heap[j] = t
        j = m
    return top, size


@nb.njit(cache=True, nogil=True)
def _trace_back(parent, t, v, out):
    """Write the path that reaches cell ``v`` at step ``t`` into ``out[0..t]`` (following ``parent``)."""
    while t >= 0:
        out[t] = v
        v = parent[t, v]
        t -= 1


@nb.njit(cache=True, nogil=True)
def space_time_astar(start, goal, dist_row, occ, nbr, stamp, stamp_id, parent, heap, out, max_expansions,
                     max_arrival=np.int64(1 << 62), windowed=False):
    """Earliest-arrival path from ``start`` (time 0) to ``goal`` avoiding ``occ`` (vertex and swap
    conflicts) and reaching the goal after its last visit by another agent, within the horizon
    ``occ.shape[0] - 1``. Writes cells into ``out[0..a]`` and returns the arrival step ``a`` (-1: none).
    ``stamp`` ``(Hz+1, V)`` int32 marks generated states with ``stamp_id``; ``parent`` same shape. Gives up
    (-1) after ``max_expansions`` expanded states, or as soon as no path can arrive by ``max_arrival`` (the
    queue is ordered by a lower bound on the arrival step, so this never cuts a path that would arrive in time).

    ``windowed``: the horizon is a planning window (rolling-horizon planning): a path may also end at the
    horizon off the goal, at the cost ``Hz + dist_row[cell]`` (its estimated arrival); the least-cost path of
    the two kinds is returned, its cost in place of the arrival step (a cost > Hz: it ends off the goal,
    ``out[0..Hz]`` written)."""
    hz = occ.shape[0] - 1
    v_count = occ.shape[1]
    last_visit = -1
    for t in range(hz, -1, -1):
        if occ[t, goal] >= 0:
            last_visit = t
            break
    if last_visit == hz and not windowed:
        return -1
    big = np.int64(hz + 1) * v_count
    size = 0
    stamp[0, start] = stamp_id
    parent[0, start] = -1
    # h = max(distance, steps until the goal is free for good): admissible and consistent (windowed: the
    # distance alone, since a path may end at the horizon before the goal is free)
    ready = np.int64(0 if windowed else last_visit + 1)
    size = _heap_push(heap, size, max(np.int64(dist_row[start]), ready) * big + np.int64(hz) * v_count + start)
    expanded = 0
    while size > 0 and expanded < max_expansions:
        expanded += 1
        key, size = _heap_pop(heap, size)
        if key // big > max_arrival:
            return -1
        rem = key % big
        t = hz - rem // v_count
        v = rem % v_count
        if v == goal and t > last_visit:
            _trace_back(parent, t, v, out)
            return t
        if t == hz:
            if windowed:  # popped in cost order, so no path to the goal is cheaper (f = Hz + dist exactly)
                _trace_back(parent, t, v, out)
                return key // big
            continue
        for k in range(5):
            u = nbr[v, k]
            if u < 0 or stamp[t + 1, u] == stamp_id:
                continue
            if occ[t + 1, u] >= 0:
                continue
            j = occ[t, u]
            if j >= 0 and occ[t + 1, v] == j:
                continue
            stamp[t + 1, u] = stamp_id
            parent[t + 1, u] = v
            f = max(np.int64(t + 1 + dist_row[u]), ready)
            size = _heap_push(heap, size, f * big + np.int64(hz - t - 1) * v_count + u)
    return -1


@nb.njit(cache=True, nogil=True)
def lns_round(P, arrival, occ, subset, dist, goal_cell, nbr, stamp, stamp_base, parent, heap, newP, new_arrival,
              max_expansions, deadline_step, bounded, lower, windowed=False):
    """Re-plan the agents ``subset`` (in that order) against everyone else. Keeps the new paths (updating
    ``P``, ``arrival``, ``occ``) when (summed lateness past ``deadline_step``, summed cost) of the subset does
    not grow lexicographically (``deadline_step`` < 0: no deadline, cost only); returns whether it did.
    ``stamp_base``: a fresh stamp id base (ids ``stamp_base .. stamp_base + len(subset) - 1`` are used).
    With ``bounded`` each search stops once its agent can no longer arrive early enough for the round to be
    kept (the lateness or cost left over by the agents planned before it, less the lower bounds of those
    after it; ``lower`` ``(N,)``: each agent's cost lower bound, max(distance from its start, 1)): rounds that
    would be rejected end early, and kept rounds are the same as without the bound. ``windowed``: ``P`` spans a
    planning window and ``arrival`` holds each agent's windowed cost (`space_time_astar`'s ``windowed``)."""
    hz1 = P.shape[0]
    k = subset.shape[0]
    old = 0
    old_late = 0
    rest_lower = 0
    for s in range(k):
        a0 = arrival[subset[s]]
        old += max(a0, 1)
        if deadline_step >= 0:
            old_late += max(a0 - deadline_step, 0)
        rest_lower += lower[subset[s]]
    for s in range(k):
        _set_path(occ, P, subset[s], -1)
    ok = True
    done = 0
    new = 0
    new_late = 0
    unbounded = np.int64(1 << 62)
    for s in range(k):
        i = subset[s]
        rest_lower -= lower[i]
        limit = unbounded
        if bounded:
            if old_late > 0:  # the subset's lateness must not grow: what the agents before left of it
                limit = deadline_step + old_late - new_late
            else:  # nobody may be late, and the summed cost must not grow
                limit = old - new - rest_lower
                if deadline_step >= 0:
                    limit = min(limit, np.int64(deadline_step))
            if limit < (0 if old_late > 0 else 1):  # (a cost is at least 1; a lateness at least 0)
                ok = False
                break
        a = space_time_astar(P[0, i], goal_cell[i], dist[i], occ, nbr, stamp, stamp_base + s, parent, heap, newP[:, s],
                             max_expansions, limit, windowed)
        if a < 0:
            ok = False
            break
        for t in range(a + 1, hz1):
            newP[t, s] = goal_cell[i]
        new_arrival[s] = a
        new += max(a, 1)
        if deadline_step >= 0:
            new_late += max(a - deadline_step, 0)
        for t in range(hz1):
            occ[t, newP[t, s]] = i
        done += 1
    if ok:
        ok = new_late < old_late or (new_late == old_late and new <= old)
    if ok:
        for s in range(k):
            i = subset[s]
            for t in range(hz1):
                P[t, i] = newP[t, s]
            arrival[i] = new_arrival[s]
        return True
    for s in range(done):  # undo
        i = subset[s]
        for t in range(hz1):
            if occ[t, newP[t, s]] == i:
                occ[t, newP[t, s]] = -1
    for s in range(k):
        _set_path(occ, P, subset[s], subset[s])
    return False


class LNSRefiner:
    """Anytime refinement of one solution: `step` runs rounds for a while, `paths` gives the current one.

    Args:
        paths: ``(T+1, N)`` int cells of a valid solution ending on the goals.
        dist: ``(N, V)`` int32 cost-to-go; goal_cell ``(N,)``; nbr the neighbour table ``(V, 5)``; width: W.
        rng: the random generator choosing neighbourhoods; subset_size: agents re-planned per round.
        horizon: the longest path considered (default: twice the makespan, at least makespan + 32).
        max_expansions: A* states expanded per agent before the round is given up.
        deadline_step: arrivals after this step count as failures (POGEMA's ``max_episode_steps``); None: no
            deadline, the summed cost alone decides.
        bounded: cut each re-plan off once its round can no longer be kept (`lns_round`); the same rounds
            are kept either way, only sooner (False is there to measure that).
        windowed: ``paths`` span a planning window of T steps (rolling-horizon planning, lifelong runs): they
            need not end on the goals, the horizon is T, and an agent's cost is its arrival step, or T plus its
            distance to its goal at the window's end where it does not arrive (then stays) inside the window;
            the refinement lowers the summed cost (`cost`).
    """

    def __init__(self, paths: np.ndarray, dist: np.ndarray, goal_cell: np.ndarray, nbr: np.ndarray, width: int,
                 rng: np.random.Generator, subset_size: int = 8, horizon: int | None = None,
                 max_expansions: int = 20000, deadline_step: int | None = None, bounded: bool = True,
                 windowed: bool = False) -> None:
        cells = np.asarray(paths, dtype=np.int32)
        T = cells.shape[0] - 1
        self.n = cells.shape[1]
        self.windowed = bool(windowed)
        if self.windowed and (horizon is not None or deadline_step is not None):
            raise ValueError("a windowed refinement's horizon is its paths' length and it has no deadline")
        self.hz = T if self.windowed else int(horizon if horizon is not None else T + max(T, 32))
        self.P = np.empty((self.hz + 1, self.n), dtype=np.int32)
        self.P[: T + 1] = cells
        self.P[T + 1:] = cells[-1]
        on = cells == np.asarray(goal_cell, dtype=np.int32)[None]
        off = ~on
        self.arrival = np.where(off.any(axis=0), T + 1 - np.argmax(off[::-1], axis=0), 0).astype(np.int64)
        if self.windowed:  # off the goal at the window's end: T + the distance left
            end_off = off[-1]
            self.arrival[end_off] = T + dist[np.flatnonzero(end_off), cells[-1, end_off]]
        V = nbr.shape[0]
        self.occ = np.full((self.hz + 1, V), -1, dtype=np.int32)
        _fill_occ(self.P, self.occ)
        self.dist, self.goal_cell, self.nbr = dist, np.asarray(goal_cell, dtype=np.int32), nbr
        self.width = int(width)
        self.max_expansions = int(max_expansions)
        self.rng = rng
        self.k = max(1, min(subset_size, self.n - 1))  # someone always stays fixed (replan_all re-plans all)
        self.stamp = np.zeros((self.hz + 1, V), dtype=np.int32)
        self.parent = np.empty((self.hz + 1, V), dtype=np.int32)
        self.heap = np.empty((self.hz + 1) * V + 8, dtype=np.int64)
        self.newP = np.empty((self.hz + 1, self.n), dtype=np.int32)
        self.new_arrival = np.empty(self.n, dtype=np.int64)
        self.stamp_id = 1
        self.rounds = 0
        self.accepted = 0
        self.lower = np.maximum(dist[np.arange(self.n), cells[0]], 1).astype(np.int64)
        self.deadline_step = -1 if deadline_step is None else int(deadline_step)
        self.bounded = bool(bounded)

    @property
    def cost(self) -> int:
        """Summed POGEMA cost (SoC) of the current solution."""
        return int(np.maximum(self.arrival, 1).sum())

    @property
    def lateness(self) -> int:
        """Summed steps of arrival past ``deadline_step`` (0 without a deadline)."""
        if self.deadline_step < 0:
            return 0
        return int(np.maximum(self.arrival - self.deadline_step, 0).sum())

    @property
    def makespan(self) -> int:
        return int(self.arrival.max()) if self.n else 0

    def _subset(self) -> np.ndarray:
        """A neighbourhood: half the time random agents, half the time a delayed agent (drawn by delay) and the
        agents nearest to it."""
        delay = np.maximum(self.arrival, 1) - self.lower
        if self.rng.random() < 0.5 or delay.max() <= 0:
            return self.rng.choice(self.n, self.k, replace=False).astype(np.int64)
        return self._around(int(self.rng.choice(self.n, p=delay / delay.sum())))

    def _around(self, i: int) -> np.ndarray:
        """Agent ``i`` first, then the agents nearest to it at a random time of its path (``k`` in all)."""
        t = int(self.rng.integers(0, min(max(int(self.arrival[i]), 1), self.hz) + 1))
        c = self.P[t, i]
        others = self.P[t]
        w = self.width
        d = np.abs(others // w - c // w) + np.abs(others % w - c % w) + self.rng.random(self.n) * 0.5
        d[i] = -1.0
        return np.argsort(d)[: self.k].astype(np.int64)

    def replan_all(self, max_expansions: int | None = None) -> bool:
        """One round with every agent in the neighbourhood (prioritized planning in a random order), with
        ``max_expansions`` per agent (default: the refiner's); returns whether it was kept."""
        if self.n < 2:
            return False
        order = self.rng.permutation(self.n).astype(np.int64)
        if self.lateness > 0:  # farthest goals first (a classic makespan ordering for prioritized planning)
            order = order[np.argsort(-self.lower[order], kind="stable")]
        return self._round(order, max_expansions)

    def _round(self, subset: np.ndarray, max_expansions: int | None = None) -> bool:
        if self.stamp_id + len(subset) >= np.iinfo(np.int32).max - 1:
            self.stamp[:] = 0
            self.stamp_id = 1
        ok = lns_round(self.P, self.arrival, self.occ, subset, self.dist, self.goal_cell, self.nbr, self.stamp,
                       self.stamp_id, self.parent, self.heap, self.newP, self.new_arrival,
                       self.max_expansions if max_expansions is None else int(max_expansions), self.deadline_step,
                       self.bounded, self.lower, self.windowed)
        self.stamp_id += len(subset)
        self.rounds += 1
        self.accepted += int(ok)
        return ok

    def step(self, rounds: int) -> None:
        """Run ``rounds`` neighbourhood re-plans."""
        if self.n < 2:
            return
        for _ in range(rounds):
            subset = self._subset()
            if self.lateness > 0:  # agents in order of arrival, latest first: they get the free space
                subset = subset[np.argsort(-self.arrival[subset], kind="stable")]
            else:
                self.rng.shuffle(subset)
            self._round(subset)

    def paths(self) -> np.ndarray:
        """The current solution as ``(T+1, N)`` int64 cells, T = the latest arrival (at least 0; windowed: the
        window)."""
        T = self.hz if self.windowed else int(self.arrival.max())
        return self.P[: T + 1].astype(np.int64)
