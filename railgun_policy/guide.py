"""`PolicyGuide`: the U-Net's preference orders for LaCAM's configuration generator (``railgun-lacam``).

For a configuration the guide runs the U-Net once (a batch of configurations: one pass), takes the agents'
action probabilities at a temperature, applies the shield's distance bias (`policy.distance_biased`) and sorts each
agent's five actions by the result, most likely first: exactly the order the shield (`RailgunPolicy.act` with
``mode="argmax"`` and the same temperature and distance weight) hands PIBT in that configuration. The shield's history-dependent
additions (the progress fallback ``patience``, the swap pause) are left out: a guide answers for a configuration
alone, so the search can cache its answer, and LaCAM's search itself gets agents unstuck.
"""

from __future__ import annotations

import numpy as np

from railgun_env import Instance
from railgun_env.baselines import AgentState
from railgun_env.grid import NUM_ACTIONS

from .planners.lacam import LaCAM
from .planners.pibt import neighbor_table, preferences_from_scores
from .planners.solution import Solution
from .policy import RailgunPolicy, distance_biased
from .settings import SHIELDED_TEMPERATURE, SamplingConfig, ShieldConfig

GUIDE_DEFAULTS = {"temperature": 1.0, "distance_weight": 2.0}
"""`PolicyGuide` settings of ``railgun-lacam``: the shield's distance bias at temperature 1 (with the shield's 0.3 the
guided search found no first solution within 30 s on 3 of 18 dev instances: random, mazes, warehouse, 3 each at 32
and 64 agents)."""
RAILGUN_LACAM_OPTIONS = {"aside": True, "distance_runs": 1, "guide_share": 0.5}
"""`LaCAM` options of ``railgun-lacam``: the shield's step-aside rule in the generator's PIBT; beside the guided PIBT
run one with distance preferences, the cheaper successor kept (first-solution SoC / lower bound on 18 dev instances:
1.41 against 1.49 for the guide alone and 1.57 for LaCAM); and the guide capped at half the time limit, after which
the search goes on with distance preferences (on a CPU a U-Net pass costs 15-190 ms, tens to hundreds of times a
LaCAM node: uncapped, railgun-lacam found no first solution within 1 s on most dev instances). The cap ties the
result to the machine's speed; ``guide_share=None`` makes a run deterministic for a seed under a node budget."""


class PolicyGuide:
    """A `railgun_policy.planners.guide.Guide` for one instance from a `RailgunPolicy`.

    Args:
        policy: the U-Net policy (its device and precision are used as they are).
        instance: the instance the search solves (map, goals; its distance cache).
        temperature, distance_weight: the softmax temperature and the shield's distance bias (default
            `GUIDE_DEFAULTS`; None: the shield's, `settings.SHIELDED_TEMPERATURE` and `settings.ShieldConfig`'s).
        batch_size: most configurations per U-Net pass when several are asked for at once.
    """

    def __init__(self, policy: RailgunPolicy, instance: Instance, temperature: float | None = GUIDE_DEFAULTS["temperature"],
                 distance_weight: float | None = GUIDE_DEFAULTS["distance_weight"], batch_size: int = 16) -> None:
        sampling = SamplingConfig("argmax", SHIELDED_TEMPERATURE if temperature is None else temperature)
        shield = ShieldConfig(distance_weight=distance_weight).resolved()
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.policy, self.instance = policy, instance
        self.temperature, self.distance_weight = sampling.temperature, shield.distance_weight
        self.batch_size = int(batch_size)
        obstacles = instance.grid.obstacles
        self.obstacles = obstacles
        w = obstacles.shape[1]
        self.w = w
        self.goal_cells = (instance.goals[:, 0] * w + instance.goals[:, 1]).astype(np.int64)
        self.nbr = neighbor_table(obstacles)

    def preferences(self, configs: np.ndarray, goal_cells: np.ndarray | None = None) -> np.ndarray:
        """``configs`` ``(B, N)`` flat cells -> ``(B, N, 5)`` int64 action orders (see the module docstring) toward
        the flat ``goal_cells`` ``(N,)`` (None: the instance's goals; lifelong planners pass the current ones)."""
        c = np.asarray(configs, dtype=np.int64)
        n = len(self.goal_cells)
        if c.ndim != 2 or c.shape[1] != n:
            raise ValueError(f"configs must have shape (B, {n}), got {c.shape}")
        goals = self.goal_cells if goal_cells is None else np.asarray(goal_cells, dtype=np.int64)
        if goals.shape != (n,):
            raise ValueError(f"goal_cells must have shape ({n},), got {goals.shape}")
        out = np.empty((len(c), n, NUM_ACTIONS), dtype=np.int64)
        store = self.instance.distances
        for lo in range(0, len(c), self.batch_size):
            states = [AgentState(self.obstacles, cells, goals, distances=store)
                      for cells in c[lo: lo + self.batch_size]]
            logits = self.policy.logits(states)
            for b, (s, lg) in enumerate(zip(states, logits)):
                probs = self.policy.agent_probabilities(s, self.temperature, lg)
                nxt = self.nbr[s.cells]  # (N, 5) cells after each action, -1 blocked
                after = store.neighbour_costs(goals, s.cells).astype(np.float64)  # (N, 5) distances after each action
                move_dist = np.where(nxt >= 0, after, np.inf)
                out[lo + b] = preferences_from_scores(distance_biased(probs, move_dist, self.distance_weight))
        return out


def railgun_lacam(policy: RailgunPolicy, instance: Instance, time_limit: float = 1.0, seed: int = 0,
                  node_limit: int | None = None, guide_settings: dict | None = None, **options) -> Solution:
    """``railgun-lacam``: LaCAM* (with its refinement and LNS) whose configuration generator takes the U-Net's
    preferences (`PolicyGuide` with ``guide_settings``, default `GUIDE_DEFAULTS`); ``options`` go to `LaCAM`
    over `RAILGUN_LACAM_OPTIONS` (e.g. ``guide_share=None`` for a run that is deterministic under a node budget).
    Returns the `Solution` (``algo="railgun-lacam"``)."""
    guide = PolicyGuide(policy, instance, **{**GUIDE_DEFAULTS, **(guide_settings or {})})
    planner = LaCAM(**{**RAILGUN_LACAM_OPTIONS, **options})
    return planner.plan(instance, time_limit=time_limit, seed=seed, node_limit=node_limit, guide=guide,
                        algo="railgun-lacam")
