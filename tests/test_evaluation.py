"""Evaluation: suites run end to end under POGEMA's rules, resumable results, POGEMA's six scores against
hand-computed values, published peers, reports."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from railgun_env import iter_pogema_instances
from railgun_policy.policy import resolve_precision
from railgun_policy.evaluation import report, results, runner, suite as suites
from railgun_policy.evaluation.algorithms import (
    AlgoConfig,
    AlgorithmError,
    check_algorithms,
    load_policy,
    run_learned,
)
from railgun_policy.evaluation.published import (
    PublishedFormatError,
    find_published_root,
    join,
    load_published,
    read_published_file,
)
from railgun_policy.evaluation.scores import compute_scores
from railgun_policy.policy import RailgunPolicy
from railgun_policy.settings import SamplingConfig, SettingsError, ShieldConfig



# Maps: in "ring" the agents' rows never cross (shortest paths 3 each, optimal SoC 6, makespan 3);
# "corner": one agent 5 steps from its goal; "line": a 1x4 corridor for lifelong runs.
MAPS = {
    "ring": ["....", ".##.", "...."],
    "corner": ["....", ".#..", "...."],
    "line": ["...."],
    "box": [".....", ".#.#.", ".....", ".#.#.", "....."],
}


# LaCAM*'s search space of these tiny instances is exhausted within milliseconds, which ends the search: its
# results do not depend on the time limit, set far above that only as a guard (numba may compile first).
LACAM_GUARD = 60.0


def _write_suite(root: Path) -> Path:
    (root / "mapf").mkdir(parents=True)
    (root / "lmapf").mkdir()
    (root / "maps.json").write_text(json.dumps(MAPS))
    mapf = [
        {"set": "01-random", "map_name": "ring", "num_agents": 2, "seed": 0, "max_episode_steps": 16,
         "starts": [[0, 0], [2, 3]], "goals": [[0, 3], [2, 0]]},
        {"set": "01-random", "map_name": "corner", "num_agents": 1, "seed": 1, "max_episode_steps": 16,
         "starts": [[0, 0]], "goals": [[2, 3]]},
    ]
    (root / "mapf" / "01-random.jsonl").write_text("".join(json.dumps(r) + "\n" for r in mapf))
    path = [{"set": "06-pathfinding", "map_name": "corner", "num_agents": 1, "seed": 0, "max_episode_steps": 32,
             "starts": [[2, 0]], "goals": [[0, 3]]}]
    (root / "mapf" / "06-pathfinding.jsonl").write_text("".join(json.dumps(r) + "\n" for r in path))
    # one agent shuttling between two neighbouring cells: a goal is reached at every step (throughput 1)
    seq = [[0, 1] if k % 2 == 0 else [0, 0] for k in range(32)]
    lmapf = [{"set": "01-random", "map_name": "line", "num_agents": 1, "seed": 0, "max_episode_steps": 8,
              "starts": [[0, 0]], "goals": [[0, 1]], "goal_sequences": [seq]},
             {"set": "01-random", "map_name": "box", "num_agents": 2, "seed": 3, "max_episode_steps": 8,
              "starts": [[0, 0], [4, 4]], "goals": [[0, 4], [4, 0]],
              "goal_sequences": [[[0, 4], [0, 0]] * 8, [[4, 0], [4, 4]] * 8]}]
    with gzip.open(root / "lmapf" / "01-random.jsonl.gz", "wt") as f:
        f.write("".join(json.dumps(r) + "\n" for r in lmapf))
    return root


@pytest.fixture(scope="module")
def suite(tmp_path_factory) -> Path:
    return _write_suite(tmp_path_factory.mktemp("suite"))


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> str:
    folder = tmp_path_factory.mktemp("ckpt") / "tiny"
    RailgunPolicy.from_preset("tiny", seed=0, device="cpu").save(folder)
    return str(folder)


def _by(recs, algo, map_name):
    [r] = [r for r in recs if r["algorithm"] == algo and r["map_name"] == map_name]
    return r


# ------------------------------------------------------------------------------------------ suites and runs


def test_discover_suite_layouts(suite):
    mapf = suites.discover_suite([suite], "mapf")
    assert [(f.set_name, f.rules) for f in mapf] == [("01-random", "mapf"), ("06-pathfinding", "mapf")]
    lmapf = suites.discover_suite([suite], "lmapf")
    # the pathfinding set has no lifelong file: it joins the lifelong comparison under MAPF rules
    assert [(f.set_name, f.rules) for f in lmapf] == [("01-random", "lmapf"), ("06-pathfinding", "mapf")]
    assert [f.set_name for f in suites.discover_suite([suite / "mapf" / "01-random.jsonl"], "mapf")] == ["01-random"]
    with pytest.raises(suites.SuiteError, match="lifelong"):
        suites.discover_suite([suite / "lmapf" / "01-random.jsonl.gz"], "mapf")
    with pytest.raises(suites.SuiteError, match="not found"):
        suites.discover_suite([suite / "nope"], "mapf")
    with pytest.raises(AlgorithmError, match="unknown algorithm"):
        check_algorithms(["pibt", "cbs"])
    with pytest.raises(AlgorithmError, match="checkpoint"):
        load_policy(str(suite / "no-such-checkpoint"))


def test_mapf_suite_end_to_end(suite, checkpoint, tmp_path):
    algos = ["pibt", "pibt-aside", "greedy", "lacam", "railgun-shield", "railgun"]
    info = runner.evaluate([suite], algos, "mapf", tmp_path, AlgoConfig(checkpoint=checkpoint, lacam_time=LACAM_GUARD),
                           progress=False)
    recs = results.read_results(tmp_path / results.RESULTS_FILE)
    assert info["written"] == len(recs) == 3 * len(algos)
    for r in recs:
        for k in ("map_name", "num_agents", "seed", "CSR", "ISR", "SoC", "makespan", "ep_length", "runtime",
                  "a_collisions", "o_collisions", "algorithm", "set", "mode"):
            assert k in r, k
        assert r["mode"] == "mapf" and r["ep_length"] <= r["max_episode_steps"]
        if r["algorithm"].startswith("railgun"):
            shielded = r["algorithm"] == "railgun-shield"
            sampling = SamplingConfig().resolved(shielded)
            act = ShieldConfig().resolved() if shielded else ShieldConfig(patience=0, distance_weight=0.0, swap_pause=0,
                                                                           step_aside=False)
            assert (r["action_mode"], r["temperature"], r["precision"]) == (sampling.action_mode, sampling.temperature,
                                                                        resolve_precision("auto"))
            assert r.get("patience", 0) == act.patience and r.get("swap_pause", 0) == act.swap_pause
            assert r.get("distance_weight", 0.0) == act.distance_weight
            assert r.get("step_aside", False) == act.step_aside
    # hand-worked optima: ring 3 + 3 steps; corner and pathfinding: 5 steps for the single agent
    for algo in ("pibt", "pibt-aside", "lacam", "greedy"):
        ring = _by(recs, algo, "ring")
        assert (ring["CSR"], ring["SoC"], ring["makespan"], ring["ep_length"]) == (1.0, 6, 3, 3)
        corner = [r for r in recs if r["algorithm"] == algo and r["map_name"] == "corner"]
        assert sorted((r["set"], r["SoC"], r["makespan"]) for r in corner) == [("01-random", 5, 5), ("06-pathfinding", 5, 5)]
    # the shield makes the learned policy collision-free whatever its weights
    for r in recs:
        if r["algorithm"] in ("railgun-shield", "pibt", "pibt-aside", "lacam"):
            assert r["a_collisions"] == 0 and r["o_collisions"] == 0
    # an untrained policy does not finish: the episode runs to the limit and agents off goal cost T each
    for r in recs:
        if r["CSR"] == 0.0:
            assert r["ep_length"] == r["max_episode_steps"] == r["makespan"]


def test_railgun_lacam_in_eval(suite, checkpoint, tmp_path):
    info = runner.evaluate([suite], ["railgun-lacam"], "mapf", tmp_path,
                           AlgoConfig(checkpoint=checkpoint, lacam_time=LACAM_GUARD), progress=False)
    recs = runner.read_results(tmp_path / runner.RESULTS_FILE)
    assert info["written"] == len(recs) == 3
    for r in recs:  # whatever the (untrained) guide says, the search solves these and replays collision-free
        assert r["algorithm"] == "railgun-lacam" and r["CSR"] == 1.0 and r["a_collisions"] == 0
        assert r["lacam_time"] == LACAM_GUARD and r["checkpoint"] == str(Path(checkpoint).resolve())
        assert r["first_soc"] >= r["SoC"] and r["guide_calls"] >= 1 and r["time_to_first_solution"] <= r["runtime"]
    # hand-worked optima (LaCAM* exhausts these tiny search spaces within the limit)
    assert (_by(recs, "railgun-lacam", "ring")["SoC"], _by(recs, "railgun-lacam", "ring")["makespan"]) == (6, 3)
    info = runner.evaluate([suite], ["railgun-lacam"], "lmapf", tmp_path / "l", AlgoConfig(checkpoint=checkpoint),
                           progress=False)
    assert any("railgun-lacam" in n and "not applicable" in n for n in info["notes"])


def test_lmapf_suite_rules_and_lacam_skipped(suite, checkpoint, tmp_path):
    runner.evaluate([suite], ["pibt"], "mapf", tmp_path, progress=False)
    info = runner.evaluate([suite], ["pibt", "greedy", "lacam", "railgun-shield"], "lmapf", tmp_path,
                           AlgoConfig(checkpoint=checkpoint), progress=False)
    assert any("lacam" in n and "not applicable" in n for n in info["notes"])
    recs = [r for r in results.read_results(tmp_path / results.RESULTS_FILE) if r["mode"] == "lmapf"]
    assert not [r for r in recs if r["algorithm"] == "lacam"]
    line = [r for r in recs if r["map_name"] == "line"]
    assert len(line) == 3 and all(r["steps"] == 8 and "CSR" not in r for r in line)
    for algo in ("pibt", "greedy"):  # a goal at every step for 8 steps
        assert _by(line, algo, "line")["avg_throughput"] == 1.0
    # box: each agent shuttles along an edge of length 4: goals reached after steps 4 and 8 -> 4 goals / 8 steps
    assert _by(recs, "pibt", "box")["avg_throughput"] == 0.5
    # pathfinding under MAPF rules; pibt's run is the mapf-mode episode taken over, greedy ran it
    pf = [r for r in recs if r["set"] == "06-pathfinding"]
    assert {r["algorithm"] for r in pf} == {"pibt", "greedy", "railgun-shield"}
    assert _by(pf, "pibt", "corner").get("reused_from_mode") == "mapf"
    assert _by(pf, "greedy", "corner")["makespan"] == 5


def test_resume_adds_no_duplicates_and_repairs_a_cut_line(suite, tmp_path):
    runner.evaluate([suite], ["pibt", "greedy"], "mapf", tmp_path, progress=False)
    path = tmp_path / results.RESULTS_FILE
    n = len(results.read_results(path))
    again = runner.evaluate([suite], ["pibt", "greedy"], "mapf", tmp_path, progress=False)
    assert again["written"] == 0 and len(results.read_results(path)) == n
    # a run killed while writing its last line: that run is redone, the others are kept
    text = path.read_text()
    path.write_text(text[: len(text) - 25])
    fixed = runner.evaluate([suite], ["pibt", "greedy"], "mapf", tmp_path, progress=False)
    recs = results.read_results(path)
    keys = [results.run_key(r) for r in recs]
    assert fixed["written"] == 1 and len(keys) == len(set(keys)) == n
    assert all(r["algo_seed"] == 0 for r in recs)
    # runs made with other settings are not mixed into the same folder
    with pytest.raises(runner.SettingsMismatchError, match="algo_seed"):
        runner.evaluate([suite], ["pibt"], "mapf", tmp_path, AlgoConfig(seed=1), progress=False)


def test_process_pool_matches_serial(suite, tmp_path):
    runner.evaluate([suite], ["pibt", "lacam"], "mapf", tmp_path / "a", AlgoConfig(lacam_time=LACAM_GUARD), progress=False)
    runner.evaluate([suite], ["pibt", "lacam"], "mapf", tmp_path / "b", AlgoConfig(lacam_time=LACAM_GUARD), workers=2,
                    progress=False)

    def table(folder):
        return sorted((results.run_key(r), r["SoC"], r["makespan"]) for r in results.read_results(folder / results.RESULTS_FILE))

    assert table(tmp_path / "a") == table(tmp_path / "b")


def test_batched_policy_equals_plain_act(suite, checkpoint):
    """Stacking padded maps in one U-Net pass changes nothing: the same episodes as `RailgunPolicy.act` alone
    (which pads inside the U-Net), for the shielded and the unshielded policy."""
    from railgun_policy.evaluation.algorithms import episode_seed, make_simulator, record

    policy = load_policy(checkpoint)
    insts = list(iter_pogema_instances(suite / "mapf" / "01-random.jsonl")) + \
        list(iter_pogema_instances(suite / "mapf" / "06-pathfinding.jsonl"))
    for inst in insts:
        inst.max_episode_steps = 6

    def strip(r):
        return {k: v for k, v in r.items() if k != "runtime"}

    # the logits themselves: one padded batch of maps of different sizes against one map at a time
    from railgun_env import Instance, Simulator, parse_pogema_map

    sims = [make_simulator(i) for i in insts]
    sims.append(Simulator(Instance(parse_pogema_map("\n".join(["...#."] * 7)), [[0, 0], [6, 4]], [[6, 0], [0, 4]])))
    assert {policy.model.config.multiple} == {8}  # tiny preset: all of these maps run at 8x8
    for sim, lg in zip(sims, policy.logits(sims)):
        assert lg.shape == (5,) + sim.instance.grid.shape
        np.testing.assert_allclose(lg, policy.logits(sim), rtol=1e-4, atol=1e-4)
    big = Simulator(Instance(parse_pogema_map("\n".join(["." * 9] * 9)), [[0, 0]], [[8, 8]]))
    with pytest.raises(ValueError, match="one padded size"):
        policy.logits([sims[0], big])
    for algo, mode, patience in (("railgun", "sample", None), ("railgun-shield", "sample", 0),
                                 ("railgun-shield", "argmax", 0), ("railgun-shield", "sample", 2),
                                 ("railgun-shield", None, None)):
        plain = []
        for inst in insts:
            sim = make_simulator(inst)
            policy.reset(seed=episode_seed(inst, 0))
            sampling = SamplingConfig() if mode is None else SamplingConfig(action_mode=mode)
            shield_config = ShieldConfig() if patience is None else ShieldConfig(patience=patience)
            while not sim.done:
                sim.step(policy.act(sim, shield=shield_config if algo == "railgun-shield" else None, sampling=sampling))
            plain.append(strip(record(inst, algo, "mapf", sim, 0.0)))
            if algo == "railgun-shield" and shield_config.resolved().rescue_patience > 0:  # (the lines count them)
                ep = policy.current_episode
                plain[-1].update(rescues=ep.rescues, rescue_steps=ep.rescue_steps)
        config = AlgoConfig(batch_size=3, precision="fp32", sampling=sampling, shield=shield_config)
        batched = [strip(r) for r in run_learned(insts, policy, algo, "mapf", config)]
        assert batched == plain


def test_bf16_logits_close_to_fp32(suite, checkpoint):
    from railgun_policy.evaluation.algorithms import make_simulator

    sims = [make_simulator(i) for i in iter_pogema_instances(suite / "mapf" / "01-random.jsonl")]
    exact = load_policy(checkpoint, precision="fp32").logits(sims)
    fast = load_policy(checkpoint, precision="bf16").logits(sims)
    for a, b in zip(exact, fast):
        assert a.shape == b.shape
        # bfloat16 keeps 8 significant bits: errors of a few per cent of the logits' spread
        assert np.abs(a - b).max() <= 0.05 * (np.abs(a).max() + 1.0)
    with pytest.raises(AlgorithmError, match="precision"):
        AlgoConfig(precision="fp8")
    with pytest.raises(SettingsError, match="action_mode"):
        AlgoConfig(sampling=SamplingConfig(action_mode="greedy"))
    with pytest.raises(SettingsError, match="temperature"):
        AlgoConfig(sampling=SamplingConfig(temperature=0.0))
    with pytest.raises(SettingsError, match="patience"):
        AlgoConfig(shield=ShieldConfig(patience=-1))


# ------------------------------------------------------------------------------------------ scores


def _rec(algo, set_name, n, seed, **metrics):
    return {"algorithm": algo, "mode": metrics.pop("mode", "mapf"), "set": set_name, "map_name": "m", "num_agents": n,
            "seed": seed, **metrics}


def test_mapf_scores_by_hand():
    recs = []
    # Performance (random): k0 A 10, B 20, C unsolved; k1 nobody solved (left out); k2 A 16, B 8, C 32
    for a, csr, soc in (("A", 1, 10), ("B", 1, 20), ("C", 0, 99)):
        recs.append(_rec(a, "01-random", 2, 0, CSR=csr, SoC=soc, ep_length=10, a_collisions=0, o_collisions=0))
    for a in "ABC":
        recs.append(_rec(a, "01-random", 2, 1, CSR=0, SoC=50, ep_length=10, a_collisions=0, o_collisions=0))
    for a, soc in (("A", 16), ("B", 8), ("C", 32)):
        recs.append(_rec(a, "02-mazes", 2, 0, CSR=1, SoC=soc, ep_length=10, a_collisions=2 if a == "A" else 0,
                         o_collisions=4 if a == "A" else 0))
    # Pathfinding: makespans (10, 20, 40) and (30, 15, 15)
    for seed, ms in ((0, (10, 20, 40)), (1, (30, 15, 15))):
        for a, m in zip("ABC", ms):
            recs.append(_rec(a, "06-pathfinding", 1, seed, CSR=1, SoC=m, makespan=m))
    # Scalability: runtime / makespan at 1, 2, 4 agents
    per_step = {"A": (0.1, 0.2, 0.8), "B": (0.1, 0.2, 0.4), "C": (0.1, 0.4, 1.6)}
    for a, vals in per_step.items():
        for n, v in zip((1, 2, 4), vals):
            recs.append(_rec(a, "03-warehouse", n, 0, CSR=1, SoC=1, makespan=10, runtime=10 * v))
    # D exists only on one random instance and has no collision counts
    recs.append(_rec("D", "01-random", 2, 0, CSR=1, SoC=5, ep_length=10))
    s = compute_scores(recs, "mapf", algorithms=["A", "B", "C"])["scores"]
    assert s["A"]["Performance"] == pytest.approx(1.5 / 2)  # k0: 1, k1: left out, k2 (mazes): 0.5
    assert s["B"]["Performance"] == pytest.approx(1.5 / 2)
    assert s["C"]["Performance"] == pytest.approx(0.25 / 2)
    assert s["A"]["Pathfinding"] == pytest.approx(0.75)
    assert s["B"]["Pathfinding"] == pytest.approx(0.75)
    assert s["C"]["Pathfinding"] == pytest.approx((0.25 + 1.0) / 2)
    # A: (2 + 4) collisions over 10 steps x 2 agents on one of three rows
    assert s["A"]["Coordination"] == pytest.approx(1 - (6 / 20) / 3)
    assert s["B"]["Coordination"] == 1.0
    assert s["A"]["Scalability"] == pytest.approx((1 + 0.5 + 0.5) / 3)
    assert s["B"]["Scalability"] == 1.0
    assert s["C"]["Scalability"] == pytest.approx((0.5 + 0.25 + 0.5) / 3)
    assert s["A"]["Out-of-Distribution"] is None and s["A"]["Cooperation"] is None
    # with D the comparison shrinks to the instance everyone has; D lacks collision counts: scored 1 (POGEMA)
    full = compute_scores(recs, "mapf")
    assert full["instances"]["Performance"] == 1
    assert full["scores"]["A"]["Performance"] == pytest.approx(5 / 10)
    assert full["scores"]["D"]["Performance"] == 1.0
    assert full["scores"]["D"]["Coordination"] == 1.0 and any("D" in n for n in full["notes"])


def test_lmapf_scores_by_hand():
    recs = []
    for seed, thr in ((0, (1.0, 0.5, 0.0)), (1, (0.0, 0.0, 0.0)), (2, (0.2, 0.4, 0.4))):
        for a, t in zip("ABC", thr):
            recs.append(_rec(a, "04-movingai", 2, seed, mode="lmapf", avg_throughput=t))
    for a, (ac, oc) in zip("AB", ((5, 3), (0, 0))):
        recs.append(_rec(a, "02-mazes", 2, 0, mode="lmapf", avg_throughput=1.0, a_collisions=ac, o_collisions=oc,
                         max_episode_steps=8))
    for a, rts in zip("AB", ((1.0, 4.0), (1.0, 2.0))):  # mean runtime at 2 and 4 agents
        for n, rt in zip((2, 4), rts):
            recs.append(_rec(a, "03-warehouse", n, 0, mode="lmapf", avg_throughput=1.0, runtime=rt))
    s = compute_scores(recs, "lmapf")["scores"]
    assert s["A"]["Out-of-Distribution"] == pytest.approx(0.75)
    assert s["B"]["Out-of-Distribution"] == pytest.approx(0.75)
    assert s["C"]["Out-of-Distribution"] == pytest.approx(0.5)
    assert s["A"]["Performance"] == 1.0 and s["C"]["Performance"] is None
    assert s["A"]["Coordination"] == pytest.approx(1 - 8 / (8 * 2))
    assert s["B"]["Coordination"] == 1.0
    assert s["A"]["Scalability"] == pytest.approx((1.0 / 2) / (4.0 / 4))
    assert s["B"]["Scalability"] == 1.0


# ------------------------------------------------------------------------------------------ published peers


def _write_published(root: Path) -> Path:
    d = root / "published" / "mapf" / "01-random"
    d.mkdir(parents=True)
    (d / "LaCAM.jsonl").write_text(
        json.dumps({"map_name": "ring", "num_agents": 2, "seed": 0, "CSR": 1.0, "SoC": 6, "makespan": 3, "runtime": 1.0}) + "\n"
        + json.dumps({"map_name": "other", "num_agents": 9, "seed": 0, "CSR": 1.0, "SoC": 60, "makespan": 9, "runtime": 1.0}) + "\n")
    (d / "DCC.jsonl").write_text(
        json.dumps({"map_name": "ring", "num_agents": 2, "seed": 0, "CSR": 0.0, "SoC": 32, "makespan": 16,
                    "a_collisions": 3, "o_collisions": 1, "ep_length": 15, "runtime": 2.0}) + "\n")
    return root / "published"


def test_published_load_and_join(tmp_path, suite):
    pub_root = _write_published(tmp_path)
    recs = load_published(pub_root, "mapf")
    assert {r["algorithm"] for r in recs} == {"LaCAM", "DCC"} and all(r["set"] == "01-random" for r in recs)
    joined = join(recs)
    assert list(joined) == [("01-random", "ring", 2, 0)] and set(joined[("01-random", "ring", 2, 0)]) == {"LaCAM", "DCC"}
    assert load_published(pub_root, "lmapf") == []
    assert find_published_root(tmp_path) == pub_root.resolve()
    # our own runs join the published ones on (set, map_name, num_agents, seed); other published rows drop out
    runner.evaluate([suite / "mapf" / "01-random.jsonl"], ["pibt"], "mapf", tmp_path / "out", progress=False)
    own = results.read_results(tmp_path / "out" / results.RESULTS_FILE)
    both = report.combine(own, recs)
    ring = join([r for r in both if r["map_name"] == "ring"])
    assert set(next(iter(ring.values()))) == {"pibt", "LaCAM", "DCC"}
    assert not [r for r in both if r["map_name"] == "other"]
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"map_name": "x", "seed": 0}\n')
    with pytest.raises(PublishedFormatError, match="num_agents"):
        read_published_file(bad, "s", "mapf")


def test_real_published_file(pogema):
    recs = read_published_file(pogema / "published" / "mapf" / "03-warehouse" / "LaCAM.jsonl", "03-warehouse", "mapf")
    assert len(recs) == 384 and {r["num_agents"] for r in recs} == {32, 64, 96, 128, 160, 192}
    assert {r["seed"] for r in recs} == set(range(64))
    assert all(r["algorithm"] == "LaCAM" and 0.0 <= r["CSR"] <= 1.0 and r["makespan"] <= 128 for r in recs)
    assert find_published_root(pogema / "mapf" / "03-warehouse.jsonl") == (pogema / "published").resolve()


# ------------------------------------------------------------------------------------------ report and CLI


def test_cli_eval_and_report(suite, tmp_path):
    """``railgun eval`` and ``railgun report`` through the console script's entry point."""
    from railgun_policy.cli import main

    out = tmp_path / "ev"
    assert main(["eval", "--suite", str(suite), "--algos", "pibt,greedy", "--out", str(out), "--no-progress",
                 "--workers", "1", "--published", str(_write_published(tmp_path))]) == 0
    for name in ("results.jsonl", "summary.md", "scores.json", "radar_mapf.png"):
        assert (out / name).stat().st_size > 0, name
    summary = (out / "summary.md").read_text()
    assert "| 2 | pibt | 1 | 1 | 1 | 6 | 3 |" in summary  # ring: agents, algorithm, runs, CSR, ISR, SoC, makespan
    assert "LaCAM" in summary and "DCC" in summary
    all_scores = json.loads((out / "scores.json").read_text())
    scores = all_scores["mapf"]["scores"]
    # pibt and published LaCAM both have SoC 6 on ring (and pibt 5 on corner, which LaCAM lacks): joined on ring
    assert scores["pibt"]["Performance"] == 1.0 and scores["DCC"]["Performance"] == 0.0
    (out / "summary.md").unlink()
    (out / "scores.json").unlink()
    assert main(["report", "--results", str(out), "--published", str(tmp_path / "published")]) == 0
    assert (out / "summary.md").read_text() == summary  # rebuilt from results.jsonl alone: the same report
    assert json.loads((out / "scores.json").read_text()) == all_scores
    assert main(["report", "--results", str(tmp_path / "empty")]) == 2
    assert main(["eval", "--suite", str(tmp_path / "missing"), "--out", str(out), "--algos", "pibt"]) == 2


def test_limit_per_cell(suite):
    files = suites.discover_suite([suite], "mapf")
    insts = suites.load_suite(files, limit_per_cell=1)
    cells = [(i.set_name, i.num_agents) for i in insts]
    assert len(cells) == len(set(cells)) == 3  # (01-random, 2), (01-random, 1), (06-pathfinding, 1)
    assert np.all([i.goal_sequences is None for i in insts])


def test_relative_suite_and_published_paths_resolve_through_railgun_shared(tmp_path, monkeypatch, capsys):
    import argparse

    from railgun_policy.evaluation import cli

    shared = tmp_path / "elsewhere" / "shared"
    root = _write_suite(shared / "pogema")
    _write_published(root)
    monkeypatch.setenv("RAILGUN_SHARED", str(shared))
    work = tmp_path / "work" / "repo"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)  # ../shared/pogema is not there: it resolves through $RAILGUN_SHARED
    ap = argparse.ArgumentParser()
    cli.add_eval_arguments(ap)
    args = ap.parse_args(["--suite", "../shared/pogema/mapf/01-random.jsonl", "--algos", "pibt", "--out", "ev",
                          "--no-progress"])
    assert cli.eval_main(args) == 0
    summary = (work / "ev" / "summary.md").read_text()
    assert "DCC" in summary  # a published peer: the suite's published/ folder, found as for the suite
    assert json.loads((work / "ev" / "published.json").read_text())["published"] == str((root / "published").resolve())
    # railgun report finds exactly those peers again
    (work / "ev" / "summary.md").unlink()
    rp = argparse.ArgumentParser()
    report.add_report_arguments(rp)
    assert report.report_main(rp.parse_args(["--results", "ev"])) == 0
    assert "DCC" in (work / "ev" / "summary.md").read_text()
    # --published relative to the shared folder too; and an unknown one is a clear error
    args = ap.parse_args(["--suite", "pogema/mapf/01-random.jsonl", "--algos", "pibt", "--out", "ev2", "--no-progress",
                          "--published", "pogema/published"])
    assert cli.eval_main(args) == 0 and "DCC" in (work / "ev2" / "summary.md").read_text()
    args = ap.parse_args(["--suite", "pogema", "--algos", "pibt", "--out", "ev3", "--no-progress",
                          "--published", "nope/published"])
    assert cli.eval_main(args) == 2
    assert "published results folder not found: nope/published" in capsys.readouterr().err
    args = ap.parse_args(["--suite", "nowhere/mapf", "--algos", "pibt", "--out", "ev3", "--no-progress"])
    assert cli.eval_main(args) == 2
    assert f"(nor under $RAILGUN_SHARED={shared})" in capsys.readouterr().err
    # a folder from before published.json: the report says it has no peers instead of dropping them silently
    (work / "ev" / "published.json").unlink()
    assert report.report_main(rp.parse_args(["--results", "ev"])) == 0
    assert "does not record which published results" in capsys.readouterr().err
    assert "DCC" not in (work / "ev" / "summary.md").read_text()
