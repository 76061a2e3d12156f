"""The shared results file and the settings flags: legacy records read in the current schema, resuming
a file ``railgun solve`` wrote before the schema was shared, whole lines after an interrupted write, and
command-line flags generated from the settings dataclasses."""

from __future__ import annotations

import argparse
import json

import pytest

from railgun_env import Instance, parse_pogema_map, write_pogema_instances
from railgun_policy.policy import resolve_precision
from railgun_policy.cli import main
from railgun_policy.evaluation.algorithms import AlgoConfig
from railgun_policy.evaluation.results import ResultsWriter, instance_key, normalize_record, read_results, run_key
from railgun_policy.settings import SamplingConfig, SettingsError, ShieldConfig, add_arguments, from_arguments

OPEN = parse_pogema_map(".....\n.....\n.....\n.....", name="open4x5")
# a line as `railgun solve` wrote it before the schema was shared: key "algo", no "mode", few settings
LEGACY = {"set": "tiny", "map_name": "open4x5", "num_agents": 1, "seed": 0, "algo": "pibt", "algo_seed": 0,
          "max_episode_steps": 32, "status": "solved", "CSR": 1.0, "ISR": 1.0, "SoC": 7, "makespan": 7,
          "ep_length": 7, "runtime": 0.001, "time_to_first_solution": 0.001}


def test_legacy_records_read_in_the_current_schema(tmp_path):
    rec = normalize_record(LEGACY)
    assert rec["algorithm"] == "pibt" and "algo" not in rec and rec["mode"] == "mapf" and rec["legacy_schema"] == "algo"
    assert "algo" in LEGACY  # the input is left as it is
    assert run_key(rec) == ("pibt", "mapf", "tiny", "open4x5", 1, 0)
    assert instance_key({"map_name": "m", "num_agents": "3", "seed": 2}) == ("", "m", 3, 2)
    current = {**LEGACY, "algorithm": "lacam", "mode": "lmapf"}
    del current["algo"]
    assert normalize_record(current) == current
    path = tmp_path / "r.jsonl"
    path.write_text(json.dumps(LEGACY) + "\n" + json.dumps(current) + "\n" + '{"set": "tiny", "map_')
    assert [r["algorithm"] for r in read_results(path)] == ["pibt", "lacam"]
    assert read_results(tmp_path / "missing.jsonl") == []


def test_writer_closes_an_interrupted_line(tmp_path):
    path = tmp_path / "sub" / "r.jsonl"
    with ResultsWriter(path) as w:
        w.write([{"a": 1}])
    with open(path, "a") as f:
        f.write('{"a": 2, "b"')  # a write cut short
    with ResultsWriter(path) as w:
        w.write([{"a": 3}, {"a": 4}])
    assert w.written == 2
    lines = path.read_text().splitlines()
    assert lines[0] == '{"a":1}' and lines[-2:] == ['{"a":3}', '{"a":4}'] and len(lines) == 4


def test_solve_resumes_a_legacy_results_file(tmp_path):
    two = Instance(OPEN, [[0, 0], [3, 4]], [[3, 4], [0, 0]], name="open4x5", seed=1, max_episode_steps=32,
                   set_name="tiny")
    one = Instance(OPEN, [[0, 0]], [[3, 4]], name="open4x5", seed=0, max_episode_steps=32, set_name="tiny")
    src = tmp_path / "tiny.jsonl"
    write_pogema_instances([one, two], src)
    out = tmp_path / "res.jsonl"
    out.write_text(json.dumps(LEGACY) + "\n")
    assert main(["solve", "--instances", str(src), "--algo", "pibt", "--out", str(out), "--no-progress"]) == 0
    recs = read_results(out)
    # the legacy line is kept and counts as done; only the other instance was run, in the current schema
    assert len(recs) == 2 and recs[0]["legacy_schema"] == "algo"
    assert (recs[1]["algorithm"], recs[1]["seed"], recs[1]["mode"], recs[1]["CSR"]) == ("pibt", 1, "mapf", 1.0)
    # another algorithm into the same file runs every instance of its own
    main(["solve", "--instances", str(src), "--algo", "greedy", "--out", str(out), "--no-progress"])
    assert sorted(r["algorithm"] for r in read_results(out)) == ["greedy", "greedy", "pibt", "pibt"]


def _parser(**defaults) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser()
    add_arguments(ap, AlgoConfig, defaults=defaults)
    return ap


def test_flags_generated_from_the_settings_fields():
    default = from_arguments(AlgoConfig, _parser().parse_args([]))
    assert default == AlgoConfig()
    args = _parser().parse_args(["--no-swap", "--patience", "0", "--temperature", "0.5", "--action-mode", "argmax",
                                 "--time-limit", "2", "--symmetries", "8", "--no-step-aside"])
    config = from_arguments(AlgoConfig, args, checkpoint="ckpt")
    assert config.shield == ShieldConfig(patience=0, swap=False, step_aside=False)
    assert config.sampling == SamplingConfig("argmax", 0.5)
    assert (config.lacam_time, config.symmetries, config.checkpoint) == (2.0, 8, "ckpt")
    assert from_arguments(AlgoConfig, _parser(lacam_time=1.0).parse_args([])).lacam_time == 1.0
    with pytest.raises(SystemExit):  # a choice outside the field's choices
        _parser().parse_args(["--precision", "fp8"])
    with pytest.raises(SettingsError, match="swap_pause"):
        from_arguments(AlgoConfig, _parser().parse_args(["--swap-pause", "-1"]))


def test_stored_settings_are_the_configs_fields():
    config = AlgoConfig(seed=3, shield=ShieldConfig(patience=5))
    shielded = config.run_settings("railgun-shield")
    assert shielded == {"algo_seed": 3, "checkpoint": "shipped", "precision": resolve_precision("auto"),
                        "action_mode": "sample", "temperature": 0.3, "patience": 5, "distance_weight": 8.0, "swap": True, "swap_pause": 2,
                        "step_aside": True, "rule_switch": 16, "fallback_hold": 16, "switch_fallback": True,
                        "push_cost": 0.5, "push_radius": 16, "team_patience": 16, "rescue_patience": 16,
                        "rescue_deadline": 32, "rescue_fit": True, "rescue_nodes": 20000, "rescue_refine_turns": 4,
                        "rescue_max_agents": 1024}
    # lifelong runs store their own resolved distance weight, and neither push prices, team handoff nor rescue
    # plans (off there)
    later = {"push_cost", "push_radius", "team_patience", "rescue_patience", "rescue_deadline", "rescue_fit",
             "rescue_nodes", "rescue_refine_turns", "rescue_max_agents"}
    lifelong = config.run_settings("railgun-shield", mode="lmapf")
    assert lifelong["distance_weight"] == 2.0 and not later & set(lifelong)
    # push prices, the team handoff and rescue plans are stored only when on (older folders stay comparable)
    off = AlgoConfig(shield=ShieldConfig(push_cost=0.0, team_patience=0, rescue_patience=0)).run_settings("railgun-shield")
    assert not later & set(off)
    # unshielded: the paper's sampling and no shield settings
    assert config.run_settings("railgun") == {"algo_seed": 3, "checkpoint": "shipped",
                                              "precision": resolve_precision("auto"), "action_mode": "sample", "temperature": 1.0}
    assert config.run_settings("lacam") == {"algo_seed": 3, "lacam_time": 0.5}
    with pytest.raises(SettingsError, match="patience must be a whole number"):
        ShieldConfig(patience=1.5)
    with pytest.raises(SettingsError, match="swap must be True or False"):
        ShieldConfig(swap=1)


def test_atomic_write_keeps_the_old_file_on_error(tmp_path):
    from railgun_env.files import atomic_write, atomic_write_text

    target = tmp_path / "sub" / "f.txt"
    atomic_write_text(target, "old\n")
    assert target.read_text() == "old\n" and (target.stat().st_mode & 0o777) == 0o644

    def fails(tmp):
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(target, fails)
    assert target.read_text() == "old\n" and sorted(p.name for p in target.parent.iterdir()) == ["f.txt"]
