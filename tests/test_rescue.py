"""The shield's rescue plans (``ShieldConfig.rescue_patience``): after K steps without a new low of the summed
distance, LaCAM* plans the configuration and the team follows the plan. Hand-worked episodes under a policy that
always stays, with the per-agent fallbacks and the team handoff off, so only a rescue can move anyone. Then the
shared pieces (`railgun_policy.planners.rescue`: the progress count by hand, the plan's replay and its refusals)
and the windowed LNS's rescue: a dead-end corridor that windowed re-planning does not unlock (one-shot MAPF only)."""

from __future__ import annotations

import numpy as np
import pytest

from railgun_env import Instance, Simulator, make_instance, parse_pogema_map
from railgun_env.baselines import AgentState
from railgun_env.distance import distance_store
from railgun_policy.evaluation.algorithms import AlgoConfig
from railgun_policy.settings import SamplingConfig, SettingsError, ShieldConfig
from railgun_policy.planners.lifelong import WindowLNS
from railgun_policy.planners.rescue import RescuePlan, RescueRule, SummedProgress
from stay_policy import always_stay_policy


def _shield(rescue_patience: int, **kw) -> ShieldConfig:
    # no distance bias, no progress fallback, no rule switch, no team handoff: "stay" unless a rescue plan moves
    # them; no deadline unless given (these episodes are shorter than the default deadline)
    kw.setdefault("rescue_deadline", 0)
    return ShieldConfig(patience=0, fallback_hold=0, distance_weight=0.0, rule_switch=0, team_patience=0,
                        rescue_patience=rescue_patience, **kw)


def _run(inst: Instance, shield: ShieldConfig, steps: int) -> tuple[Simulator, object]:
    pol = always_stay_policy()
    episode = pol.episode(shield=shield, sampling=SamplingConfig("argmax"))
    sim = Simulator(inst, collision_system="strict", max_episode_steps=steps)
    while not sim.done:
        sim.step(episode.act(sim))
    return sim, episode


@pytest.mark.parametrize("p", [1, 4])
def test_rescue_plan_is_followed_to_the_goals(p):
    """Open 2x6 map: A 2 cells from its goal, B 4 cells, on separate rows. The summed distance (6) makes no new
    low for p steps, so at step p LaCAM* plans both straight paths and the team follows them to the end: A arrives
    at p + 2 and B at p + 4 (a plan dropped at A's arrival would leave B standing)."""
    inst = Instance(parse_pogema_map("......\n......"), [[0, 0], [1, 0]], [[0, 2], [1, 4]])
    sim, episode = _run(inst, _shield(p), steps=30)
    m = sim.metrics()
    assert m["CSR"] == 1.0
    assert m["makespan"] == p + 4
    assert m["SoC"] == (p + 2) + (p + 4)
    assert episode.rescues == 1 and episode.rescue_steps == 4


@pytest.mark.parametrize("deadline", [6, 10])
def test_deadline_asks_for_the_plan_while_it_still_fits(deadline):
    """The map above, a 40-step episode, patience 50 (never reached): the summed distance never falls, yet no
    patience trigger comes. With deadline D the plan is asked for at the first step t with 40 - t <= D + 4 (B's
    distance, the farthest): t = 36 - D. A arrives at t + 2, B at t + 4. Without a deadline nobody moves."""
    inst = Instance(parse_pogema_map("......\n......"), [[0, 0], [1, 0]], [[0, 2], [1, 4]])
    sim, episode = _run(inst, _shield(50, rescue_deadline=deadline), steps=40)
    m, t = sim.metrics(), 36 - deadline
    assert m["CSR"] == 1.0 and m["makespan"] == t + 4 and m["SoC"] == (t + 2) + (t + 4)
    assert episode.rescues == 1 and episode.rescue_steps == 4
    sim, episode = _run(inst, _shield(50, rescue_deadline=0), steps=40)
    assert sim.metrics()["ISR"] == 0.0 and episode.rescues == 0


def test_deadline_attempts_are_patience_steps_apart():
    """Plans that cannot be made (a team above the cap) and a summed distance that falls every step (so the
    patience count never fires): with patience 3 and deadline 5, farthest agent 4 away, the rule asks at 9 steps
    left and then every 3 steps."""
    rule = RescueRule()
    positions, goals = np.array([[0, 0], [1, 0]]), np.array([[0, 2], [1, 4]])
    obstacles = np.zeros((2, 6), dtype=bool)
    asked = []
    for steps_left in range(12, 0, -1):
        rule.progress.update(100 + steps_left)
        before = rule.attempts
        rule.actions(obstacles, positions, goals, None, np.random.default_rng(0), 3, 100, 0, 1, 5, steps_left, 4)
        if rule.attempts > before:
            asked.append(steps_left)
    assert asked == [9, 6, 3] and rule.plans == 0
    unknown = RescueRule()  # no known episode limit: no deadline
    for total in range(12, 0, -1):
        unknown.progress.update(100 + total)
        unknown.actions(obstacles, positions, goals, None, np.random.default_rng(0), 3, 100, 0, 1, 5, None, 4)
    assert unknown.attempts == 0


def test_no_rescue_in_a_lifelong_episode_whatever_the_settings():
    """The map above as a lifelong episode of 40 steps (goal streams), the one-shot rescue settings with a
    deadline that would ask for a plan at the first step: the goals change under a plan, so none is made."""
    inst = Instance(parse_pogema_map("......\n......"), [[0, 0], [1, 0]],
                    goal_sequences=[np.array([[0, 2], [0, 0]] * 4), np.array([[1, 4], [1, 0]] * 4)])
    pol = always_stay_policy()
    episode = pol.episode(shield=_shield(1, rescue_deadline=64), sampling=SamplingConfig("argmax"))
    sim = Simulator(inst, collision_system="strict", on_target="restart", max_episode_steps=40)
    while not sim.done:
        sim.step(episode.act(sim))
    assert episode.rescues == 0 and sim.arrivals == 0


def test_no_rescue_for_teams_above_the_cap():
    """``rescue_max_agents`` 1: the two agents get no plan, so nobody moves."""
    inst = Instance(parse_pogema_map("......\n......"), [[0, 0], [1, 0]], [[0, 2], [1, 4]])
    sim, episode = _run(inst, _shield(2, rescue_max_agents=1), steps=30)
    assert sim.metrics()["ISR"] == 0.0 and episode.rescues == 0


def test_without_rescue_the_team_stays():
    inst = Instance(parse_pogema_map("......\n......"), [[0, 0], [1, 0]], [[0, 2], [1, 4]])
    sim, episode = _run(inst, _shield(0), steps=30)
    assert sim.metrics()["ISR"] == 0.0 and episode.rescues == 0


def test_rescue_solves_a_corridor_swap():
    """Two agents facing each other in a corridor with one side pocket must use the pocket to pass: the rescue's
    plan does it (collision-free: the strict simulator raises on a vertex or edge conflict)."""
    inst = Instance(parse_pogema_map(".....\n##.##"), [[0, 0], [0, 4]], [[0, 4], [0, 0]])
    sim, episode = _run(inst, _shield(3), steps=40)
    m = sim.metrics()
    assert m["CSR"] == 1.0 and m["a_collisions"] == 0
    # 3 idle steps, then at least the 4 moves each needs plus the detour into the pocket and back
    assert m["makespan"] >= 3 + 4 + 2 and episode.rescues == 1


def test_rescue_is_collision_free_in_a_crowd():
    inst = make_instance("maze", num_agents=40, seed=3)
    sim, episode = _run(inst, _shield(2), steps=256)
    m = sim.metrics()
    assert m["a_collisions"] == 0 and m["o_collisions"] == 0
    assert m["CSR"] == 1.0 and episode.rescues >= 1


def test_plan_is_dropped_when_the_state_leaves_it():
    """After the rescue starts, a state other than the plan's next one ends the plan: the stay policy then waits."""
    grid = parse_pogema_map("......\n......")
    obstacles = grid.obstacles
    w = obstacles.shape[1]
    start = np.array([0 * w + 0, 1 * w + 0])
    goals = np.array([0 * w + 2, 1 * w + 4])
    store = distance_store(obstacles)
    episode = always_stay_policy().episode(shield=_shield(2), sampling=SamplingConfig("argmax"))
    for t in range(2):
        assert episode.act(AgentState(obstacles, start, goals, None, store, t)).tolist() == [0, 0]
    moving = episode.act(AgentState(obstacles, start, goals, None, store, 2))
    assert (moving != 0).all() and episode.rescues == 1  # the plan's first step: both move right
    # the agents did not move (as if the step had been refused): the plan is dropped, the policy's "stay" again
    assert episode.act(AgentState(obstacles, start, goals, None, store, 3)).tolist() == [0, 0]
    assert episode.state.rescue.plan is None


def test_rescue_settings_are_checked_and_stored_only_when_on():
    for bad in ({"rescue_patience": -1}, {"rescue_nodes": 0}, {"rescue_refine_turns": -1}, {"rescue_max_agents": 0},
                {"rescue_deadline": -1}):
        with pytest.raises(SettingsError, match=next(iter(bad))):
            ShieldConfig(**bad)
    on = AlgoConfig(shield=ShieldConfig(rescue_patience=8, rescue_nodes=500)).run_settings("railgun-shield")
    stored = (on["rescue_patience"], on["rescue_nodes"], on["rescue_refine_turns"], on["rescue_max_agents"])
    assert stored == (8, 500, 4, 1024)
    off = AlgoConfig(shield=ShieldConfig(rescue_patience=0)).run_settings("railgun-shield")
    assert not {"rescue_patience", "rescue_nodes", "rescue_refine_turns", "rescue_max_agents"} & set(off)
    assert (on["rescue_deadline"], on["rescue_fit"]) == (32, True)  # the one-shot defaults
    before = AlgoConfig(shield=ShieldConfig(rescue_patience=8, rescue_deadline=0, rescue_fit=False))
    # off: not stored, so folders from before these options stay comparable
    assert not {"rescue_deadline", "rescue_fit"} & set(before.run_settings("railgun-shield"))
    late = AlgoConfig(shield=ShieldConfig(rescue_patience=8, rescue_deadline=24, rescue_fit=True))
    for algorithm in ("railgun-shield", "pibt-lns"):
        stored = late.run_settings(algorithm, "mapf")
        assert (stored["rescue_deadline"], stored["rescue_fit"]) == (24, True)
    with pytest.raises(SettingsError, match="rescue_fit"):
        ShieldConfig(rescue_fit=1)


def test_summed_progress_counts_steps_since_a_new_low():
    progress = SummedProgress()
    # sums 10, 9, 9, 9, 8, 8, 12 (no new low), then a new goal: the count starts again
    idles = [progress.update(t) for t in (10, 9, 9, 9, 8, 8, 12)]
    assert idles == [0, 0, 1, 2, 0, 1, 2]
    assert progress.update(20, new_goal=True) == 0 and progress.best == 20
    assert progress.update(19) == 0


def corridor(length: int = 6, settled_row: int = 4) -> Instance:
    """A dead-end corridor (column 1, rows 0..length-1) above an open bottom row. Agent 0 sits on its goal inside
    the corridor; agent 1 starts in the bottom row below it and must reach the dead end (row 0), so agent 0 has
    to leave the corridor, let it pass and come back."""
    grid = parse_pogema_map("\n".join(["#.#"] * length + ["..."]))
    return Instance(grid, np.array([[settled_row, 1], [length, 1]]), np.array([[settled_row, 1], [0, 1]]),
                    max_episode_steps=64)


def test_rescue_plan_replays_a_collision_free_plan_to_the_goals():
    inst = corridor()
    rng = np.random.default_rng(0)
    plan = RescuePlan.make(inst.grid.obstacles, inst.starts, inst.goals, np.arange(2), rng, 20000, 4, 1024)
    assert plan is not None
    sim = Simulator(inst, on_target="nothing", max_episode_steps=64)
    while (actions := plan.next_actions(sim.positions, sim.goals)) is not None:
        before = sim.positions.copy()
        sim.step(actions)
        assert (sim.positions != before).any() or (actions == 0).all()
    m = sim.metrics()
    assert m["CSR"] == 1.0 and m["a_collisions"] == 0
    # agent 0 leaves (2 steps down, 1 aside) while agent 1 steps aside, so agent 1 needs more than its 6 steps
    assert m["makespan"] > 6


def _arrivals(paths: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Each agent's arrival step in ``paths`` ``(T + 1, N, 2)``: the first step from which it stays on its goal."""
    on_goal = (paths == goals[None]).all(axis=2)
    stays = np.flip(np.logical_and.accumulate(np.flip(on_goal, axis=0), axis=0), axis=0)
    return len(paths) - stays.sum(axis=0)


def test_a_fitted_rescue_plan_brings_every_agent_within_the_steps_left():
    """24 agents in a generated 12x12 maze, 2,000 nodes, 2 turns: the plan refined on SoC alone has agents
    arriving after step 19; planned to 19 steps left (``steps_left``) every agent arrives by then, and the plan
    is still collision-free (no two agents in one cell, no swaps)."""
    inst = make_instance("maze", num_agents=24, seed=8, height=12, width=12)
    args = (inst.grid.obstacles, inst.starts, inst.goals, np.arange(24))
    plain = RescuePlan.make(*args, np.random.default_rng(0), 2000, 2, 1024)
    fitted = RescuePlan.make(*args, np.random.default_rng(0), 2000, 2, 1024, steps_left=19)
    assert _arrivals(plain.paths, inst.goals).max() > 19
    assert _arrivals(fitted.paths, inst.goals).max() <= 19
    cells = fitted.paths[..., 0] * 12 + fitted.paths[..., 1]
    assert all(len(set(row)) == 24 for row in cells.tolist())
    swaps = (cells[1:, :, None] == cells[:-1, None, :]) & (cells[:-1, :, None] == cells[1:, None, :])
    assert not (swaps & ~np.eye(24, dtype=bool)[None]).any()


def test_rescue_plan_stops_when_the_state_leaves_it():
    inst = corridor()
    plan = RescuePlan.make(inst.grid.obstacles, inst.starts, inst.goals, np.arange(2), np.random.default_rng(0),
                           20000, 4, 1024)
    first = plan.next_actions(inst.starts, inst.goals)
    assert first is not None and (first != 0).any()
    # the agents did not move as planned: the plan is dropped
    assert plan.next_actions(inst.starts, inst.goals) is None


def test_rescue_plan_refuses_shared_goals_and_large_teams():
    grid = parse_pogema_map("\n".join(["...."] * 3))
    obstacles = grid.obstacles
    starts = np.array([[0, 0], [2, 3]])
    rng = np.random.default_rng(0)
    assert RescuePlan.make(obstacles, starts, np.array([[1, 1], [1, 1]]), np.arange(2), rng, 100, 0, 1024) is None
    assert RescuePlan.make(obstacles, starts, np.array([[1, 1], [1, 2]]), np.arange(2), rng, 100, 0, 1) is None
    assert RescuePlan.make(obstacles, starts, np.array([[1, 1], [1, 2]]), np.arange(2), rng, 100, 0, 2) is not None


def run(inst: Instance, planner: WindowLNS, on_target: str = "nothing", **sim_kwargs):
    sim = Simulator(inst, on_target=on_target, max_episode_steps=inst.max_episode_steps, **sim_kwargs)
    planner.reset(seed=0)
    while not sim.done:
        sim.step(planner.act(sim))
    return sim.metrics()


def test_window_lns_hands_a_stalled_corridor_to_a_rescue_plan():
    inst = corridor()
    planner = WindowLNS(window=4, lns_rounds=16, subset_size=2, rescue_patience=16)
    m = run(inst, planner)
    assert m["CSR"] == 1.0 and m["a_collisions"] == 0
    assert planner.stats["rescues"] >= 1 and planner.stats["rescue_steps"] > 0
    again = WindowLNS(window=4, lns_rounds=16, subset_size=2, rescue_patience=16)
    assert run(inst, again) == m  # deterministic for a seed


def test_window_lns_never_rescues_in_lifelong_runs():
    inst = corridor()
    inst = Instance(inst.grid, inst.starts, goal_sequences=[np.array([[4, 1], [6, 0]]), np.array([[0, 1], [6, 2]])],
                    max_episode_steps=24)
    planner = WindowLNS(window=4, lns_rounds=16, subset_size=2, rescue_patience=1)
    run(inst, planner, on_target="restart")
    assert planner.stats["rescues"] == 0


def test_window_lns_rescue_deadline():
    """The corridor with patience 1000 (never reached in 64 steps): no rescue, unsolved; with a deadline of 32 the
    plan comes once the steps left fall to 32 plus the farthest distance, and the corridor is solved."""
    patient = WindowLNS(window=4, lns_rounds=16, subset_size=2, rescue_patience=1000, rescue_deadline=0)
    assert run(corridor(), patient)["CSR"] < 1.0 and patient.stats["rescues"] == 0
    late = WindowLNS(window=4, lns_rounds=16, subset_size=2, rescue_patience=1000, rescue_deadline=32)
    m = run(corridor(), late)
    assert m["CSR"] == 1.0 and m["a_collisions"] == 0 and late.stats["rescues"] == 1


@pytest.mark.parametrize("kwargs", [{"rescue_patience": -1}, {"rescue_nodes": 0}, {"rescue_max_agents": 0},
                                    {"rescue_deadline": -2}])
def test_window_lns_rejects_bad_rescue_settings(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        WindowLNS(**kwargs)


def test_pibt_lns_records_count_its_rescues_in_one_shot_runs():
    from railgun_policy.evaluation.algorithms import run_classical
    from railgun_policy.settings import WindowLNSConfig

    config = AlgoConfig(window_lns=WindowLNSConfig(lns_window=4, lns_rounds=16, lns_subset=2))
    rec = run_classical(corridor(), "pibt-lns", "mapf", config)
    assert rec["CSR"] == 1.0 and rec["rescues"] >= 1 and rec["rescue_steps"] > 0
    assert config.run_settings("pibt-lns", "mapf")["rescue_patience"] == 16
    assert "rescue_patience" not in config.run_settings("pibt-lns", "lmapf")
    off = AlgoConfig(shield=ShieldConfig(rescue_patience=0), window_lns=config.window_lns)
    rec = run_classical(corridor(), "pibt-lns", "mapf", off)
    assert "rescues" not in rec and rec["CSR"] < 1.0  # the corridor of the test above, unsolved without a rescue
