"""Baseline policies for the simulator and both environments, and episode runners.

A policy maps a *state* to one joint action ``(N,)`` int64 (0 wait, 1 up, 2 down, 3 left, 4 right) with
``policy.act(state)``. A state is any of:

- a `Simulator` (its grid, positions and current goals are read);
- a `RailgunGymEnv` or `RailgunParallelEnv` (or a gymnasium wrapper of one): its simulator;
- the Gymnasium observation dict (``"map"`` channel 0 = obstacles, ``"positions"``, ``"goals"``);
- a tuple ``(obstacles (H, W) bool, positions (N, 2), goals (N, 2))``.

`run_episode` plays a whole episode of a policy on a simulator or on either environment and returns the
simulator's final metrics.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .distance import DistanceStore, distance_store
from .grid import NUM_ACTIONS
from .simulator import Simulator


@dataclass
class AgentState:
    """A policy's view of a state: ``obstacles`` (H, W) bool and flat ``cells`` / ``goal_cells`` ``(N,)``
    (r * W + c); from a simulator also ``active`` (agents still on the map), its grid's distance
    store ``distances``, the step ``t``, the episode's step limit ``horizon`` and whether it is ``lifelong``
    (``on_target="restart"``: reached goals are replaced)."""

    obstacles: np.ndarray
    cells: np.ndarray
    goal_cells: np.ndarray
    active: np.ndarray | None = None
    distances: DistanceStore | None = None
    t: int | None = None
    horizon: int | None = None
    lifelong: bool | None = None

    @property
    def positions(self) -> np.ndarray:
        """``(N, 2)`` (row, col) of the agents."""
        w = self.obstacles.shape[1]
        return np.stack([self.cells // w, self.cells % w], axis=1)

    @property
    def goals(self) -> np.ndarray:
        """``(N, 2)`` (row, col) of the agents' current goals."""
        w = self.obstacles.shape[1]
        return np.stack([self.goal_cells // w, self.goal_cells % w], axis=1)


def _find_simulator(state: Any) -> Simulator | None:
    if isinstance(state, Simulator):
        return state
    inner = getattr(state, "unwrapped", state)
    sim = getattr(inner, "simulator", None)
    return sim if isinstance(sim, Simulator) else None


def as_agent_state(state: Any) -> AgentState:
    """Read obstacles, agent cells and goal cells from any supported state (see the module docstring)."""
    if isinstance(state, AgentState):
        return state
    sim = _find_simulator(state)
    if sim is not None:
        return AgentState(sim.instance.grid.obstacles, sim.cells, sim.goal_cells, sim.active, sim.instance.distances, sim.t,
                          sim.max_episode_steps, sim.on_target == "restart")
    if isinstance(state, dict):
        try:
            obstacles = np.asarray(state["map"])[0] > 0.5
            positions, goals = np.asarray(state["positions"]), np.asarray(state["goals"])
        except KeyError as exc:
            raise ValueError(f"observation dict needs 'map', 'positions' and 'goals', missing {exc.args[0]!r}") from exc
    elif isinstance(state, tuple) and len(state) == 3:
        obstacles, positions, goals = (np.asarray(x) for x in state)
        obstacles = obstacles.astype(bool)
    else:
        raise TypeError(
            "state must be a Simulator, a Railgun env, a Gymnasium observation dict or (obstacles, positions, goals); "
            f"got {type(state).__name__}"
        )
    w = obstacles.shape[1]
    positions = positions.reshape(-1, 2).astype(np.int64)
    goals = goals.reshape(-1, 2).astype(np.int64)
    return AgentState(obstacles, positions[:, 0] * w + positions[:, 1], goals[:, 0] * w + goals[:, 1])


class SeededPolicy:
    """Base of the policies that draw from a seeded numpy stream ``rng``; `reset` restarts it."""

    def __init__(self, seed: int = 0) -> None:
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        """Restart the random stream (from ``seed`` if given, else from the constructor's seed)."""
        self.rng = np.random.default_rng(self.seed if seed is None else seed)


class RandomPolicy(SeededPolicy):
    """Uniform random actions in 0..4 from a seeded generator."""

    def act(self, state: Any) -> np.ndarray:
        """Joint action ``(N,)`` int64."""
        n = len(as_agent_state(state).cells)
        return self.rng.integers(0, NUM_ACTIONS, size=n, dtype=np.int64)


class GreedyPolicy(SeededPolicy):
    """Distance-greedy: each agent moves to a neighbour that lowers its BFS distance to its current goal
    (other agents are ignored); among several such moves it picks one at random (seeded); it waits on
    its goal or when its goal is unreachable.

    Distances come from the grid's `DistanceStore` (`distance_store`), the 4 neighbour distances of all
    agents gathered at once; `reset` restarts the tie-breaking stream.
    """

    def act(self, state: Any) -> np.ndarray:
        """Joint action ``(N,)`` int64."""
        st = as_agent_state(state)
        store = st.distances if st.distances is not None else distance_store(st.obstacles)
        costs = store.neighbour_costs(st.goal_cells, st.cells)  # (N, 5), blocked moves UNREACHABLE
        better = costs[:, 1:] < costs[:, :1]
        keys = np.where(better, self.rng.random(better.shape), 2.0)
        choice = np.argmin(keys, axis=1) + 1
        return np.where(better.any(axis=1), choice, 0).astype(np.int64)


def action_dict(env: Any, actions: np.ndarray) -> dict[str, int]:
    """``{agent: action}`` for the live agents of a `RailgunParallelEnv` from a joint action ``(N,)``."""
    inner = getattr(env, "unwrapped", env)
    idx = inner.agent_name_mapping
    return {a: int(actions[idx[a]]) for a in inner.agents}


def run_episode(target: Any, policy: Any, seed: int | None = None, max_steps: int | None = None) -> dict:
    """Play one episode of ``policy`` on a `Simulator`, a Gymnasium env or a PettingZoo ParallelEnv.

    The simulator is reset first (envs with ``reset(seed=seed)``); returns the final metrics
    (`Simulator.metrics`) plus ``"steps"``. ``max_steps`` stops earlier (metrics are then not final).
    """
    if isinstance(target, Simulator):
        sim = target
        sim.reset()
        steps = 0
        while not sim.done and (max_steps is None or steps < max_steps):
            sim.step(policy.act(sim))
            steps += 1
        return {**sim.metrics(), "steps": steps}
    inner = getattr(target, "unwrapped", target)
    if hasattr(inner, "possible_agents"):  # PettingZoo ParallelEnv
        target.reset(seed=seed)
        steps = 0
        while inner.agents and (max_steps is None or steps < max_steps):
            target.step(action_dict(inner, policy.act(inner)))
            steps += 1
        return {**inner.simulator.metrics(), "steps": steps}
    obs, _ = target.reset(seed=seed)
    steps, done = 0, False
    info: dict = {}
    while not done and (max_steps is None or steps < max_steps):
        obs, _, terminated, truncated, info = target.step(policy.act(obs))
        steps += 1
        done = terminated or truncated
    metrics = info.get("metrics") or _find_simulator(target).metrics()  # type: ignore[union-attr]
    return {**metrics, "steps": steps}
