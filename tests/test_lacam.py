"""LaCAM / LaCAM*: optimal sum of loss against a brute-force joint-state Dijkstra on tiny maps, proven
unsolvability, limits, bad input, determinism, and POGEMA metrics equal to a strict simulator replay."""

from __future__ import annotations

import heapq
import itertools

import numpy as np
import pytest

from railgun_env import Instance, InstanceError, Simulator, load_pogema_instances, parse_pogema_map
from railgun_env.distance import distance_field
from railgun_policy.planners import pogema_metrics, validate_solution
from railgun_policy.planners.lacam import LaCAM, plan
from railgun_policy.planners.lns import LNSRefiner, space_time_astar
from railgun_policy.planners.pibt import actions_from_moves, neighbor_table
from time_expanded import reachable_layers

MOVES = [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]


def brute_force_sum_of_loss(grid, starts, goals):
    """Optimal sum of loss (agents not staying on their goal, summed over steps) by Dijkstra over joint
    configurations; None when the goal configuration cannot be reached."""
    obs = grid.obstacles
    h, w = obs.shape
    starts = tuple(map(tuple, starts))
    goals = tuple(map(tuple, goals))

    def options(c):
        out = []
        for dr, dc in MOVES:
            r, q = c[0] + dr, c[1] + dc
            if 0 <= r < h and 0 <= q < w and not obs[r, q]:
                out.append((r, q))
        return out

    best = {starts: 0}
    queue = [(0, starts)]
    while queue:
        g, conf = heapq.heappop(queue)
        if g > best[conf]:
            continue
        if conf == goals:
            return g
        for nxt in itertools.product(*[options(c) for c in conf]):
            if len(set(nxt)) < len(nxt):
                continue
            if any(nxt[i] == conf[j] and nxt[j] == conf[i] for i in range(len(conf)) for j in range(i + 1, len(conf))):
                continue
            cost = sum(not (conf[i] == goals[i] and nxt[i] == goals[i]) for i in range(len(conf)))
            if g + cost < best.get(nxt, 1 << 30):
                best[nxt] = g + cost
                heapq.heappush(queue, (g + cost, nxt))
    return None


TINY_MAPS = ["...\n...", "...\n.#.\n...", "..#\n...\n#..", "....\n.##.\n...."]


def tiny_instances(count, seed):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        grid = parse_pogema_map(TINY_MAPS[len(out) % len(TINY_MAPS)])
        cells = np.argwhere(~grid.obstacles)
        n = 3 if len(cells) <= 9 else int(rng.integers(2, 4))
        pick = rng.choice(len(cells), 2 * n, replace=False)
        inst = Instance(grid, cells[pick[:n]], cells[pick[n:]], max_episode_steps=64)
        try:
            inst.validate()
        except InstanceError:
            continue
        out.append(inst)
    return out


@pytest.mark.parametrize("inst", tiny_instances(12, seed=0), ids=lambda i: f"{i.num_agents}ag")
def test_lacam_star_reaches_brute_force_optimum(inst):
    opt = brute_force_sum_of_loss(inst.grid, inst.starts, inst.goals)
    sol = LaCAM(lns=False).plan(inst, time_limit=30.0, seed=1)
    if opt is None:
        assert sol.status == "no_solution"
        return
    assert sol.status == "solved"
    validate_solution(inst, sol.paths)
    assert sol.optimal, "the search space of a tiny instance must be exhausted"
    assert sol.sum_of_loss == opt
    # the default planner (with LNS) never returns a worse sum of loss than the proven optimum allows it to
    full = plan(inst, time_limit=30.0, seed=2)
    validate_solution(inst, full.paths)
    assert full.sum_of_loss >= opt and full.soc <= sol.soc


def test_vanilla_lacam_first_solution_is_valid():
    for inst in tiny_instances(6, seed=3):
        sol = LaCAM(anytime=False).plan(inst, time_limit=10.0, seed=0)
        if sol.solved:
            validate_solution(inst, sol.paths)
            assert sol.time_to_first_solution is not None and sol.time_to_first_solution <= sol.runtime
        else:
            assert sol.status == "no_solution" and brute_force_sum_of_loss(inst.grid, inst.starts, inst.goals) is None


@pytest.mark.parametrize("k", [2, 3, 5])
def test_swap_in_corridor_is_proven_unsolvable(k):
    grid = parse_pogema_map("." * k)
    inst = Instance(grid, [[0, 0], [0, k - 1]], [[0, k - 1], [0, 0]])
    sol = LaCAM().plan(inst, time_limit=10.0, seed=0)
    assert sol.status == "no_solution" and sol.paths is None
    assert brute_force_sum_of_loss(grid, inst.starts, inst.goals) is None


def test_corridor_with_a_bay_is_solved_optimally():
    grid = parse_pogema_map(".....\n##.##")
    inst = Instance(grid, [[0, 0], [0, 4]], [[0, 4], [0, 0]])
    opt = brute_force_sum_of_loss(grid, inst.starts, inst.goals)
    sol = LaCAM(lns=False).plan(inst, time_limit=10.0, seed=0)
    validate_solution(inst, sol.paths)
    assert sol.optimal and sol.sum_of_loss == opt


def test_already_solved_instance():
    inst = Instance(parse_pogema_map("...\n..."), [[0, 0], [1, 2]], [[0, 0], [1, 2]])
    sol = plan(inst, time_limit=1.0)
    assert sol.status == "solved" and sol.paths.shape == (1, 2, 2)
    assert (sol.soc, sol.makespan, sol.sum_of_loss) == (2, 1, 0)


def test_bad_input_rejected_before_search():
    grid = parse_pogema_map("..#..")
    with pytest.raises(InstanceError, match="unreachable"):
        plan(Instance(grid, [[0, 0]], [[0, 4]]))
    with pytest.raises(InstanceError, match="duplicate goal"):
        plan(Instance(grid, [[0, 0], [0, 1]], [[0, 1], [0, 1]]))


def open_instance(n=20, side=8, seed=0):
    grid = parse_pogema_map("\n".join(["." * side] * side))
    cells = np.argwhere(~grid.obstacles)
    pick = np.random.default_rng(seed).choice(len(cells), 2 * n, replace=False)
    return Instance(grid, cells[pick[:n]], cells[pick[n:]], max_episode_steps=64)


def test_limits_return_status_not_exception():
    inst = open_instance()
    sol = plan(inst, time_limit=0.0)
    assert sol.status == "timeout" and sol.paths is None
    sol = LaCAM(anytime=False).plan(inst, time_limit=10.0, node_limit=2)
    assert sol.status == "node_limit" and sol.paths is None and sol.nodes == 2


def test_the_search_reads_time_from_the_given_clock():
    """A clock that stands still never reaches a time limit: the anytime search runs until its refinement
    turns are spent and reports 0 s; a clock that jumps a second per reading times out at the search's first
    check, before any solution."""
    inst = open_instance()
    still = LaCAM(refine_turns=3).plan(inst, time_limit=1e-9, clock=lambda: 100.0)
    assert still.solved and still.runtime == 0.0 and still.time_to_first_solution == 0.0
    validate_solution(inst, still.paths)
    ticks = itertools.count()
    jumping = LaCAM().plan(inst, time_limit=0.5, clock=lambda: float(next(ticks)))
    assert jumping.status == "timeout" and jumping.paths is None


def test_determinism_under_seed():
    inst = open_instance(seed=4)
    a = LaCAM(anytime=False).plan(inst, time_limit=10.0, seed=7)
    b = LaCAM(anytime=False).plan(inst, time_limit=10.0, seed=7)
    assert a.solved and np.array_equal(a.paths, b.paths) and a.nodes == b.nodes
    # an exhausted anytime search is deterministic too
    tiny = tiny_instances(1, seed=5)[0]
    c = LaCAM().plan(tiny, time_limit=30.0, seed=3)
    d = LaCAM().plan(tiny, time_limit=30.0, seed=3)
    assert c.optimal and np.array_equal(c.paths, d.paths)
    # a refinement budget in turns is deterministic too, and refinement never makes the plan worse
    e = LaCAM(refine_turns=2, slice_rounds=8).plan(inst, time_limit=30.0, seed=7)
    f = LaCAM(refine_turns=2, slice_rounds=8).plan(inst, time_limit=30.0, seed=7)
    assert np.array_equal(e.paths, f.paths) and e.soc <= a.soc
    validate_solution(inst, e.paths)


def replay_metrics(inst, paths):
    sim = Simulator(inst, collision_system="strict", on_target="nothing", max_episode_steps=inst.max_episode_steps)
    t = 0
    while not sim.done:
        sim.step(actions_from_moves(paths[t], paths[t + 1]) if t + 1 < len(paths) else np.zeros(inst.num_agents, int))
        t += 1
    return sim.metrics()


def test_metrics_equal_strict_simulator_replay(pogema):
    insts = load_pogema_instances(pogema / "mapf" / "03-warehouse.jsonl")
    inst = next(i for i in insts if i.num_agents == 64)
    # a refinement budget in turns, not seconds: the same plan on any machine, numba cache cold or warm
    sol = plan(inst, time_limit=120.0, seed=0, refine_turns=2)
    assert sol.solved, sol.status
    validate_solution(inst, sol.paths)
    m = sol.metrics(inst.goals, inst.max_episode_steps)
    sim = replay_metrics(inst, sol.paths)
    assert (m["CSR"], m["ISR"], m["SoC"], m["makespan"]) == (sim["CSR"], sim["ISR"], sim["SoC"], sim["makespan"]) == (
        1.0, 1.0, sol.soc, sol.makespan)
    assert sol.soc >= inst.lower_bound_soc()
    # a shorter episode truncates the solution exactly as POGEMA scores it
    short = Instance(inst.grid, inst.starts, inst.goals, max_episode_steps=sol.makespan - 5)
    m = sol.metrics(inst.goals, short.max_episode_steps)
    sim = replay_metrics(short, sol.paths)
    assert m["CSR"] == 0.0
    assert (m["CSR"], m["ISR"], m["SoC"], m["makespan"]) == (sim["CSR"], sim["ISR"], sim["SoC"], sim["makespan"])


# ----------------------------------------------------------------------------------------- LNS refinement


def bfs_earliest_arrival(obs, occ, start, goal):
    """Earliest t with (t, goal) reachable from (0, start) in the time-expanded grid, avoiding occupied
    cells and swaps with the occupants, with no other agent at the goal from t on; -1 if none (plain BFS)."""
    visits = [t for t in range(occ.shape[0]) if occ[t, goal] >= 0]
    last = max(visits) if visits else -1
    for t, frontier in reachable_layers(obs, occ, start):
        if goal in frontier and t > last:
            return t
    return -1


def test_space_time_astar_matches_bfs():
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(150):
        obs = rng.random((5, 6)) < 0.2
        free = np.flatnonzero(~obs.ravel())
        if len(free) < 6:
            continue
        hz = int(rng.integers(3, 15))
        occ = np.full((hz + 1, obs.size), -1, dtype=np.int32)
        for j in range(int(rng.integers(0, 6))):  # random occupancy of "other agents"
            for t in range(hz + 1):
                if rng.random() < 0.5:
                    occ[t, free[rng.integers(len(free))]] = j
        start, goal = (int(x) for x in rng.choice(free, 2, replace=False))
        occ[0, start] = -1
        nbr = neighbor_table(obs)
        dist = distance_field(obs, divmod(goal, obs.shape[1])).ravel().astype(np.int32)
        stamp = np.zeros_like(occ)
        parent = np.empty_like(occ)
        heap = np.empty(occ.size + 8, dtype=np.int64)
        out = np.empty(hz + 1, dtype=np.int32)
        a = space_time_astar(start, goal, dist, occ, nbr, stamp, 1, parent, heap, out, 1 << 30)
        assert a == bfs_earliest_arrival(obs, occ, start, goal)
        # with an arrival bound: the same path if it arrives in time, else none
        limit = int(rng.integers(0, hz + 1))
        bounded = space_time_astar(start, goal, dist, occ, nbr, np.zeros_like(occ), 1, parent, heap,
                                   np.empty(hz + 1, dtype=np.int32), 1 << 30, limit)
        assert bounded == (a if 0 <= a <= limit else -1)
        if a >= 0:
            path = out[: a + 1]
            assert path[0] == start and path[-1] == goal
            for t in range(a):
                assert path[t + 1] in nbr[path[t]] and occ[t + 1, path[t + 1]] < 0
            checked += 1
    assert checked > 30


def test_lns_refiner_keeps_solutions_valid_and_never_worse():
    inst = open_instance(n=24, side=7, seed=2)
    sol = LaCAM(anytime=False).plan(inst, time_limit=10.0, seed=0)
    w = inst.grid.width

    dist = np.ascontiguousarray(inst.distances.fields(inst.goals).reshape(inst.num_agents, -1))
    goal_cell = (inst.goals[:, 0] * w + inst.goals[:, 1]).astype(np.int32)
    ref = LNSRefiner(sol.paths[..., 0] * w + sol.paths[..., 1], dist, goal_cell, neighbor_table(inst.grid.obstacles), w,
                     np.random.default_rng(0), subset_size=4)
    assert ref.cost == sol.soc
    last = ref.cost
    for _ in range(6):
        ref.step(40)
        cells = ref.paths()
        paths = np.stack([cells // w, cells % w], axis=2)
        validate_solution(inst, paths)
        assert pogema_metrics(paths, inst.goals)["SoC"] == ref.cost <= last
        last = ref.cost
    assert ref.accepted > 0 and ref.cost >= inst.lower_bound_soc()



@pytest.mark.parametrize("deadline", [None, 14])
def test_bounded_lns_keeps_exactly_the_rounds_of_unbounded_lns(deadline):
    """Cutting a re-plan off once its round cannot be kept changes nothing but the work: after the same
    rounds from the same random stream, both refiners hold the same paths."""
    inst = open_instance(n=16, side=6, seed=4)
    sol = LaCAM(anytime=False).plan(inst, time_limit=10.0, seed=0)
    w = inst.grid.width
    start = sol.paths if deadline is None else np.concatenate([np.repeat(sol.paths[:1], 10, axis=0), sol.paths])
    dist = np.ascontiguousarray(inst.distances.fields(inst.goals).reshape(inst.num_agents, -1))
    goal_cell = (inst.goals[:, 0] * w + inst.goals[:, 1]).astype(np.int32)
    refiners = [LNSRefiner(start[..., 0] * w + start[..., 1], dist, goal_cell, neighbor_table(inst.grid.obstacles), w,
                           np.random.default_rng(5), subset_size=4, deadline_step=deadline, bounded=b)
                for b in (True, False)]
    for _ in range(8):
        for ref in refiners:
            ref.step(15)
        assert np.array_equal(refiners[0].paths(), refiners[1].paths())
        assert refiners[0].accepted == refiners[1].accepted
    assert 0 < refiners[0].accepted < refiners[0].rounds


def test_lateness_counts_steps_past_the_deadline():
    from railgun_policy.planners.lacam import lateness

    goals = np.array([[0, 2], [1, 0]])
    # agent 0 reaches (0, 2) at t=2 and stays; agent 1 leaves its goal at t=1 and is back at t=4
    paths = np.array([
        [[0, 0], [1, 0]],
        [[0, 1], [1, 1]],
        [[0, 2], [1, 1]],
        [[0, 2], [1, 1]],
        [[0, 2], [1, 0]],
    ])
    assert lateness(paths, goals, None) == 0
    assert lateness(paths, goals, 4) == 0
    assert lateness(paths, goals, 3) == 1  # agent 1 arrives at 4
    assert lateness(paths, goals, 1) == 1 + 3
    assert lateness(paths, goals, 0) == 2 + 4


def test_lns_with_a_deadline_never_raises_lateness_and_keeps_solutions_valid():
    """A solution whose agents all wait 12 steps before moving is late for a 14-step episode; the refiner
    must bring it inside (the agents' shortest paths are short) without ever raising the lateness, and the
    cost may only fall while the lateness stays the same."""
    inst = open_instance(n=10, side=6, seed=3)
    sol = LaCAM(anytime=False).plan(inst, time_limit=10.0, seed=0)
    w = inst.grid.width
    delayed = np.concatenate([np.repeat(sol.paths[:1], 12, axis=0), sol.paths])
    validate_solution(inst, delayed)
    dist = np.ascontiguousarray(inst.distances.fields(inst.goals).reshape(inst.num_agents, -1))
    goal_cell = (inst.goals[:, 0] * w + inst.goals[:, 1]).astype(np.int32)
    ref = LNSRefiner(delayed[..., 0] * w + delayed[..., 1], dist, goal_cell, neighbor_table(inst.grid.obstacles), w,
                     np.random.default_rng(0), subset_size=3, deadline_step=14)
    assert ref.lateness > 0
    last = (ref.lateness, ref.cost)
    for _ in range(10):
        ref.step(10)
        cells = ref.paths()
        paths = np.stack([cells // w, cells % w], axis=2)
        validate_solution(inst, paths)
        now = (ref.lateness, ref.cost)
        assert now <= last
        last = now
    assert ref.lateness == 0 and ref.makespan <= 14


@pytest.mark.parametrize("first", [0, 1])
def test_carried_priorities_decide_who_crosses_first(first):
    """5x5 open grid, agent 0 goes (0,2) -> (4,2), agent 1 goes (2,0) -> (2,4): both reach (2,2) at step 2
    on a shortest path, so in the first plan (PIBT-like) the agent with the higher carried priority keeps its
    4-step path and the other one costs more than 4."""
    grid = parse_pogema_map("\n".join(["....."] * 5))
    inst = Instance(grid, [[0, 2], [2, 0]], [[4, 2], [2, 4]])
    priorities = np.zeros(2)
    priorities[first] = 10
    sol = LaCAM(anytime=False).plan(inst, time_limit=10.0, seed=0, priorities=priorities)
    assert sol.solved
    validate_solution(inst, sol.paths, allow_trailing=True)
    arrival = [int(np.flatnonzero((sol.paths[:, i] == inst.goals[i]).all(axis=1))[0]) for i in range(2)]
    assert arrival[first] == 4 and arrival[1 - first] > 4


@pytest.mark.parametrize("bad", [[1.0], [1.0, -1.0], [0.5, 0.0], [np.nan, 0.0]])
def test_carried_priorities_are_checked(bad):
    inst = Instance(parse_pogema_map("...\n..."), [[0, 0], [1, 2]], [[0, 2], [1, 0]])
    with pytest.raises(ValueError, match="priorities must be 2 non-negative integers"):
        LaCAM().plan(inst, time_limit=1.0, priorities=bad)
