"""A plain reference search for the tests: the cells reachable at each step of the time-expanded grid."""

from __future__ import annotations

from typing import Iterator

MOVES = [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]


def reachable_layers(obs, occ, start) -> Iterator[tuple[int, set]]:
    """``(t, cells)`` for t = 0 .. Hz (``occ.shape[0] - 1``): the flat cells reachable at step t from ``start`` at
    step 0 by plain BFS, avoiding cells occupied in ``occ`` ``(Hz+1, V)`` (>= 0: an agent) and swaps with their
    occupants."""
    hz, w = occ.shape[0] - 1, obs.shape[1]
    frontier = {start}
    for t in range(hz + 1):
        yield t, frontier
        if t == hz:
            return
        nxt = set()
        for v in frontier:
            r, c = divmod(v, w)
            for dr, dc in MOVES:
                rr, cc = r + dr, c + dc
                if not (0 <= rr < obs.shape[0] and 0 <= cc < w) or obs[rr, cc]:
                    continue
                u = rr * w + cc
                if occ[t + 1, u] >= 0 or (occ[t, u] >= 0 and occ[t + 1, v] == occ[t, u]):
                    continue
                nxt.add(u)
        frontier = nxt
