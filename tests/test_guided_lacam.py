"""LaCAM guided by a preference source (``railgun-lacam``): the first solution equals the shielded rollout under the
same preferences, a misleading guide in a dead-end corridor is recovered from by the search, completeness
(proven unsolvable instances, the brute-force optimum), determinism, and bad guides rejected."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from railgun_env import Instance, Simulator, make_instance, parse_pogema_map
from railgun_env.distance import distance_field
from railgun_policy.guide import PolicyGuide, railgun_lacam
from railgun_policy.planners import pibt_step, validate_solution
from railgun_policy.planners.guide import Guide, GuideError
from railgun_policy.planners.lacam import LaCAM, crowded
from railgun_policy.planners.pibt import distance_preferences_kernel, neighbor_table
from railgun_policy.policy import RailgunPolicy
from railgun_policy.settings import SamplingConfig, ShieldConfig

from test_lacam import brute_force_sum_of_loss, tiny_instances


@pytest.fixture(scope="module")
def shipped() -> RailgunPolicy:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one U-Net pass per search node: small passes, where threads only add waiting
    yield RailgunPolicy.from_pretrained(None, device="cpu")
    torch.set_num_threads(threads)


class DecoyGuide:
    """A guide that sends every agent towards a decoy cell instead of its goal (distance preferences to the
    decoys, ties by action index): a guide whose first choice is wrong on purpose."""

    def __init__(self, instance: Instance, decoys) -> None:
        obs = instance.grid.obstacles
        self.nbr = neighbor_table(obs)
        self.dist = np.stack([distance_field(obs, tuple(d)).ravel() for d in decoys]).astype(np.int32)
        self.calls = 0

    def preferences(self, configs: np.ndarray) -> np.ndarray:
        self.calls += len(configs)
        out = np.empty((len(configs), self.dist.shape[0], 5), dtype=np.int64)
        agents = np.arange(self.dist.shape[0])
        for b, cells in enumerate(np.asarray(configs, dtype=np.int32)):
            moves = self.nbr[cells]  # (N, 5) cell after each action, -1 where blocked
            costs = np.where(moves >= 0, self.dist[agents[:, None], np.maximum(moves, 0)], 0)
            distance_preferences_kernel(cells, self.nbr, costs, np.zeros((len(cells), 5)), out[b])
        return out


# ----------------------------------------------------------------------------------------- the shielded rollout


GUIDE = {"temperature": 1.0, "distance_weight": 2.0}


def argmax_shield_rollout(policy: RailgunPolicy, inst: Instance, seed: int, aside: bool) -> np.ndarray | None:
    """The shielded rollout whose preferences a `PolicyGuide` gives: argmax orders, no patience, no swap pause,
    no push prices, no team handoff, no rescue plans. Returns its positions ``(T+1, N, 2)`` when it reaches all
    goals, else None."""
    sim = Simulator(inst, collision_system="strict", on_target="nothing", max_episode_steps=inst.max_episode_steps)
    episode = policy.episode(shield=ShieldConfig(patience=0, swap_pause=0, step_aside=aside, swap=True,
                                                 distance_weight=GUIDE["distance_weight"], push_cost=0.0,
                                                 team_patience=0, rescue_patience=0),
                             sampling=SamplingConfig("argmax", GUIDE["temperature"]), seed=seed)
    traj = [sim.positions]
    while not sim.done:
        sim.step(episode.act(sim))
        traj.append(sim.positions)
    return np.stack(traj) if sim.metrics()["CSR"] == 1.0 else None


@pytest.mark.parametrize("aside", [False, True])
def test_first_solution_equals_the_shielded_rollout(shipped, aside):
    # LaCAM expands the configurations along its first-choice successors depth-first; when the shielded rollout
    # never revisits a configuration, that is exactly the rollout: same priorities (same seed, same formula),
    # same preferences (the guide is the shield's argmax order), same PIBT (swap rule, step-aside as given).
    checked = 0
    for seed in range(8):
        inst = make_instance("random", height=12, width=12, num_agents=10, density=0.1, seed=seed, max_episode_steps=128)
        rollout = argmax_shield_rollout(shipped, inst, seed, aside)
        if rollout is None:
            continue
        configs = {p.tobytes() for p in rollout}
        if len(configs) != len(rollout):  # the rollout revisits a configuration: LaCAM would branch there
            continue
        sol = LaCAM(anytime=False, aside=aside).plan(inst, time_limit=60.0, seed=seed,
                                                     guide=PolicyGuide(shipped, inst, **GUIDE))
        assert sol.solved
        validate_solution(inst, sol.paths)
        assert np.array_equal(sol.paths, rollout), f"seed {seed}: the first solution leaves the rollout"
        assert sol.info["guide_calls"] == len(rollout) - 1  # one U-Net pass per expanded configuration
        checked += 1
        if checked == 2:
            break
    assert checked == 2, "too few rollouts reached all goals without revisiting a configuration"


# ----------------------------------------------------------------------------------------- a misleading guide


def test_dead_end_corridor_search_recovers_from_a_misleading_guide():
    # a corridor with a dead-end bay; the two agents must pass each other, and the guide pulls both into the bay
    grid = parse_pogema_map(".......\n###.###\n###.###")
    inst = Instance(grid, [[0, 0], [0, 6]], [[0, 6], [0, 0]], max_episode_steps=64)
    guide = DecoyGuide(inst, [(2, 3), (2, 3)])
    # the guide's own rollout (PIBT with its preferences) never reaches the goals
    pos = inst.starts.copy()
    for _ in range(40):
        cells = (pos[:, 0] * 7 + pos[:, 1]).astype(np.int32)
        pos, _ = pibt_step(grid.obstacles, pos, guide.preferences(cells[None])[0], np.array([1.0, 0.5]))
    assert not (pos == inst.goals).all()
    guide = DecoyGuide(inst, [(2, 3), (2, 3)])
    sol = LaCAM(anytime=False).plan(inst, time_limit=60.0, seed=0, node_limit=5000, guide=guide)
    assert sol.solved
    validate_solution(inst, sol.paths)
    assert sol.info["guide_calls"] == guide.calls  # one query per expanded configuration, nothing asked twice
    # the anytime search with the same guide ends with the proven optimum
    best = LaCAM(lns=False).plan(inst, time_limit=60.0, seed=0, node_limit=20000, guide=DecoyGuide(inst, [(2, 3)] * 2))
    assert best.optimal and best.sum_of_loss == brute_force_sum_of_loss(grid, inst.starts, inst.goals)


# ----------------------------------------------------------------------------------------- completeness


@pytest.mark.parametrize("k", [2, 3, 5])
def test_swap_in_corridor_is_proven_unsolvable_with_the_policy_guide(shipped, k):
    grid = parse_pogema_map("." * k)
    inst = Instance(grid, [[0, 0], [0, k - 1]], [[0, k - 1], [0, 0]])
    sol = LaCAM().plan(inst, time_limit=60.0, seed=0, guide=PolicyGuide(shipped, inst))
    assert sol.status == "no_solution" and sol.paths is None


@pytest.mark.parametrize("inst", tiny_instances(4, seed=0)[:4], ids=lambda i: f"{i.num_agents}ag")
def test_guided_lacam_star_reaches_brute_force_optimum(shipped, inst):
    opt = brute_force_sum_of_loss(inst.grid, inst.starts, inst.goals)
    sol = LaCAM(lns=False).plan(inst, time_limit=120.0, seed=1, node_limit=100000, guide=PolicyGuide(shipped, inst))
    if opt is None:
        assert sol.status == "no_solution"
        return
    validate_solution(inst, sol.paths)
    assert sol.optimal and sol.sum_of_loss == opt


# ----------------------------------------------------------------------------------------- determinism, settings


def test_guided_search_is_deterministic_under_a_node_budget(shipped):
    inst = make_instance("maze", height=16, width=16, num_agents=16, seed=3, max_episode_steps=256)
    runs = [railgun_lacam(shipped, inst, time_limit=120.0, seed=5, node_limit=150, refine_turns=2, slice_iterations=8,
                          slice_rounds=8, guide_share=None) for _ in range(2)]
    assert runs[0].algo == "railgun-lacam"
    assert runs[0].status == runs[1].status
    if runs[0].solved:
        validate_solution(inst, runs[0].paths)
        assert np.array_equal(runs[0].paths, runs[1].paths)
        assert runs[0].first_soc >= runs[0].soc and runs[0].time_to_first_solution <= runs[0].runtime
    assert runs[0].nodes == runs[1].nodes and runs[0].info["guide_calls"] == runs[1].info["guide_calls"]


def test_fallbacks_skip_the_guide():
    inst = make_instance("random", height=16, width=16, num_agents=40, density=0.2, seed=2, max_episode_steps=128)
    goals_as_decoys = [tuple(g) for g in inst.goals]
    # guide_refine=False: no guide call after the first solution
    guide = DecoyGuide(inst, goals_as_decoys)
    sol = LaCAM(guide_refine=False, lns=False, refine_turns=3).plan(inst, time_limit=60.0, seed=0, guide=guide)
    assert sol.solved and sol.info["guide_calls"] == sol.info["first_solution_guide"]["guide_calls"] == guide.calls
    assert sol.info["fallback_nodes"] > 0
    # a radius larger than the map: every configuration is crowded, so every expanded node asks the guide
    sol = LaCAM(anytime=False, guide_radius=64).plan(inst, time_limit=60.0, seed=0, guide=DecoyGuide(inst, goals_as_decoys))
    assert sol.info["fallback_nodes"] == 0 and sol.info["guide_calls"] > 0


def test_crowded_matches_pairwise_distances():
    rng = np.random.default_rng(0)
    for _ in range(200):
        h, w, n, r = int(rng.integers(2, 9)), int(rng.integers(2, 9)), int(rng.integers(1, 6)), int(rng.integers(1, 4))
        cells = rng.choice(h * w, size=min(n, h * w), replace=False).astype(np.int32)
        rc = np.stack([cells // w, cells % w], axis=1)
        d = np.abs(rc[:, None] - rc[None]).sum(axis=2) + np.eye(len(cells), dtype=int) * 999
        assert crowded(cells, w, h, r) == bool((d <= r).any())


class BadGuide:
    def __init__(self, prefs):
        self.prefs = prefs

    def preferences(self, configs):
        return self.prefs


def test_bad_guides_are_rejected():
    inst = Instance(parse_pogema_map("...\n..."), [[0, 0], [1, 2]], [[1, 2], [0, 0]])
    with pytest.raises(GuideError, match="shape"):
        LaCAM().plan(inst, guide=BadGuide(np.zeros((1, 3, 5), dtype=np.int64)))
    with pytest.raises(GuideError, match="permutation"):
        LaCAM().plan(inst, guide=BadGuide(np.zeros((1, 2, 5), dtype=np.int64)))
    with pytest.raises(TypeError, match="preferences"):
        LaCAM().plan(inst, guide=object())
    assert isinstance(DecoyGuide(inst, [(0, 0), (0, 1)]), Guide)


def test_a_guide_with_no_time_share_is_plain_lacam():
    inst = make_instance("random", height=16, width=16, num_agents=30, density=0.2, seed=4, max_episode_steps=128)
    guide = DecoyGuide(inst, [(0, 0)] * inst.num_agents)
    capped = LaCAM(anytime=False, guide_share=0.0).plan(inst, time_limit=60.0, seed=3, guide=guide)
    plain = LaCAM(anytime=False).plan(inst, time_limit=60.0, seed=3)
    assert guide.calls == 0 and capped.info["fallback_nodes"] > 0
    assert plain.solved and np.array_equal(capped.paths, plain.paths)
    with pytest.raises(ValueError, match="guide_share"):
        LaCAM(guide_share=1.5)


def test_policy_guide_batches_give_the_orders_of_single_configurations(shipped):
    inst = make_instance("random", height=12, width=12, num_agents=10, density=0.1, seed=1, max_episode_steps=64)
    rng = np.random.default_rng(0)
    free = np.flatnonzero(~inst.grid.obstacles.ravel())
    configs = np.stack([rng.choice(free, inst.num_agents, replace=False) for _ in range(3)])
    guide = PolicyGuide(shipped, inst, batch_size=2)  # two passes: a batch of 2, then 1
    batched = guide.preferences(configs)
    single = np.concatenate([guide.preferences(c[None]) for c in configs])
    assert np.array_equal(batched, single)
    with pytest.raises(ValueError, match="configs"):
        guide.preferences(configs[:, :3])
