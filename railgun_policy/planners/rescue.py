"""Rescue plans: when step-wise rules stop making progress in a one-shot MAPF episode, LaCAM* plans the whole
configuration and the team follows that plan.

Used by the shield (`railgun_policy.policy.Episode`, ``ShieldConfig.rescue_patience``) and by the windowed LNS
(`railgun_policy.planners.lifelong.WindowLNS`, ``rescue_patience``) in the same way: `SummedProgress` counts the
steps since the agents' summed distance to their goals last reached a new low; after ``patience`` of them
`RescuePlan.make` asks LaCAM* for a plan within node and refinement-turn budgets (so the plan does not depend on
the machine's speed), and `RescuePlan.next_actions` replays it while the state is the planned one. With a
``deadline`` D the plan is also asked for when the steps left in the episode are at most D plus the largest
distance of an agent to its goal: the summed distance can keep falling while a few agents are locked, and a plan
asked for too late does not fit the steps that are left. `RescueRule` is that rule for one episode, the piece
both callers hold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from railgun_env.grid import Grid
from railgun_env.instance import Instance

from .lacam import LaCAM
from .pibt import actions_from_moves

RESCUE_TIME_LIMIT = 10.0
"""Seconds a rescue plan may take at most: a safety net; the node and turn budgets are meant to end it first, so
that the plan does not depend on the machine's speed."""


@dataclass
class SummedProgress:
    """Steps since the agents' summed distance to their goals reached a new low (``idle``). A new goal (lifelong)
    starts the count again from the new sum."""

    best: int | None = None
    idle: int = 0

    def update(self, total: int, new_goal: bool = False) -> int:
        """Count one step whose summed distance is ``total``; returns ``idle``."""
        if self.best is None:
            self.best, self.idle = int(total), 0
            return 0
        self.idle = 0 if new_goal or total < self.best else self.idle + 1
        self.best = int(total) if new_goal else min(self.best, int(total))
        return self.idle


class RescuePlan:
    """A LaCAM* plan ``(T + 1, K, 2)`` of the agents ``agents`` ``(K,)``, replayed step by step."""

    def __init__(self, paths: np.ndarray, agents: np.ndarray) -> None:
        self.paths, self.agents, self.step = paths, agents, 0

    @classmethod
    def make(cls, obstacles: np.ndarray, positions: np.ndarray, goals: np.ndarray, agents: np.ndarray,
             rng: np.random.Generator, node_limit: int, refine_turns: int, max_agents: int,
             steps_left: int | None = None) -> "RescuePlan | None":
        """LaCAM* on the configuration of ``agents`` (rows of ``positions`` / ``goals`` ``(N, 2)``), seeded from
        ``rng`` (one draw, only when a plan is attempted), within ``node_limit`` high-level nodes and
        ``refine_turns`` refinement turns; with ``steps_left`` LaCAM* prefers plans that are less late past that
        many steps (``respect_episode_limit``). None when no plan was found, or the team has more than
        ``max_agents`` agents or shares goals (lifelong streams may)."""
        agents = np.asarray(agents, dtype=np.int64)
        w = obstacles.shape[1]
        goal_cells = goals[agents, 0] * w + goals[agents, 1]
        if not 0 < len(agents) <= max_agents or len(np.unique(goal_cells)) < len(agents):
            return None
        limit = steps_left if steps_left is not None and steps_left >= 1 else None
        instance = Instance(Grid(obstacles), positions[agents], goals[agents], max_episode_steps=limit)
        planner = LaCAM(refine_turns=refine_turns, respect_episode_limit=limit is not None)
        sol = planner.plan(instance, time_limit=RESCUE_TIME_LIMIT, seed=int(rng.integers(1 << 31)),
                           node_limit=node_limit)
        return cls(sol.paths, agents) if sol.solved else None

    def next_actions(self, positions: np.ndarray, goals: np.ndarray) -> np.ndarray | None:
        """The plan's next joint action ``(N,)`` (agents outside the plan wait), or None when the plan is done or
        the state left it (other positions or goals than planned)."""
        plan, k, agents = self.paths, self.step, self.agents
        if (k + 1 >= len(plan) or not np.array_equal(positions[agents], plan[k])
                or not np.array_equal(goals[agents], plan[-1])):
            return None
        actions = np.zeros(len(positions), dtype=np.int64)
        actions[agents] = actions_from_moves(plan[k], plan[k + 1])
        self.step = k + 1
        return actions


class RescueRule:
    """One episode's rescue plans: LaCAM* plans the configuration (`RescuePlan.make` within the budgets) after
    ``patience`` steps without a new low of the summed distance (``progress``, which the caller counts once per
    step), or, with a ``deadline`` D > 0, once the steps left are at most D plus the farthest agent's distance to
    its goal; `actions` replays the plan while the state is the planned one. Attempts are at least ``patience``
    steps apart. ``attempts``, ``plans`` and ``steps`` count the plans asked for, those found and the steps they
    moved."""

    def __init__(self) -> None:
        self.progress = SummedProgress()
        self.plan: RescuePlan | None = None
        self.attempts = self.plans = self.steps = 0
        self._since_attempt: int | None = None  # calls since the last attempt (None: none yet)

    def _due(self, patience: int, deadline: int, steps_left: int | None, farthest: int) -> bool:
        """Whether `actions` asks for a plan at this step (no plan is being followed): ``patience`` steps without
        progress, or the ``deadline`` reached (``steps_left`` <= ``deadline`` + ``farthest``, the largest distance
        of an agent to its goal; ``steps_left`` None: the episode has no known limit) and the last attempt at
        least ``patience`` steps back."""
        if self.plan is not None:
            return False
        if self.progress.idle >= patience:
            return True
        recent = self._since_attempt is not None and self._since_attempt < patience
        return (deadline > 0 and steps_left is not None and farthest > 0 and not recent
                and steps_left <= deadline + farthest)

    def actions(self, obstacles: np.ndarray, positions: np.ndarray, goals: np.ndarray, active: np.ndarray | None,
                rng: np.random.Generator, patience: int, node_limit: int, refine_turns: int,
                max_agents: int, deadline: int = 0, steps_left: int | None = None,
                farthest: int = 0, fit: bool = False) -> np.ndarray | None:
        """The rescue plan's joint action ``(N,)`` at this state, a plan of the ``active`` agents (None: all) made
        first if one is due (``patience`` > 0; with ``fit`` planned to the ``steps_left``); None when there is
        no plan to follow. Called once per step."""
        if self._since_attempt is not None:
            self._since_attempt += 1
        if self._due(patience, deadline, steps_left, farthest):
            self.progress.idle, self._since_attempt = 0, 0
            self.attempts += 1
            agents = np.arange(len(positions)) if active is None else np.flatnonzero(active)
            self.plan = RescuePlan.make(obstacles, positions, goals, agents, rng, node_limit, refine_turns, max_agents,
                                        steps_left if fit else None)
            self.plans += self.plan is not None
        if self.plan is None:
            return None
        actions = self.plan.next_actions(positions, goals)
        if actions is None:
            self.plan = None
        else:
            self.steps += 1
        return actions
