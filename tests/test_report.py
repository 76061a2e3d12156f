"""Reports that read right: comparisons on the instances we ran, instance counts and warnings, our algorithms
named apart from published ones, stable colours, several folders (seeds, checkpoints) in one report, SoC
relative to LaCAM. Records are written by hand so every expected figure can be worked out here."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from railgun_policy.evaluation import report
from railgun_policy.evaluation.report import ReportError, algorithm_color, combine, write_report

RANDOM = [("r1", n, s) for n in (8, 16) for s in (0, 1)]
WAREHOUSE = [("wh", n, s) for n in (32, 64) for s in (0, 1)]


def _rec(algorithm, set_name, inst, soc, csr=1.0, algo_seed=None, runtime=0.5):
    map_name, n, seed = inst
    r = {"algorithm": algorithm, "mode": "mapf", "set": set_name, "map_name": map_name, "num_agents": n, "seed": seed,
         "max_episode_steps": 128, "CSR": csr, "ISR": csr, "SoC": soc, "makespan": 40, "ep_length": 40,
         "a_collisions": 0, "o_collisions": 0, "runtime": runtime * n / 8}
    if algo_seed is not None:
        r["algo_seed"] = algo_seed
    return r


def _own(seeds=(0, 1, 2)):
    """railgun-shield over three seeds with SoC 100, 110, 120 on every instance; our lacam with SoC 95."""
    recs = []
    for set_name, insts in (("01-random", RANDOM), ("03-warehouse", WAREHOUSE)):
        for inst in insts:
            recs += [_rec("railgun-shield", set_name, inst, 100 + 10 * k, algo_seed=k) for k in seeds]
            recs.append(_rec("lacam", set_name, inst, 95, algo_seed=0))
    return recs


def _published(root: Path) -> Path:
    """Published LaCAM (SoC 100) and DCC (unsolved) on our instances, and on a set we did not run (02-mazes)."""
    for set_name, insts in (("01-random", RANDOM), ("03-warehouse", WAREHOUSE), ("02-mazes", [("m", 8, 0)])):
        d = root / "published" / "mapf" / set_name
        d.mkdir(parents=True)
        for algo, soc, csr in (("LaCAM", 100, 1.0), ("DCC", 300, 0.0)):
            (d / f"{algo}.jsonl").write_text("".join(json.dumps(
                {k: v for k, v in _rec(algo, set_name, i, soc, csr).items() if k not in ("algorithm", "mode", "set",
                                                                                      "max_episode_steps")}) + "\n"
                for i in insts))
    return root / "published"


def _folder(path: Path, recs: list[dict]) -> Path:
    path.mkdir(parents=True)
    (path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return path


def test_published_rows_of_sets_we_did_not_run_are_left_out_and_names_kept_apart():
    own = [_rec("lacam", "01-random", RANDOM[0], 95, algo_seed=0)]
    pub = [dict(_rec("LaCAM", "01-random", RANDOM[0], 100)), dict(_rec("LaCAM", "02-mazes", ("m", 8, 0), 100)),
           dict(_rec("SCRIMP", "01-random", RANDOM[1], 120))]
    both = combine(own, pub)
    assert [(r["algorithm"], r["set"]) for r in both] == [("lacam", "01-random"), ("LaCAM (published)", "01-random")]


def test_colours_are_fixed_per_name_and_distinct_for_our_algorithms():
    ours = ["railgun-shield", "railgun", "pibt", "pibt-aside", "lacam", "greedy", "ppo-decentralized"]
    assert len({algorithm_color(a) for a in ours}) == len(ours)
    assert algorithm_color("LaCAM (published)") == algorithm_color("LaCAM") != algorithm_color("lacam")
    # an unknown label (a second checkpoint) gets the same colour in every process (not Python's salted hash())
    code = "from railgun_policy.evaluation.report import algorithm_color; print(algorithm_color('railgun-shield [ft]'))"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    colours = {subprocess.run([sys.executable, "-c", code], env={**env, "PYTHONHASHSEED": str(k)}, capture_output=True,
                              text=True, check=True).stdout.strip() for k in (1, 2)}
    assert colours == {algorithm_color("railgun-shield [ft]")}


def test_report_of_seeds_with_instance_counts_spreads_and_soc_against_lacam(tmp_path):
    folder = _folder(tmp_path / "ev", _own())
    scores = write_report(folder, _published(tmp_path))["mapf"]
    # Performance on 01-random, per seed round k: best SoC 95 (our lacam), so railgun-shield scores 95 / (100 + 10k)
    rounds = [95 / 100, 95 / 110, 95 / 120]
    assert scores["scores"]["railgun-shield"]["Performance"] == pytest.approx(sum(rounds) / 3)
    assert scores["spread"]["railgun-shield"]["Performance"] == pytest.approx((rounds[0] - rounds[2]) / 2)
    assert scores["scores"]["lacam"]["Performance"] == 1.0 and "lacam" not in scores["spread"]
    assert scores["seeds"] == {"railgun-shield": 3}
    assert scores["instances"]["Performance"] == 4 and scores["instances"]["Out-of-Distribution"] == 0
    summary = (folder / "summary.md").read_text()
    head = next(line for line in summary.splitlines() if line.startswith("| algorithm | Performance"))
    assert head == "| algorithm | Performance | Coordination | Scalability |"  # no column of sets we did not run
    assert "| railgun-shield (3 seeds) | 86.8 ±7.9 | 100.0 ±0.0 | 100.0 ±0.0 |" in summary
    assert "| *instances* | 4 | 4 | 4 |" in summary
    assert "warning: few instances (under 30) behind Performance (4), Coordination (4), Scalability (4)" in summary
    assert "not scored (no own runs on their sets): Out-of-Distribution, Cooperation, Pathfinding." in summary
    assert "02-mazes" not in summary and "LaCAM (published)" in summary
    # per cell: 2 instances x 3 seeds; SoC per seed 100, 110, 120: mean 110, half range 10
    assert "| 8 | railgun-shield | 6 (3 seeds) | 1 ±0 | 1 ±0 | 110 ±10 | 40 ±0 |" in summary
    # SoC over the published LaCAM's on jointly solved instances: (1.0 + 1.1 + 1.2) / 3, 6 runs; DCC solved none
    assert "01-random, against LaCAM (published): mean SoC / LaCAM's SoC (instances)" in summary
    assert "| railgun-shield | 1.100 (6) | 1.100 (6) |" in summary and "| lacam | 0.950 (2) | 0.950 (2) |" in summary
    assert "| DCC |" not in summary.split("### SoC relative to LaCAM")[1].split("### 01-random")[0]
    for png in ("radar_mapf.png", "mapf_csr.png", "mapf_soc.png", "mapf_soc_vs_lacam.png"):
        assert (folder / png).read_bytes()[:4] == b"\x89PNG", png


def test_two_checkpoints_share_one_report_only_under_different_names(tmp_path, capsys):
    def learned(soc, checkpoint):
        recs = [_rec("railgun-shield", "01-random", i, soc, algo_seed=0) | {"checkpoint": checkpoint} for i in RANDOM]
        return recs + [_rec("pibt", "01-random", i, 120, algo_seed=0) for i in RANDOM]
    a = _folder(tmp_path / "a", learned(100, "shipped"))
    b = _folder(tmp_path / "b", learned(90, "/runs/ft/best"))
    with pytest.raises(ReportError, match="label the folders' checkpoints apart with --name"):
        write_report(tmp_path / "both", results_from=[a, b])
    ap = __import__("argparse").ArgumentParser()
    report.add_report_arguments(ap)
    assert report.report_main(ap.parse_args(["--results", str(a), str(b), "--name", "base"])) == 2
    assert "1 name(s) for 2 results folder(s)" in capsys.readouterr().err
    # pibt ran in both folders too: without a checkpoint it keeps its name, and one folder's pibt runs are enough
    b2 = _folder(tmp_path / "b2", learned(90, "/runs/ft/best")[: len(RANDOM)])
    args = ["--results", str(a), str(b2), "--name", "base", "ft", "--out", str(tmp_path / "both")]
    assert report.report_main(ap.parse_args(args)) == 0
    summary = (tmp_path / "both" / "summary.md").read_text()
    assert "| 8 | railgun-shield [base] | 2 | 1 | 1 | 100 | 40 |" in summary
    assert "| 8 | railgun-shield [ft] | 2 | 1 | 1 | 90 | 40 |" in summary
    assert "| 8 | pibt | 2 | 1 | 1 | 120 | 40 |" in summary
    assert report.report_main(ap.parse_args(["--results", str(tmp_path / "none")])) == 2
    assert "no results" in capsys.readouterr().err


def test_set_tables_show_the_share_of_rescued_runs(tmp_path):
    """Runs whose lines count rescue plans (`rescues`, `rescue_steps`) get a "rescued runs" column: in the 8-agent
    cell 2 of the 6 railgun-shield runs (2 instances x 3 seeds) had a plan move the team, so 1/3; lacam's lines
    carry no counts ("–"). Sets without counts keep the old columns."""
    recs = _own()
    for r in recs:
        if r["algorithm"] == "railgun-shield" and r["set"] == "01-random":
            rescued = r["num_agents"] == 8 and r["algo_seed"] == 0
            r.update(rescues=int(rescued), rescue_steps=5 if rescued else 0)
    folder = _folder(tmp_path / "ev", recs)
    write_report(folder, _published(tmp_path))
    summary = (folder / "summary.md").read_text()
    random_part = summary.split("### 01-random")[-1].split("### 03-warehouse")[0]
    assert "| agents | algorithm | runs | CSR | ISR | SoC | makespan | ms/step | coll./agent-step | rescued runs |" in random_part
    assert "| 8 | railgun-shield | 6 (3 seeds) | 1 ±0 | 1 ±0 | 110 ±10 | 40 ±0 |" in random_part
    row8 = next(line for line in random_part.splitlines() if line.startswith("| 8 | railgun-shield |"))
    row16 = next(line for line in random_part.splitlines() if line.startswith("| 16 | railgun-shield |"))
    lacam8 = next(line for line in random_part.splitlines() if line.startswith("| 8 | lacam |"))
    assert row8.endswith("| 0.333 |") and row16.endswith("| 0 |") and lacam8.endswith("| – |")
    warehouse_part = summary.split("### 03-warehouse")[-1]
    assert "rescued runs" not in warehouse_part
