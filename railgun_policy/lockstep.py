"""Episodes of one policy in lock-step: one batched U-Net pass per step serves every running episode.

`run_lockstep` is the one driver behind the evaluation of the learned algorithms (`railgun eval`, many instances,
finished episodes replaced by waiting ones), expert iteration (K seeded rollouts of one instance, stopped once they
can no longer beat the teacher) and the DAgger rounds' rollouts. An episode's actions depend only on its own
simulator and its own `Episode` (seeded sampling, shield state), never on the episodes that share its batch, so a
batch gives the trajectories the episodes would have one by one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator

import numpy as np

from .policy import padded_shape


@dataclass
class RunningEpisode:
    """One episode of a lock-step run: the caller's ``key``, its simulator (any object with ``step``, ``done``,
    ``positions`` and ``instance``) and policy `Episode`; ``seconds`` spent on it (its share of each batched U-Net
    pass plus its own action step); with ``record``, ``positions`` holds its ``(N, 2)`` positions from the start,
    one per step (`trajectory` stacks them)."""

    key: Any
    sim: Any
    episode: Any
    record: bool = False
    seconds: float = 0.0
    positions: list[np.ndarray] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.record and not self.positions:
            self.positions.append(self.sim.positions)

    def trajectory(self) -> np.ndarray:
        """``(T+1, N, 2)`` int64 positions of a recorded episode."""
        if not self.record:
            raise ValueError(f"episode {self.key!r} was not recorded (record=False)")
        return np.stack(self.positions).astype(np.int64)


def run_lockstep(policy, episodes: Iterable[RunningEpisode], batch_size: int | None = None,
                 stop: Callable[[RunningEpisode], bool] | None = None,
                 on_step: Callable[[RunningEpisode], None] | None = None) -> Iterator[RunningEpisode]:
    """Run ``episodes`` of ``policy`` (a `RailgunPolicy`) at most ``batch_size`` at a time (None: all at once), in
    lock-step: each step one batched U-Net pass per padded map shape, then each episode's action. An episode is
    yielded (and leaves the batch, its place taken by the next waiting one, drawn lazily from ``episodes``) once its
    simulator is done or ``stop(episode)`` is true after a step. ``on_step(episode)`` is called after each of an
    episode's steps (before ``stop``), e.g. to read its `Episode.last_step`. Episodes that finish in the same step
    are yielded in batch order."""
    waiting = iter(episodes)
    limit = None if batch_size is None else max(1, int(batch_size))
    running: list[RunningEpisode] = []
    exhausted = False
    multiple = policy.model.config.multiple
    while True:
        while not exhausted and (limit is None or len(running) < limit):
            nxt = next(waiting, None)
            if nxt is None:
                exhausted = True
            else:
                running.append(nxt)
        if not running:
            return
        groups: dict[tuple[int, int], list[RunningEpisode]] = {}
        for ep in running:
            groups.setdefault(padded_shape(ep.sim.instance.grid.shape, multiple), []).append(ep)
        for eps in groups.values():
            t0 = time.perf_counter()
            logits = policy.logits([ep.sim for ep in eps])
            share = (time.perf_counter() - t0) / len(eps)
            for ep, lg in zip(eps, logits):
                t0 = time.perf_counter()
                ep.sim.step(ep.episode.act(ep.sim, logits=lg))
                ep.seconds += time.perf_counter() - t0 + share
                if ep.record:
                    ep.positions.append(ep.sim.positions)
                if on_step is not None:
                    on_step(ep)
        still = []
        for ep in running:
            if ep.sim.done or (stop is not None and stop(ep)):
                yield ep
            else:
                still.append(ep)
        running = still
