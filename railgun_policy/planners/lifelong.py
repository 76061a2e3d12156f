"""Rolling-horizon planners for lifelong MAPF, as step-wise policies: `LifelongLaCAM` (``lacam-lifelong``) and
`WindowLNS` (``pibt-lns``).

Every ``replan_every`` steps `LifelongLaCAM` builds a one-shot instance of the
current positions and the simulator's current goals, plans it with `LaCAM` under a node / turn budget, and
executes the first ``replan_every`` steps of the plan. The goals are the simulator's: an agent that reaches
its goal mid-window is handed its next goal by the simulator at once and heads for it from the next re-plan
on (until then it follows its plan, which keeps the joint moves collision-free). LaCAM needs distinct goals,
lifelong goal streams need not be: of the agents sharing a goal the nearest keeps it and the others head for
the nearest cells no goal claims (`distinct_goals`). A re-plan that finds no plan within its budget gives
that one step to PIBT (`PIBTPolicy`), and the next step re-plans. With ``window_check`` each re-plan also rolls
PIBT out over the window and executes whichever makes more progress in it (`window_progress`; measured myopic in
warehouses, so off by default). `LifelongLaCAM.first_action` labels a state another policy reached.

`WindowLNS` plans a short window instead of whole paths: every step PIBT is rolled out for the window
(`pibt_window`), LNS re-plans groups of agents in it with windowed space-time A* (`lns.LNSRefiner` with
``windowed=True``: an agent's cost is its arrival step, or the window plus its distance left at the window's
end), and the first step is executed; the previous window, shifted and extended by PIBT, is refined instead when
it is the cheaper start. Its ``first_action`` labels other policies' states the same way. With a guide
(``railgun-lns``) that extension step is proposed by PIBT on the guide's (the U-Net's) preference orders.
In one-shot MAPF episodes `WindowLNS` can hand a stalled team to a LaCAM* rescue plan (`rescue.RescuePlan`, as
the shield does): windowed re-plans cannot unlock a settled agent that blocks a dead-end corridor.
"""

from __future__ import annotations

import time

import numpy as np

from railgun_env import Instance
from railgun_env.distance import UNREACHABLE, DistanceStore
from railgun_env.grid import MOVES

from .guide import Guide, check_guide_preferences
from .lacam import LaCAM
from .pibt import (PIBTPolicy, actions_from_moves, distance_preferences_kernel, initial_priorities, neighbor_table,
                   pibt_step)
from .rescue import RescueRule


def distinct_goals(cells: np.ndarray, goal_cells: np.ndarray, distances: DistanceStore, width: int) -> np.ndarray:
    """Flat goal cells ``(N,)`` that are pairwise distinct: where several agents at flat ``cells`` share a goal,
    the one nearest to it (ties: lowest index) keeps it and each other one, in index order, gets the cell
    nearest to that goal (ties: lowest flat index) that no agent's goal claims yet."""
    goal_cells = np.asarray(goal_cells, dtype=np.int64)
    out = goal_cells.copy()
    uniq, counts = np.unique(goal_cells, return_counts=True)
    shared = uniq[counts > 1]
    if shared.size == 0:
        return out
    goals_rc = np.stack([shared // width, shared % width], axis=1)
    fields = distances.fields(goals_rc).reshape(len(shared), -1)
    claimed = np.zeros(fields.shape[1], dtype=bool)
    claimed[goal_cells] = True
    cells = np.asarray(cells, dtype=np.int64)
    for j, g in enumerate(shared):
        agents = np.flatnonzero(goal_cells == g)
        field = fields[j]
        keeper = agents[np.argmin(field[cells[agents]])]
        for i in agents:
            if i == keeper:
                continue
            free = np.where(claimed, UNREACHABLE, field)
            c = int(np.argmin(free))
            if free[c] >= UNREACHABLE:  # only when agents outnumber the cells of the goal's component
                raise ValueError(f"no free goal cell left near {divmod(int(g), width)} for agent {int(i)}")
            out[i] = c
            claimed[c] = True
    return out


def window_progress(paths: np.ndarray, start: np.ndarray, goals: np.ndarray, distances: DistanceStore) -> int:
    """Summed progress toward ``goals`` ``(N, 2)`` over a window of positions ``paths`` ``(k, N, 2)`` after
    ``start`` ``(N, 2)``: each agent's distance at the start minus its distance at its first arrival on its goal
    (then its whole distance), or at the window's end."""
    seq = np.concatenate([start[None], paths]).astype(np.int64)  # (k+1, N, 2)
    k1, n = seq.shape[:2]
    d = distances.distances(np.broadcast_to(goals, seq.shape).reshape(-1, 2), seq.reshape(-1, 2)).reshape(k1, n)
    arrived = (seq == goals[None]).all(axis=2)
    first = np.where(arrived.any(axis=0), arrived.argmax(axis=0), k1 - 1)
    return int((d[0] - d[first, np.arange(n)]).sum())


class _RollingHorizon:
    """What both rolling-horizon planners keep per episode: the steps since each agent's last goal (PIBT's
    priority counter, `_count_steps_since_goal`) and the re-plan count that seeds each re-plan (`_replan_seed`);
    across episodes, the map's neighbour table (`_neighbors`). Subclasses call `_restart` from their ``reset``."""

    seed: int
    stats: dict
    _grid: tuple[np.ndarray, np.ndarray] | None = None  # (obstacles, their neighbour table)

    def _restart(self) -> None:
        self._replans = 0
        self._since_goal: np.ndarray | None = None  # steps since each agent's last goal
        self._goals_seen: np.ndarray | None = None

    def _neighbors(self, obstacles: np.ndarray) -> np.ndarray:
        """The neighbour table of ``obstacles`` (built once per map)."""
        if self._grid is None or self._grid[0] is not obstacles:
            self._grid = (obstacles, neighbor_table(obstacles))
        return self._grid[1]

    def _replan_seed(self) -> int:
        """The seed of the next re-plan (from the episode's seed and the re-plan count); counts the re-plan."""
        seed = int(np.random.SeedSequence([int(self.seed) & 0xFFFFFFFF, self._replans]).generate_state(1)[0])
        self._replans += 1
        self.stats["replans"] += 1
        return seed

    def _count_steps_since_goal(self, goal_cells: np.ndarray) -> None:
        """Steps since each agent's last goal: 0 on the step its goal changed (it reached the previous one),
        else one more than before (PIBT's priority increment)."""
        goal_cells = np.asarray(goal_cells)
        if self._since_goal is None or len(self._since_goal) != len(goal_cells):
            self._since_goal = np.zeros(len(goal_cells), dtype=np.int64)
        else:
            reached = goal_cells != self._goals_seen
            self._since_goal = np.where(reached, 0, self._since_goal + 1)
        self._goals_seen = goal_cells.copy()

    def _start_at(self, sim, steps_since_goal: np.ndarray | None) -> None:
        """A new episode (``reset``) that goes on from ``sim``'s state, the steps since each agent's last goal
        ``steps_since_goal`` ``(N,)`` (None: all 0): the set-up of ``first_action``."""
        self.reset()
        n = sim.num_agents
        since = np.zeros(n, dtype=np.int64) if steps_since_goal is None else np.asarray(steps_since_goal, dtype=np.int64)
        if since.shape != (n,):
            raise ValueError(f"steps_since_goal must have shape ({n},), got {since.shape}")
        self._since_goal, self._goals_seen = since.copy(), np.asarray(sim.goal_cells).copy()


class LifelongLaCAM(_RollingHorizon):
    """LaCAM re-planned every ``replan_every`` steps toward the current goals: ``act(sim) -> (N,)``.

    The budget of one re-plan: ``replan_node_limit`` high-level nodes, ``replan_refine_turns`` LaCAM*
    refinement turns after the first plan (0: the first plan), ``replan_time_limit`` seconds (the arguments
    are the fields of `railgun_policy.settings.LifelongLaCAMConfig`, which validates them for the CLI).

    ``sim`` is a `railgun_env.Simulator` (any ``on_target``; lifelong runs hand out new goals as they are
    reached). The joint action is collision-free: the plan's moves, or PIBT's when no plan was found.
    Per-episode state (the plan, the PIBT fallback's priorities) is reset by `reset` or a simulator at
    ``t == 0``; the episode is deterministic for a seed when no re-plan reaches ``replan_time_limit``.
    ``stats`` counts the re-plans, those that found a plan and the PIBT steps of the episode.
    """

    name = "lacam-lifelong"

    def __init__(self, replan_every: int = 12, replan_node_limit: int = 20000, replan_refine_turns: int = 4,
                 replan_time_limit: float = 2.0, carry_priorities: bool = True, release_arrivals: bool = True,
                 window_check: bool = False, seed: int = 0) -> None:
        for name, value in (("replan_every", replan_every), ("replan_node_limit", replan_node_limit)):
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if int(replan_refine_turns) != replan_refine_turns or replan_refine_turns < 0:
            raise ValueError(f"replan_refine_turns must be an integer >= 0, got {replan_refine_turns!r}")
        if not replan_time_limit > 0:
            raise ValueError(f"replan_time_limit must be > 0, got {replan_time_limit!r}")
        self.replan_every, self.replan_node_limit = int(replan_every), int(replan_node_limit)
        self.replan_refine_turns, self.replan_time_limit = int(replan_refine_turns), float(replan_time_limit)
        self.carry_priorities, self.release_arrivals = bool(carry_priorities), bool(release_arrivals)
        self.window_check = bool(window_check)
        self.planner = LaCAM(anytime=self.replan_refine_turns > 0, refine_turns=self.replan_refine_turns,
                             respect_episode_limit=False)
        self.seed = seed
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Forget the plan and start a new episode (from ``seed`` if given)."""
        if seed is not None:
            self.seed = seed
        self._fallback = PIBTPolicy(self.seed)
        self._plan: np.ndarray | None = None  # (k', N, 2) positions still to visit
        self._next = 0
        self._restart()
        self._rng = np.random.default_rng(self.seed)
        self.stats = {"replans": 0, "planned": 0, "pibt_steps": 0, "released_steps": 0, "pibt_windows": 0}

    def _replan(self, sim) -> None:
        inst = sim.instance
        w = sim.width
        goals = distinct_goals(sim.cells, sim.goal_cells, inst.distances, w)
        window = Instance(inst.grid, sim.positions, np.stack([goals // w, goals % w], axis=1))
        seed = self._replan_seed()
        sol = self.planner.plan(window, time_limit=self.replan_time_limit, seed=seed, node_limit=self.replan_node_limit,
                                priorities=self._since_goal if self.carry_priorities else None)
        self._plan, self._next = None, 0
        if sol.solved:
            self.stats["planned"] += 1
            paths = sol.paths[1: self.replan_every + 1]
            self._plan = paths if len(paths) else sol.paths[:1]  # everyone already on its (proxy) goal: wait
        if self.window_check:
            greedy = self._pibt_window(sim, goals, seed)
            if self._plan is None or window_progress(greedy, sim.positions, window.goals, inst.distances) > \
                    window_progress(self._plan, sim.positions, window.goals, inst.distances):
                self._plan = greedy
                self.stats["pibt_windows"] += 1

    def _pibt_window(self, sim, goal_cells: np.ndarray, seed: int) -> np.ndarray:
        """``(k, N, 2)``: the positions of ``replan_every`` PIBT steps from the current state toward the flat
        ``goal_cells`` (held fixed; priorities from the steps since each agent's last goal with a distance-ordered
        fraction, as the plans' roots, seeded tie-break)."""
        w = sim.width
        cells = pibt_window(sim.instance.grid.obstacles, sim.instance.distances, sim.cells, goal_cells, self._since_goal,
                            self.replan_every, seed)
        return np.stack([cells // w, cells % w], axis=2)

    def act(self, sim) -> np.ndarray:
        """Joint action ``(N,)`` int64 for the simulator's current state."""
        if sim.t == 0 and (self._replans or self.stats["pibt_steps"]):
            self.reset()
        pos = sim.positions
        self._count_steps_since_goal(sim.goal_cells)
        released = self._released()
        on_plan = ~released
        if self._plan is None or self._next >= len(self._plan) or (
                self._next > 0 and not np.array_equal(self._plan[self._next - 1][on_plan], pos[on_plan])):
            self._replan(sim)
            released = self._released()  # none: no plan step executed yet
        if self._plan is None:
            self.stats["pibt_steps"] += 1
            return self._fallback.act(sim)
        nxt = self._plan[self._next]
        self._next += 1
        if not released.any():
            return actions_from_moves(pos, nxt)
        try:
            actions = self._step_around_plan(sim, nxt, released)
        except ValueError:  # a planned move into a cell its released occupant cannot leave: plan again now
            self._replan(sim)
            if self._plan is None:
                self.stats["pibt_steps"] += 1
                return self._fallback.act(sim)
            self._next = 1
            return actions_from_moves(pos, self._plan[0])
        self.stats["released_steps"] += 1
        return actions

    def first_action(self, sim, steps_since_goal: np.ndarray | None = None) -> np.ndarray:
        """The teacher's joint action ``(N,)`` at a state it did not reach itself (a label for a state another
        policy visited): a fresh plan from ``sim``'s state, its root priorities from ``steps_since_goal``
        ``(N,)`` (the steps since each agent's last goal; None: all 0), and the plan's first step; PIBT's
        step when the budget finds no plan. Starts a new teacher episode (`reset`)."""
        self._start_at(sim, steps_since_goal)
        self._replan(sim)
        if self._plan is None:
            return self._fallback.act(sim)
        return actions_from_moves(sim.positions, self._plan[0])

    def _released(self) -> np.ndarray:
        """``(N,)`` bool: agents handed a new goal since the last re-plan (with ``release_arrivals``): their
        last goal came fewer steps ago than the ``_next`` plan steps executed since it. Once released an agent
        stays so until the next re-plan, even if its goal stream returns to the planned goal."""
        if not self.release_arrivals or self._plan is None:
            return np.zeros(len(self._since_goal), dtype=bool)
        return self._since_goal < self._next

    def _step_around_plan(self, sim, planned_next: np.ndarray, released: np.ndarray) -> np.ndarray:
        """One PIBT step in which the agents on the plan make its moves (fixed) and the released ones head for
        their new goals (distance preferences, swap rule, priorities from the steps since their last goal).
        Raises ValueError when the fixed moves cannot be completed to a collision-free configuration."""
        obstacles = sim.instance.grid.obstacles
        nbr = self._neighbors(obstacles)
        store = sim.instance.distances
        cells = np.asarray(sim.cells, dtype=np.int32)
        goal_cells = np.asarray(sim.goal_cells, dtype=np.int32)
        n = len(cells)
        costs = store.neighbour_costs(goal_cells, cells)
        prefs = np.empty((n, 5), dtype=np.int64)
        distance_preferences_kernel(cells, nbr, costs, self._rng.random((n, 5)), prefs)
        h_max = costs[:, 0][costs[:, 0] < UNREACHABLE].max(initial=0)
        priorities = self._since_goal + np.minimum(costs[:, 0], h_max) / (h_max + 1.0)
        fixed = np.where(released[:, None], -1, planned_next)
        _, actions = pibt_step(obstacles, sim.positions, prefs, priorities, fixed=fixed, goals=sim.goals,
                               distances=store, swap=True, nbr=nbr)
        return actions


def pibt_window(obstacles: np.ndarray, store: DistanceStore, cells: np.ndarray, goal_cells: np.ndarray,
                since_goal: np.ndarray, steps: int, seed: int, pibt: PIBTPolicy | None = None,
                guide: Guide | None = None) -> np.ndarray:
    """``(steps, N)`` int64 flat cells: ``steps`` PIBT steps from flat ``cells`` toward the flat ``goal_cells``
    (held fixed). Priorities: the steps since each agent's last goal ``since_goal`` plus a fraction ordered by
    distance (as step-wise PIBT's), seeded tie-break; the window is collision-free. ``pibt``: a `PIBTPolicy` to
    reuse (restarted from ``seed``; it keeps its map tables between calls). ``guide``: each step's preference
    orders come from it (`guide.Guide`, asked with the current goals) instead of distances."""
    if pibt is None:
        pibt = PIBTPolicy(seed)
    else:
        pibt.reset(seed)
    w = obstacles.shape[1]
    cur = np.asarray(cells, dtype=np.int64)
    fraction = initial_priorities(store.neighbour_costs(goal_cells, cur)[:, 0], pibt.rng)
    pibt.continue_from(np.asarray(since_goal, dtype=np.float64) + fraction, goal_cells)
    out = np.empty((steps, len(cur)), dtype=np.int64)
    for s in range(steps):
        prefs = None
        if guide is not None:
            prefs = check_guide_preferences(guide.preferences(cur[None], goal_cells), 1, len(cur))[0]
        moves = pibt.act_cells(obstacles, cur, goal_cells, store, preferences=prefs)
        cur = cur + MOVES[moves, 0] * w + MOVES[moves, 1]
        out[s] = cur
    return out


class WindowLNS(_RollingHorizon):
    """Rolling-horizon planning for lifelong MAPF: a PIBT window refined by LNS, ``act(sim) -> (N,)``.

    Every ``replan_every`` steps: roll PIBT out ``window`` steps toward the current goals, then run
    ``lns_rounds`` neighbourhood re-plans (`lns.LNSRefiner` with ``windowed=True``: ``subset_size`` agents
    re-planned by space-time A* against the others, kept when the summed windowed cost does not grow; an
    agent's cost is its arrival step, or the window plus its distance left at the window's end), and execute
    the first ``replan_every`` steps. With ``warm_start`` the previous window, shifted and extended by PIBT, is
    refined instead when it is cheaper than the fresh PIBT window (so improvements carry over). Conflicts are
    resolved inside the window only, as in RHCR; every executed step is collision-free. An agent that reaches
    its goal stays on it in the plan until the next re-plan hands it the next goal. Deterministic for a seed.

    ``rescue_patience`` (one-shot MAPF episodes only, ``sim.on_target == "nothing"``; 0: off): after that many
    steps without a new low of the agents' summed distance to their goals, LaCAM* plans the configuration within
    ``rescue_nodes`` nodes and ``rescue_refine_turns`` refinement turns (teams of at most ``rescue_max_agents``)
    and the team follows the plan while the state is the planned one (`rescue.RescuePlan`, the shield's rescue;
    ``rescue_deadline`` D > 0: also once the steps left are at most D plus the farthest agent's distance;
    ``rescue_fit``: planned to the steps left);
    then windows are planned afresh. ``stats["rescues"]`` / ``["rescue_steps"]`` count the plans and their steps.

    With a ``guide`` (``railgun-lns``: the U-Net's `railgun_policy.guide.PolicyGuide` for this instance) the
    warm start's extension step comes from PIBT driven by the guide's preference orders toward the current goals
    (with the shield's step-aside rule) instead of distances: one guide call per re-plan, so each step of a plan
    is first proposed by the guide and then refined by LNS. The fresh window stays distance PIBT (a guided one
    costs ``window`` calls per re-plan).
    """

    name = "pibt-lns"

    def __init__(self, window: int = 16, replan_every: int = 1, lns_rounds: int = 64, subset_size: int = 8,
                 max_expansions: int = 4000, warm_start: bool = True, seed: int = 0,
                 guide: Guide | None = None, rescue_patience: int = 0, rescue_deadline: int = 32,
                 rescue_fit: bool = True, rescue_nodes: int = 20000,
                 rescue_refine_turns: int = 4, rescue_max_agents: int = 1024) -> None:
        for name, value, low in (("window", window, 1), ("replan_every", replan_every, 1), ("lns_rounds", lns_rounds, 0),
                                 ("subset_size", subset_size, 1), ("max_expansions", max_expansions, 1),
                                 ("rescue_patience", rescue_patience, 0), ("rescue_deadline", rescue_deadline, 0),
                                 ("rescue_nodes", rescue_nodes, 1),
                                 ("rescue_refine_turns", rescue_refine_turns, 0),
                                 ("rescue_max_agents", rescue_max_agents, 1)):
            if int(value) != value or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if replan_every > window:
            raise ValueError(f"replan_every ({replan_every}) must not exceed the window ({window})")
        self.window, self.replan_every, self.lns_rounds = int(window), int(replan_every), int(lns_rounds)
        self.subset_size, self.max_expansions, self.warm_start = int(subset_size), int(max_expansions), bool(warm_start)
        self.rescue_patience, self.rescue_deadline = int(rescue_patience), int(rescue_deadline)
        self.rescue_fit, self.rescue_nodes = bool(rescue_fit), int(rescue_nodes)
        self.rescue_refine_turns, self.rescue_max_agents = int(rescue_refine_turns), int(rescue_max_agents)
        self.seed = seed
        self._pibt = PIBTPolicy(seed)  # the windows' PIBT (restarted per window; keeps its map tables)
        self.guide = guide
        # the warm start's extension: the windows' PIBT, or with a guide one under the shield's step-aside rule
        self._extension_pibt = self._pibt if guide is None else PIBTPolicy(seed, aside=True)
        if guide is not None:
            self.name = "railgun-lns"
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Forget the plan and start a new episode (from ``seed`` if given)."""
        if seed is not None:
            self.seed = seed
        self._plan: np.ndarray | None = None  # (window+1, N) flat cells, row 0 = the state it was made at
        self._next = 0
        self._restart()
        self._rescue = RescueRule()
        self._rescue_rng = np.random.default_rng(np.random.SeedSequence([int(self.seed) & 0xFFFFFFFF, 1 << 20]))
        self.stats = {"replans": 0, "lns_rounds": 0, "lns_kept": 0, "warm": 0, "cost_pibt": 0, "cost_refined": 0,
                      "guide_calls": 0, "guide_time": 0.0, "rescues": 0, "rescue_steps": 0}

    def _replan(self, sim) -> None:
        from .lns import LNSRefiner

        obstacles, store = sim.instance.grid.obstacles, sim.instance.distances
        nbr = self._neighbors(obstacles)
        cells = np.asarray(sim.cells, dtype=np.int64)
        goal_cells = np.asarray(sim.goal_cells, dtype=np.int64)
        seed = self._replan_seed()
        h, w = obstacles.shape
        dist = np.ascontiguousarray(store.fields(np.stack([goal_cells // w, goal_cells % w], axis=1)).reshape(len(cells), h * w))
        fresh = np.concatenate([cells[None], pibt_window(obstacles, store, cells, goal_cells, self._since_goal,
                                                         self.window, seed, self._pibt)])
        rng = np.random.default_rng(seed)
        refiner = LNSRefiner(fresh, dist, goal_cells, nbr, w, rng, self.subset_size,
                             max_expansions=self.max_expansions, windowed=True)
        self.stats["cost_pibt"] += refiner.cost
        if self.warm_start and self._plan is not None and np.array_equal(self._plan[self._next], cells):
            rest = self._plan[self._next:]
            steps = self.window + 1 - len(rest)
            t0 = time.perf_counter()
            tail = pibt_window(obstacles, store, rest[-1], goal_cells, self._since_goal + len(rest) - 1, steps,
                               seed + 1, self._extension_pibt, self.guide)
            if self.guide is not None:
                self.stats["guide_calls"] += steps
                self.stats["guide_time"] += time.perf_counter() - t0  # the guided steps: guide and PIBT
            warm = LNSRefiner(np.concatenate([rest, tail]), dist, goal_cells, nbr, w, rng, self.subset_size,
                              max_expansions=self.max_expansions, windowed=True)
            if warm.cost < refiner.cost:
                refiner = warm
                self.stats["warm"] += 1
        refiner.step(self.lns_rounds)
        self.stats["lns_rounds"] += refiner.rounds
        self.stats["lns_kept"] += refiner.accepted
        self.stats["cost_refined"] += refiner.cost
        self._plan, self._next = refiner.paths(), 0

    def first_action(self, sim, steps_since_goal: np.ndarray | None = None) -> np.ndarray:
        """The joint action ``(N,)`` at a state this planner did not reach itself (a label for a state another
        policy visited): a fresh refined window from ``sim``'s state, its PIBT priorities from
        ``steps_since_goal`` ``(N,)`` (None: all 0), and the window's first step. Starts a new episode (`reset`)."""
        self._start_at(sim, steps_since_goal)
        self._replan(sim)
        return self._step_actions(sim.width)

    def _step_actions(self, w: int) -> np.ndarray:
        here, there = self._plan[self._next], self._plan[self._next + 1]
        self._next += 1
        return actions_from_moves(np.stack([here // w, here % w], axis=1), np.stack([there // w, there % w], axis=1))

    def _rescue_actions(self, sim) -> np.ndarray | None:
        """The rescue plan's joint action at this state (`rescue.RescueRule`), or None; while a plan moves the
        team the window plan is dropped, so that the next window is planned from the state the plan leaves."""
        rescue = self._rescue
        dist = sim.instance.distances.cell_distances(sim.goal_cells, sim.cells)
        rescue.progress.update(int(dist.sum()))
        actions = rescue.actions(sim.instance.grid.obstacles, np.asarray(sim.positions), np.asarray(sim.goals), None,
                                 self._rescue_rng, self.rescue_patience, self.rescue_nodes, self.rescue_refine_turns,
                                 self.rescue_max_agents, self.rescue_deadline, sim.max_episode_steps - sim.t,
                                 int(dist.max(initial=0)), self.rescue_fit)
        self.stats["rescues"], self.stats["rescue_steps"] = rescue.plans, rescue.steps
        if actions is not None:
            self._plan = None
        return actions

    def act(self, sim) -> np.ndarray:
        """Joint action ``(N,)`` int64 for the simulator's current state."""
        if sim.t == 0 and self._replans:
            self.reset()
        self._count_steps_since_goal(sim.goal_cells)
        if self.rescue_patience > 0 and sim.on_target == "nothing":
            actions = self._rescue_actions(sim)
            if actions is not None:
                return actions
        if self._plan is None or self._next >= self.replan_every or \
                not np.array_equal(self._plan[self._next], np.asarray(sim.cells)):
            self._replan(sim)
        return self._step_actions(sim.width)
