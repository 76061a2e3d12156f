"""RailgunPolicy: shapes on any map, masking, the shield's collision-freedom, checkpoints and their errors."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import railgun_env  # noqa: F401  (registers the envs)
from railgun_env import Instance, Simulator, make_instance
from railgun_env.distance import distance_fields
from railgun_policy.features import build_features
from railgun_policy.policy import CheckpointError, RailgunPolicy
from railgun_policy.settings import SamplingConfig, SettingsError, ShieldConfig
from stay_policy import always_stay_policy


@pytest.fixture(scope="module")
def policy() -> RailgunPolicy:
    return RailgunPolicy.from_preset("tiny", device="cpu", seed=0)


@pytest.mark.parametrize("kind, n", [("puzzle", 3), ("warehouse", 40), ("maze", 20)])
def test_logits_on_any_map_are_the_unets_on_features_built_apart(policy, kind, n):
    inst = make_instance(kind, num_agents=n, seed=1)
    sim = Simulator(inst)
    obstacles = inst.grid.obstacles
    x = build_features(obstacles, sim.positions, sim.goals, distance_fields(obstacles, sim.goals))
    with torch.no_grad():
        expected = policy.model.eval()(torch.from_numpy(x)[None])[0].numpy()
    assert expected.shape == (5,) + inst.grid.shape
    np.testing.assert_allclose(policy.logits(sim), expected, rtol=1e-5, atol=1e-5)
    batch = policy.logits([sim, sim])
    assert len(batch) == 2
    for b in batch:
        np.testing.assert_allclose(b, expected, rtol=1e-5, atol=1e-5)


def test_illegal_moves_are_masked(policy):
    inst = make_instance("maze", num_agents=30, seed=2)
    sim = Simulator(inst)
    probs = policy.agent_probabilities(sim)
    pos = sim.positions
    deltas = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]])
    for i, (r, c) in enumerate(pos):
        for a, (dr, dc) in enumerate(deltas):
            rr, cc = r + dr, c + dc
            blocked = not (0 <= rr < inst.grid.height and 0 <= cc < inst.grid.width) or inst.grid.obstacles[rr, cc]
            if blocked:
                assert probs[i, a] == 0.0
    np.testing.assert_allclose(probs.sum(axis=1), 1.0)
    # unshielded actions never bump into obstacles
    while not sim.done:
        sim.step(policy.act(sim, shield=None))
    assert sim.metrics()["o_collisions"] == 0


@pytest.mark.parametrize("mode", ["sample", "argmax"])
def test_shielded_actions_are_collision_free(policy, mode):
    for seed in range(3):
        inst = make_instance("random", num_agents=60, seed=seed, height=16, width=16, density=0.2)
        sim = Simulator(inst, collision_system="strict", max_episode_steps=40)
        policy.reset(seed=seed)
        while not sim.done:  # strict raises ConflictError on any vertex, swap or obstacle conflict
            sim.step(policy.act(sim, sampling=SamplingConfig(action_mode=mode)))


def test_gym_observation_and_array_state_give_the_same_actions(policy):
    env = gym.make("RailgunMAPF-v0", map="warehouse", num_agents=16, seed=3)
    obs, _ = env.reset(seed=3)
    sim = env.unwrapped.simulator
    state = (sim.instance.grid.obstacles, sim.positions, sim.goals)
    a = policy.act(obs, shield=None, sampling=SamplingConfig("argmax"))
    b = policy.act(state, shield=None, sampling=SamplingConfig("argmax"))
    assert a.tolist() == b.tolist()
    obs, *_ = env.step(policy.act(obs))
    with pytest.raises(TypeError, match="state must be a Simulator"):
        policy.act(42)


def test_checkpoint_roundtrip(policy, tmp_path):
    sim = Simulator(make_instance("maze", num_agents=10, seed=4))
    policy.save(tmp_path / "ckpt")
    loaded = RailgunPolicy.from_pretrained(tmp_path / "ckpt", device="cpu")
    np.testing.assert_array_equal(loaded.logits(sim), policy.logits(sim))
    cfg = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    assert cfg["feature_set"]["name"] == policy.feature_set.name and cfg["model"]["base_channels"] == 8


def _saved_with_config(policy, folder, section: str, key: str, value):
    """``policy`` saved to ``folder`` with ``config.json[section][key]`` changed to ``value``."""
    folder = policy.save(folder)
    cfg = json.loads((folder / "config.json").read_text())
    cfg[section][key] = value
    (folder / "config.json").write_text(json.dumps(cfg))
    return folder


def test_checkpoint_errors(policy, tmp_path):
    with pytest.raises(CheckpointError, match="not a checkpoint folder"):
        RailgunPolicy.from_pretrained(tmp_path / "nothing")
    folder = _saved_with_config(policy, tmp_path / "ckpt", "feature_set", "version", 999)
    with pytest.raises(CheckpointError, match="trained with feature set"):
        RailgunPolicy.from_pretrained(folder)
    folder = policy.save(tmp_path / "ckpt2")
    (folder / "model.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match="corrupt checkpoint weights"):
        RailgunPolicy.from_pretrained(folder)
    folder = _saved_with_config(policy, tmp_path / "ckpt3", "model", "base_channels", 16)
    with pytest.raises(CheckpointError, match="do not match the model config"):
        RailgunPolicy.from_pretrained(folder)
    (folder / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="corrupt checkpoint config"):
        RailgunPolicy.from_pretrained(folder)


@pytest.mark.parametrize("change, problem", [
    ({"model": {"base_channels": 100000}}, "do not match the model config"),  # 360 GB if built before the check
    ({"model": {"base_channels": "8"}}, "base_channels must be an integer"),
    ({"model": {"levels": True}}, "levels must be an integer"),
    ({"model": {"bn_momentum": [0.1]}}, "bn_momentum"),
    ({"model": {"colour": 1}}, "unknown U-Net config keys"),
    ({"feature_set": {"name": "no_such_features"}}, "unknown feature set"),
    ({"feature_set": "railgun_v1"}, "'feature_set' must be an object"),
])
def test_checkpoint_config_is_checked_before_the_model_is_built(policy, tmp_path, change, problem):
    folder = policy.save(tmp_path / "ckpt")
    cfg = json.loads((folder / "config.json").read_text())
    for key, value in change.items():
        cfg[key] = {**cfg[key], **value} if isinstance(value, dict) and key == "model" else value
    (folder / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match=problem):
        RailgunPolicy.from_pretrained(folder, device="cpu")


def test_nan_weights_are_refused_on_load_and_in_play(tmp_path):
    broken = RailgunPolicy.from_preset("tiny", device="cpu", seed=0)
    with torch.no_grad():
        next(broken.model.parameters()).fill_(float("nan"))
    sim = Simulator(make_instance("maze", num_agents=6, seed=1))
    for shield in (False, True):
        with pytest.raises(FloatingPointError, match="non-finite logits"):
            broken.act(sim, shield=shield)
    folder = broken.save(tmp_path / "nan")
    with pytest.raises(CheckpointError, match="NaN or inf"):
        RailgunPolicy.from_pretrained(folder, device="cpu")


def test_unet_config_refuses_more_levels_than_any_map_needs():
    from railgun_policy.unet import MAX_LEVELS, UNetConfig, UNetConfigError

    assert UNetConfig(levels=MAX_LEVELS).multiple == 2 ** (MAX_LEVELS - 1)
    with pytest.raises(UNetConfigError, match="levels must be in"):
        UNetConfig(levels=MAX_LEVELS + 2)  # levels 14 asked for 154 GB in one layer


def test_model_and_feature_set_must_agree():
    from railgun_policy.unet import UNet

    from railgun_policy.features import get_feature_set

    channels = get_feature_set("railgun_v1").num_channels
    for wrong in (3, channels - 1, channels + 1):
        with pytest.raises(CheckpointError, match="input channels"):
            RailgunPolicy(UNet.from_preset("tiny", in_channels=wrong), "railgun_v1")
    paper = get_feature_set("paper").num_channels
    if paper != channels:
        with pytest.raises(CheckpointError, match="input channels"):
            RailgunPolicy(UNet.from_preset("tiny", in_channels=channels), "paper")
    model = UNet.from_preset("tiny", in_channels=channels)
    pol = RailgunPolicy(model, "railgun_v1", "cpu")
    assert pol.model is model and pol.feature_set.name == "railgun_v1"  # a matching model is used as given


def _strict_replay(inst: "Instance", paths: np.ndarray, steps: int) -> dict:
    """Replay ``paths`` (T+1, N, 2) move by move in a strict simulator (it raises on any vertex, swap or
    obstacle conflict and on a move to a non-neighbour) and return its metrics."""
    from railgun_policy.planners import actions_from_moves

    sim = Simulator(inst, collision_system="strict", max_episode_steps=steps)
    for t in range(len(paths) - 1):
        assert not sim.done
        sim.step(actions_from_moves(paths[t], paths[t + 1]))
        np.testing.assert_array_equal(sim.positions, paths[t + 1])
    assert sim.done
    return sim.metrics()


def test_stepwise_policy_in_railgun_solve(policy, tmp_path):
    from railgun_env.baselines import run_episode
    from railgun_policy.evaluation.algorithms import AlgoConfig, episode_seed, load_policy, run_learned
    from railgun_policy.planners import pogema_costs, validate_solution

    folder = policy.save(tmp_path / "ckpt")
    inst = make_instance("random", num_agents=6, seed=5, height=8, width=8, density=0.1, max_episode_steps=24)
    config = AlgoConfig(checkpoint=str(folder), seed=1, precision="fp32")
    for algo in ("railgun-shield", "railgun"):
        found = {}
        (rec,) = run_learned([inst], load_policy(str(folder)), algo, "mapf", config,
                             on_paths=lambda _i, _r, paths: found.update(paths=paths))
        paths = found["paths"]
        assert rec["algorithm"] == algo and paths.shape == (rec["ep_length"] + 1, 6, 2)
        np.testing.assert_array_equal(paths[0], inst.starts)
        replay = _strict_replay(inst, paths, 24)  # the recorded moves are legal and conflict-free
        assert rec["SoC"] == int(pogema_costs(paths, inst.goals).sum()) == replay["SoC"]
        assert (rec["CSR"], rec["makespan"]) == (replay["CSR"], replay["makespan"])
        if algo == "railgun-shield":  # the shield's patience and distance bias walk even untrained agents home
            assert rec["CSR"] == 1.0
            validate_solution(inst, paths)
        # the same episode through run_episode and a stepwise view of the policy
        loaded = RailgunPolicy.from_pretrained(folder)
        shield = ShieldConfig() if algo == "railgun-shield" else None
        again = run_episode(Simulator(inst, max_episode_steps=24), loaded.episode(shield=shield, seed=episode_seed(inst, 1)))
        assert again["SoC"] == rec["SoC"] and again["ep_length"] == rec["ep_length"]


@pytest.mark.parametrize("patience", [1, 2, 4])
def test_patience_moves_a_policy_that_never_moves(patience):
    """Hand-worked: two agents alone in their rows of an open 2x6 map, 5 cells from their goals, under a policy
    that always stays. Without patience nobody moves. With patience p (and no fallback hold) an agent waits p
    steps, then follows its distance order for one move (a new low resets the count), so each cell costs p + 1
    steps: arrival 5 (p + 1)."""
    from railgun_env import Instance, parse_pogema_map

    inst = Instance(parse_pogema_map("......\n......"), [[0, 0], [1, 5]], [[0, 5], [1, 0]])
    pol = always_stay_policy()
    sim = Simulator(inst, collision_system="strict", max_episode_steps=40)
    while not sim.done:
        shield = ShieldConfig(patience=0, team_patience=0, rescue_patience=0)
        sim.step(pol.act(sim, shield=shield, sampling=SamplingConfig("argmax")))
    assert sim.metrics()["CSR"] == 0.0 and (sim.positions == inst.starts).all()
    pol.reset()
    sim = Simulator(inst, collision_system="strict", max_episode_steps=40)
    while not sim.done:
        # (no rescue deadline: this 40-step episode is shorter than its default, 32 steps plus the distance)
        sim.step(pol.act(sim, shield=ShieldConfig(patience=patience, fallback_hold=0, rescue_deadline=0),
                         sampling=SamplingConfig("argmax")))
    m = sim.metrics()
    assert m["CSR"] == 1.0 and m["makespan"] == 5 * (patience + 1) and m["SoC"] == 2 * 5 * (patience + 1)
    with pytest.raises(ValueError, match="patience"):
        pol.act(sim, shield=ShieldConfig(patience=-1))


@pytest.mark.parametrize("patience, hold, arrival",
                         [(1, 2, 8), (2, 3, 9), (2, 5, 7), (2, 16, 7), (4, 2, 17), (2, 1, 15)])
def test_fallback_hold_keeps_distance_order_for_hold_steps(patience, hold, arrival):
    """Hand-worked: the always-stay policy on the open 2x6 map, each agent 5 cells from its goal. With patience p
    and fallback hold k an agent waits p steps, the fallback fires and holds the distance order for k steps
    (k moves: the first at the firing step, the last at the step before the hold ends), then the policy waits
    again: a cycle of p + k steps covers k cells, and the last cycle ends at the goal. Arrival: D + p * ceil(D / k)
    with D = 5 (e.g. p = 2, k = 3: waits at 0-1, moves 2-4, waits 5-6, moves 7-8, at the goal at step 9). A hold of
    1 is no hold: 5 (p + 1)."""
    from railgun_env import Instance, parse_pogema_map

    inst = Instance(parse_pogema_map("......\n......"), [[0, 0], [1, 5]], [[0, 5], [1, 0]])
    pol = always_stay_policy()
    shield = ShieldConfig(patience=patience, fallback_hold=hold, rescue_deadline=0)  # (as above)
    sim = Simulator(inst, collision_system="strict", max_episode_steps=40)
    while not sim.done:
        sim.step(pol.act(sim, shield=shield, sampling=SamplingConfig("argmax")))
    m = sim.metrics()
    assert m["CSR"] == 1.0 and m["makespan"] == arrival and m["SoC"] == 2 * arrival
    with pytest.raises(ValueError, match="fallback_hold"):
        ShieldConfig(fallback_hold=-1)


def test_fallback_hold_outlasts_a_blocked_step():
    """Hand-worked, states given by hand (no clock: one step per call): the always-stay policy, one agent on a
    1x6 row heading right, patience 2, hold 3. It waits twice; at the third call the fallback fires and holds the
    distance order for the third to the fifth call: right at the third, at the fourth (one cell further) and at
    the fifth, although it has not moved since the fourth (held up); at the sixth it is one cell further again (a
    new low) and the hold is over: the policy's stay."""
    from railgun_env import parse_pogema_map

    obstacles = parse_pogema_map("......").obstacles
    goals = np.array([[0, 5]])
    pol = always_stay_policy()
    episode = pol.episode(ShieldConfig(patience=2, fallback_hold=3, rule_switch=0), SamplingConfig("argmax"))
    seen = [int(episode.act((obstacles, np.array([[0, col]]), goals))[0]) for col in (0, 0, 0, 1, 1, 2)]
    assert seen == [0, 0, 4, 4, 4, 0]


@pytest.mark.parametrize("switch_fallback, arrival", [(False, 15), (True, 25)])
def test_switch_fallback_hands_stalled_agents_back_to_the_policy(switch_fallback, arrival):
    """Hand-worked: the always-stay policy on the open 2x6 map, 5 cells to go, patience 2, rule switch 2, no hold.
    Without switch_fallback each cell costs 3 steps (waits at stall 0 and 1, the fallback moves at stall 2):
    arrival 15. With it, stalls 2 and 3 are the rule switch's other period, in which the agent plans with the
    policy's order again (it waits), and the fallback moves it at stall 4: 5 steps a cell, arrival 25."""
    from railgun_env import Instance, parse_pogema_map

    inst = Instance(parse_pogema_map("......\n......"), [[0, 0], [1, 5]], [[0, 5], [1, 0]])
    pol = always_stay_policy()
    shield = ShieldConfig(patience=2, fallback_hold=0, rule_switch=2, switch_fallback=switch_fallback,
                          rescue_deadline=0)  # (as above)
    sim = Simulator(inst, collision_system="strict", max_episode_steps=40)
    while not sim.done:
        sim.step(pol.act(sim, shield=shield, sampling=SamplingConfig("argmax")))
    m = sim.metrics()
    assert m["CSR"] == 1.0 and m["makespan"] == arrival


@pytest.mark.parametrize("hold, arrivals", [(0, 1), (16, 3)])
def test_fallback_hold_ends_at_a_new_goal(hold, arrivals):
    """Hand-worked, lifelong: the always-stay policy on a 1x5 corridor, goals alternating between its ends (4
    cells apart), patience 2. Without a hold each cell costs 3 steps: the first goal is reached at step 12, the
    only one in 18 steps. With hold 16 the agent waits 2 steps, then moves 4 (arrival at step 6); the new goal
    ends the hold, so it waits 2 again: arrivals at 6, 12 and 18. A hold that outlived the goal would give 4."""
    from railgun_env import Instance, parse_pogema_map

    seq = [[0, 4] if j % 2 == 0 else [0, 0] for j in range(8)]
    inst = Instance(parse_pogema_map("....."), [[0, 0]], [[0, 4]], goal_sequences=[seq])
    pol = always_stay_policy()
    shield = ShieldConfig(patience=2, fallback_hold=hold)  # (one-shot rescue settings: off in a lifelong run)
    sim = Simulator(inst, collision_system="strict", on_target="restart", max_episode_steps=18)
    while not sim.done:
        sim.step(pol.act(sim, shield=shield, sampling=SamplingConfig("argmax")))
    assert sim.arrivals == arrivals


@pytest.mark.parametrize("weight, moves", [(0.0, False), (9.0, False), (11.0, True)])
def test_distance_weight_against_a_policy_that_stays(weight, moves):
    """Hand-worked: the always-stay policy's logits favour waiting by 10 over each move (temperature 1), so with argmax the
    distance bias exp(-w * change) makes the lowering move win exactly when w > 10; then both agents walk
    straight to their goals, 5 cells away (makespan 5)."""
    from railgun_env import Instance, parse_pogema_map

    inst = Instance(parse_pogema_map("......\n......"), [[0, 0], [1, 5]], [[0, 5], [1, 0]])
    pol = always_stay_policy()
    sim = Simulator(inst, collision_system="strict", max_episode_steps=20)
    while not sim.done:
        shield = ShieldConfig(patience=0, distance_weight=weight, swap_pause=0, team_patience=0, rescue_patience=0)
        sim.step(pol.act(sim, shield=shield, sampling=SamplingConfig("argmax", temperature=1.0)))
    m = sim.metrics()
    if moves:
        assert m["CSR"] == 1.0 and m["makespan"] == 5 and m["SoC"] == 10
    else:
        assert m["CSR"] == 0.0 and (sim.positions == inst.starts).all()


def test_swap_pause_marks_agents_going_back_and_forth():
    """An agent whose last four cells were A, B, A, B off its goal loses the swap rule for the next
    ``swap_pause`` steps; agents that wait, walk on, or go back and forth onto their goal keep it."""
    pol = always_stay_policy()
    from railgun_env import Instance, parse_pogema_map

    inst = Instance(parse_pogema_map("......\n......\n......\n......"), [[0, 0], [1, 0], [2, 0], [3, 0]],
                    [[0, 5], [1, 5], [2, 1], [3, 5]])
    pol.act(Simulator(inst), shield=True)  # starts the episode state
    episode = pol.current_episode
    goals = inst.goals
    # agent 0: A B A B; agent 1 waits; agent 2: A B A B with B its goal; agent 3 walks on
    cells = [[[0, 0], [1, 0], [2, 0], [3, 0]], [[0, 1], [1, 0], [2, 1], [3, 1]],
             [[0, 0], [1, 0], [2, 0], [3, 2]], [[0, 1], [1, 0], [2, 1], [3, 3]]]
    allowed = [episode._swap_allowed(t, np.array(c), goals, pause=2) for t, c in enumerate(cells, start=1)]
    assert allowed[2].all() and allowed[3].tolist() == [False, True, True, True]
    assert episode._swap_allowed(5, np.array(cells[3]), goals, pause=2).tolist() == [False, True, True, True]
    assert episode._swap_allowed(6, np.array(cells[3]), goals, pause=2)[0]  # t 4 + pause 2: allowed again


def test_act_defaults_shielded_and_unshielded():
    from dataclasses import asdict

    # the shield's defaults (chosen on the dev sets) and its sampling
    pol = RailgunPolicy.from_preset("tiny", device="cpu", seed=0)
    shielded = pol.episode(shield=True)
    assert asdict(shielded.shield) == {"patience": 2, "fallback_hold": 16, "distance_weight": 8.0, "swap": True,
                                       "swap_pause": 2, "step_aside": True, "rule_switch": 16, "switch_fallback": True,
                                       "push_cost": 0.5, "push_radius": 16, "team_patience": 16,
                                       "rescue_patience": 16, "rescue_deadline": 32, "rescue_fit": True,
                                       "rescue_nodes": 20000, "rescue_refine_turns": 4, "rescue_max_agents": 1024}
    # distance weight, push prices, team handoff, rescue plans and their deadline are resolved per kind of run: 8,
    # 0.5, 16, 16 and 32 in one-shot MAPF, 2 and off in lifelong runs (the shield as before them); given ones stay
    fields = lambda c: (c.distance_weight, c.push_cost, c.team_patience, c.rescue_patience, c.rescue_deadline)  # noqa: E731
    assert fields(ShieldConfig()) == (None, None, None, None, None)
    assert fields(ShieldConfig().resolved(lifelong=True)) == (2.0, 0.0, 0, 0, 0)
    given = ShieldConfig(distance_weight=3.0, push_cost=1.0, team_patience=5, rescue_patience=7, rescue_deadline=9)
    assert fields(given.resolved(lifelong=True)) == (3.0, 1.0, 5, 7, 9)
    assert asdict(shielded.sampling) == {"action_mode": "sample", "temperature": 0.3}
    # the paper's unshielded sampling, none of the shield's additions
    unshielded = pol.episode(shield=None)
    assert unshielded.shield is None and asdict(unshielded.sampling) == {"action_mode": "sample", "temperature": 1.0}
    assert asdict(ShieldConfig(patience=0, swap_pause=1, step_aside=False)) == {
        "patience": 0, "fallback_hold": 16, "distance_weight": None, "swap": True, "swap_pause": 1, "step_aside": False,
        "rule_switch": 16, "switch_fallback": True, "push_cost": None, "push_radius": 16, "team_patience": None,
        "rescue_patience": None, "rescue_deadline": None, "rescue_fit": True, "rescue_nodes": 20000,
        "rescue_refine_turns": 4, "rescue_max_agents": 1024}
    assert asdict(pol.episode(shield=True, sampling=SamplingConfig("argmax", 0.5)).sampling) == {
        "action_mode": "argmax", "temperature": 0.5}
    for cls, bad in ((SamplingConfig, {"action_mode": "greedy"}), (SamplingConfig, {"temperature": 0.0}),
                     (ShieldConfig, {"patience": -2}), (ShieldConfig, {"distance_weight": -1.0}),
                     (ShieldConfig, {"swap_pause": -1}), (ShieldConfig, {"rule_switch": -1})):
        with pytest.raises(SettingsError, match=next(iter(bad))):
            cls(**bad)


def test_shield_priorities_reset_when_a_lifelong_goal_is_reached():
    """In lifelong MAPF a reached goal is replaced at once, so an agent is never seen standing on it; the
    shield must still restart that agent's PIBT priority (as PIBT does): the integer part counts the steps since
    the agent was last handed a goal."""
    inst = make_instance("random", num_agents=6, seed=4, height=8, width=8, density=0.0, goal_sequence_length=50)
    sim = Simulator(inst, on_target="restart", max_episode_steps=30)
    pol = RailgunPolicy.from_preset("tiny", device="cpu", seed=0)
    since = np.zeros(inst.num_agents, dtype=np.int64)
    actions = pol.act(sim, shield=ShieldConfig(patience=1))
    changes = 0
    while not sim.done:
        before = sim.goals.copy()
        sim.step(actions)
        if sim.done:
            break
        changed = (sim.goals != before).any(axis=1)
        changes += int(changed.sum())
        since = np.where(changed, 0, since + 1)
        actions = pol.act(sim, shield=ShieldConfig(patience=1))
        np.testing.assert_array_equal(np.floor(pol.current_episode.priorities).astype(np.int64), since)
    assert changes > 0  # the patience fallback walks agents to their goals: some goals were reached


def test_symmetry_ensemble_is_equivariant():
    """The 8-symmetry ensemble of any network commutes with the symmetries: the ensemble logits of a rotated
    or reflected state are the rotated / reflected ensemble logits (a single network's are not)."""
    from railgun_policy.features import transform_grid, transform_logits, transform_positions

    rng = np.random.default_rng(3)
    h, w = 9, 13  # not square: odd rotations change the padded size
    obs = rng.random((h, w)) < 0.2
    free = np.argwhere(~obs)
    pick = rng.choice(len(free), size=12, replace=False)
    pos, goals = free[pick[:6]], free[pick[6:]]
    base = RailgunPolicy.from_preset("tiny", device="cpu", seed=0)
    ens = RailgunPolicy(base.model, base.feature_set.name, "cpu", symmetries=8)
    lg = ens.logits((obs, pos, goals))
    np.testing.assert_allclose(np.log(np.exp(lg).sum(axis=0)), 0.0, atol=1e-5)  # log-probabilities
    single_err = 0.0
    for sym in range(1, 8):
        state = (transform_grid(obs, sym).copy(), transform_positions(pos, h, w, sym), transform_positions(goals, h, w, sym))
        np.testing.assert_allclose(ens.logits(state), transform_logits(lg, sym), atol=1e-4)
        one = base.logits(state)
        one = one - np.log(np.exp(one).sum(axis=0))
        single_err = max(single_err, float(np.abs(one - transform_logits(lg, sym)).max()))
    assert single_err > 1e-3
    with pytest.raises(ValueError, match="symmetries"):
        RailgunPolicy(base.model, base.feature_set.name, "cpu", symmetries=3)


def test_step_aside_lets_an_agent_pass_one_that_stands_on_its_goal():
    """Hand-worked on an open 2x8 map: agent 0 walks from (0,0) to (0,6) (the distance bias, w = 20, outweighs the
    policy's stay logit); agent 1 stands on its goal (0,2) and, once it has to move, prefers right over left and
    down (logits stay 10, right 2, left 1). Stepping aside: pushed at step 2, agent 1 goes down to (1,2) (right
    is on agent 0's way, left is agent 0's cell), comes back at step 3, and agent 0 arrives at step 6: makespan 6,
    SoC 6 + 3. Without it agent 1 is pushed right in front of agent 0 and they push each other back and forth (the
    team handoff, which would end that, is off here)."""
    from railgun_env import Instance, parse_pogema_map

    inst = Instance(parse_pogema_map("........\n........"), [[0, 0], [0, 2]], [[0, 6], [0, 2]])
    pol = RailgunPolicy.from_preset("tiny", device="cpu", seed=0)
    with torch.no_grad():
        pol.model.head.weight.zero_()
        pol.model.head.bias.copy_(torch.tensor([10.0, 0.0, 0.0, 1.0, 2.0]))
    results = {}
    for aside in (True, False):
        pol.reset()
        sim = Simulator(inst, collision_system="strict", max_episode_steps=40)
        trace = []
        while not sim.done:
            shield = ShieldConfig(patience=0, distance_weight=20.0, step_aside=aside, team_patience=0,
                                  rescue_patience=0)
            sim.step(pol.act(sim, shield=shield, sampling=SamplingConfig("argmax", temperature=1.0)))
            trace.append(sim.positions[1].tolist())
        results[aside] = (sim.metrics(), trace)
    m, trace = results[True]
    assert m["CSR"] == 1.0 and m["makespan"] == 6 and m["SoC"] == 9
    assert trace[:3] == [[0, 2], [1, 2], [0, 2]]
    m, trace = results[False]
    assert m["CSR"] == 0.0 and trace[1] == [0, 3]


def test_stepwise_checks_its_settings_up_front():
    pol = RailgunPolicy.from_preset("tiny", device="cpu", seed=0)
    with pytest.raises(ValueError, match="distance_weight"):
        pol.episode(shield=ShieldConfig(distance_weight=-1.0))
    with pytest.raises(TypeError, match="aside"):
        pol.episode(shield=ShieldConfig(aside=True))
    view = pol.episode(shield=ShieldConfig(step_aside=False, swap=False), seed=3)
    assert (view.shield.step_aside, view.shield.swap, view.seed) == (False, False, 3)


SHIELD_SETTINGS = [
    (ShieldConfig(), SamplingConfig()),  # the defaults
    (ShieldConfig(patience=0, distance_weight=0.0, swap=False, swap_pause=0, step_aside=False),
     SamplingConfig(action_mode="argmax", temperature=0.5)),
    (ShieldConfig(patience=3, distance_weight=4.0, swap=True, swap_pause=3, step_aside=True),
     SamplingConfig(action_mode="sample", temperature=2.0)),
]


@pytest.mark.parametrize("on_target", ["nothing", "restart", "finish"])
@pytest.mark.parametrize("settings", SHIELD_SETTINGS, ids=["defaults", "plain", "all-on"])
def test_shield_is_collision_free_in_every_mode_and_setting(policy, on_target, settings):
    """Strict simulator (it raises ConflictError on any vertex, swap or obstacle conflict) on a crowded map, in
    MAPF, lifelong and finish (agents leave on arrival) episodes, with non-default shield settings."""
    inst = make_instance("random", num_agents=40, seed=6, height=12, width=12, density=0.2,
                         goal_sequence_length=40 if on_target == "restart" else None)
    sim = Simulator(inst, collision_system="strict", on_target=on_target, max_episode_steps=30)
    policy.reset(seed=2)
    moves = 0
    while not sim.done:
        before = sim.positions.copy()
        sim.step(policy.act(sim, shield=settings[0], sampling=settings[1]))
        moves += int((sim.positions != before).any(axis=1).sum())
    assert moves >= 40  # the agents do move: the conflicts were possible


def test_shipped_policy_in_lifelong_mode():
    """The shipped weights in a lifelong episode: every goal reached is replaced (counted here from positions
    and goals, not from the simulator's counter), the shield keeps the strict simulator conflict-free, the policy
    reads the new goals (its logits are the U-Net's on features of the current goals, built apart), and it keeps
    reaching goals at a rate comparable to PIBT's on the same episode."""
    from railgun_policy.planners import PIBTPolicy

    inst = make_instance("random", num_agents=16, seed=3, height=16, width=16, density=0.2, goal_sequence_length=64)
    pol = RailgunPolicy.from_pretrained(device="cpu")
    pol.reset(seed=0)
    sim = Simulator(inst, collision_system="strict", on_target="restart", max_episode_steps=48)
    reached, checked = 0, 0
    while not sim.done:
        goals = sim.goals.copy()
        sim.step(pol.act(sim))
        changed = (sim.goals != goals).any(axis=1)
        assert ((sim.positions == goals).all(axis=1) == changed).all()  # a goal changes exactly when it is reached
        reached += int(changed.sum())
        if changed.any() and checked < 3 and not sim.done:
            obs = inst.grid.obstacles
            x = build_features(obs, sim.positions, sim.goals, distance_fields(obs, sim.goals))
            with torch.no_grad():
                expected = pol.model.eval()(torch.from_numpy(x)[None])[0].numpy()
            np.testing.assert_allclose(pol.logits(sim), expected, rtol=1e-4, atol=1e-4)
            checked += 1
    assert sim.arrivals == reached and checked == 3
    pibt = Simulator(inst, collision_system="strict", on_target="restart", max_episode_steps=48)
    baseline = PIBTPolicy(seed=0)
    baseline.reset()
    while not pibt.done:
        pibt.step(baseline.act(pibt))
    assert reached >= 0.5 * pibt.arrivals > 0


def test_auto_precision_is_bf16_only_where_the_cpu_computes_it_natively():
    """On Linux the CPU's flags (/proc/cpuinfo) say whether bf16 is native (AVX-512 BF16 or AMX tiles); "auto"
    follows them, explicit precisions pass through, other names are refused."""
    from pathlib import Path

    from railgun_policy.policy import native_bf16, resolve_precision

    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        flags = set(cpuinfo.read_text().split())
        assert native_bf16("cpu") == bool({"avx512_bf16", "amx_tile"} & flags)
    assert resolve_precision("auto", "cpu") == ("bf16" if native_bf16("cpu") else "fp32")
    assert (resolve_precision("bf16", "cpu"), resolve_precision("fp32", "cpu")) == ("bf16", "fp32")
    with pytest.raises(ValueError, match="precision"):
        resolve_precision("fp8")
    assert RailgunPolicy.from_pretrained(precision="auto", device="cpu").precision == resolve_precision("auto", "cpu")
