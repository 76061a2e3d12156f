"""``railgun eval``: every (instance x algorithm) of POGEMA-style suites under POGEMA's episode rules, one JSON
line per run in ``OUT/results.jsonl`` (resumable), then the report (`report.write_report`).

A suite is a path in the layout of ``../shared/pogema``: a root folder holding ``mapf/`` and ``lmapf/`` (with
``--mode`` picking one; in ``lmapf`` mode a MAPF set without a lifelong file, i.e. 06-pathfinding, is run with
MAPF rules, as POGEMA's LMAPF pathfinding results were), one of those folders, or single ``.jsonl`` /
``.jsonl.gz`` files; ``maps.json`` is found beside a file or one folder up.

Result lines carry ``algorithm``, ``mode``, ``set``, ``map_name``, ``num_agents``, ``seed``,
``max_episode_steps``, POGEMA's metrics (``CSR``, ``ISR``, ``SoC``, ``makespan``, ``ep_length`` for MAPF rules;
``avg_throughput`` for lifelong), ``a_collisions``, ``o_collisions``, ``runtime`` (s per episode) and ``steps``.
A run already in the file (same algorithm, mode and instance) is skipped; lines are appended whole, so an
interrupted evaluation loses at most the runs in flight.

Work units: one instance for the classical algorithms, a chunk of up to ``--chunk`` instances of one padded map
size for the learned ones (their U-Net passes are batched, see `algorithms.run_learned`). Units run in a local
process pool (``--workers``) or on a Ray cluster (``--ray ADDRESS``, needs ``pip install ray``).
"""

from __future__ import annotations

import argparse
import gzip
import itertools
import json
import os
import re
import sys
import tempfile
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from railgun_env import Instance, iter_pogema_instances
from railgun_env.instance import InstanceError, find_maps_file

from ..policy import ACTION_MODES, SYMMETRY_ENSEMBLES, padded_shape, resolve_act_settings
from .algorithms import (
    ALGORITHMS,
    LEARNED,
    MAPF_ONLY,
    AlgoConfig,
    AlgorithmError,
    check_algorithms,
    on_target_of,
    run_classical,
    run_learned,
)

RESULTS_FILE = "results.jsonl"


class SuiteError(ValueError):
    """A suite path that does not exist or does not hold instance files of the asked mode."""


class SettingsMismatchError(ValueError):
    """The output folder holds runs of an algorithm made with other settings (checkpoint, seed, LaCAM time)."""


def run_settings(algorithm: str, config: AlgoConfig) -> dict:
    """The settings that change an algorithm's results, stored in each of its lines: ``algo_seed``, and
    ``checkpoint`` (``"shipped"`` for the packaged weights) and ``precision`` (learned) or ``lacam_time`` (lacam)."""
    out: dict = {"algo_seed": config.seed}
    if algorithm in LEARNED:
        out["checkpoint"] = str(Path(config.checkpoint).resolve()) if config.checkpoint else "shipped"
        shield = algorithm == "railgun-shield"
        act = resolve_act_settings(shield, **config.act_settings())
        out.update(precision=config.precision, action_mode=act["mode"], temperature=act["temperature"])
        if config.symmetries != 1:  # (not stored when off, so folders from before the option stay comparable)
            out["symmetries"] = config.symmetries
        if shield:
            out.update(patience=act["patience"], swap=config.swap, distance_weight=act["distance_weight"],
                       swap_pause=act["swap_pause"], step_aside=act["step_aside"])
    if algorithm == "lacam":
        out["lacam_time"] = config.lacam_time
    if algorithm == "ppo-decentralized":
        out["ppo_model"] = str(Path(config.ppo_model).resolve()) if config.ppo_model else None
    return out


def check_settings(existing: list[dict], algorithms: list[str], config: AlgoConfig) -> None:
    """`SettingsMismatchError` if a line of one of ``algorithms`` was made with other `run_settings`."""
    for algo in algorithms:
        want = run_settings(algo, config)
        for r in existing:
            if r.get("algorithm") != algo:
                continue
            diff = {k: r.get(k) for k, v in want.items() if r.get(k) != v}
            if diff:
                raise SettingsMismatchError(
                    f"the output folder already has {algo} runs made with {diff}, this run uses "
                    f"{ {k: want[k] for k in diff} }; pick another --out or the same settings")
            break


class RayUnavailableError(RuntimeError):
    """``--ray`` was given but Ray is not installed."""


def _import_ray():
    try:
        import ray
    except ImportError:
        raise RayUnavailableError("--ray needs Ray (pip install 'ray[default]'); or run locally with --workers N") from None
    return ray


@dataclass
class SuiteFile:
    """One instance file of a suite: ``path``, its ``set`` name and ``rules`` (``"mapf"`` or ``"lmapf"``)."""

    path: Path
    set_name: str
    rules: str


def _set_name(path: Path) -> str:
    name = path.name
    for ext in (".jsonl.gz", ".jsonl"):
        if name.endswith(ext):
            return name[: -len(ext)]
    return path.stem


def _files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and (p.name.endswith(".jsonl") or p.name.endswith(".jsonl.gz")))


def discover_suite(paths: Iterable[str | Path], mode: str) -> list[SuiteFile]:
    """The instance files of the suite ``paths`` for ``mode`` (``"mapf"`` / ``"lmapf"``); see the module docstring."""
    if mode not in ("mapf", "lmapf"):
        raise SuiteError(f"--mode must be mapf or lmapf, got {mode!r}")
    out: list[SuiteFile] = []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise SuiteError(f"suite path not found: {p}")
        if p.is_file():
            rules = "lmapf" if p.name.endswith(".gz") or p.parent.name == "lmapf" else "mapf"
            if rules == "lmapf" and mode == "mapf":
                raise SuiteError(f"{p} holds lifelong instances; run it with --mode lmapf")
            out.append(SuiteFile(p, _set_name(p), rules))
            continue
        if (p / "mapf").is_dir() or (p / "lmapf").is_dir():
            primary = _files(p / mode) if (p / mode).is_dir() else []
            names = {_set_name(f) for f in primary}
            found = [SuiteFile(f, _set_name(f), mode) for f in primary]
            if mode == "lmapf" and (p / "mapf").is_dir():
                found += [SuiteFile(f, _set_name(f), "mapf") for f in _files(p / "mapf") if _set_name(f) not in names]
            if not found:
                raise SuiteError(f"{p} has no {mode}/ instance files")
            out.extend(sorted(found, key=lambda s: s.set_name))
            continue
        files = _files(p)
        if not files:
            raise SuiteError(f"{p} holds no .jsonl / .jsonl.gz instance files")
        for f in files:
            rules = "lmapf" if f.name.endswith(".gz") or p.name == "lmapf" else "mapf"
            if rules == "lmapf" and mode == "mapf":
                continue
            out.append(SuiteFile(f, _set_name(f), rules))
    if not out:
        raise SuiteError(f"no {mode} instance files in {', '.join(map(str, paths))}")
    return out


_NUM_AGENTS = re.compile(r'"num_agents"\s*:\s*(\d+)')


def _limited_lines(path: Path, limit_per_cell: int) -> Iterator[str]:
    """The first ``limit_per_cell`` lines per agent count of a JSONL(.gz) file, chosen without parsing the
    others (lifelong files are large: their goal sequences dominate the parse time)."""
    count: dict[int, int] = {}
    opener = gzip.open if path.name.endswith(".gz") else open
    with opener(path, "rt") as f:
        for line in f:
            m = _NUM_AGENTS.search(line)
            if m is None:
                if line.strip():
                    yield line  # let the parser report it
                continue
            n = int(m.group(1))
            if count.get(n, 0) < limit_per_cell:
                count[n] = count.get(n, 0) + 1
                yield line


def _iter_file(sf: SuiteFile, limit_per_cell: int | None) -> Iterator[Instance]:
    if limit_per_cell is None:
        yield from iter_pogema_instances(sf.path)
        return
    with tempfile.TemporaryDirectory() as tmp:  # the selected lines, parsed by the one instance reader
        sub = Path(tmp) / sf.path.name.replace(".gz", "")
        sub.write_text("".join(_limited_lines(sf.path, limit_per_cell)))
        maps = find_maps_file(sf.path)
        try:
            yield from iter_pogema_instances(sub, maps)
        except InstanceError as exc:
            raise SuiteError(f"{sf.path} (lines chosen by --limit-per-cell): {exc}") from None


def load_suite(files: list[SuiteFile], limit_per_cell: int | None = None) -> list[Instance]:
    """The instances of ``files`` (set names filled in from the file), at most ``limit_per_cell`` per
    (set, agent count); lifelong files must carry ``goal_sequences``."""
    out = []
    for sf in files:
        for inst in _iter_file(sf, limit_per_cell):
            inst.set_name = inst.set_name or sf.set_name
            if sf.rules == "lmapf" and inst.goal_sequences is None:
                raise SuiteError(f"{sf.path}: lifelong instance {inst.map_name} has no goal_sequences")
            if sf.rules == "mapf" and inst.goal_sequences is not None:
                inst.goal_sequences = None  # MAPF rules: the first goal only
            out.append(inst)
    return out


def run_key(rec: dict) -> tuple:
    """Identity of a run in a results file: (algorithm, mode, set, map_name, num_agents, seed)."""
    return (rec["algorithm"], rec["mode"], str(rec.get("set", "")), rec["map_name"], int(rec["num_agents"]), int(rec["seed"]))


def read_results(path: str | Path) -> list[dict]:
    """The complete lines of a results file (a truncated last line is ignored; missing file: [])."""
    p = Path(path)
    if not p.exists():
        return []
    out = []
    for line in p.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def reuse_mapf_runs(existing: list[dict], instances: list[Instance], algorithms: list[str], mode: str,
                    done: set[tuple]) -> list[dict]:
    """In ``lmapf`` mode, the MAPF-rule instances (06-pathfinding) play exactly the episodes of ``mapf`` mode
    (same rules, same seeds): copies of those records already in ``existing``, relabelled ``mode="lmapf"``."""
    if mode != "lmapf":
        return []
    mapf = {run_key(r)[:1] + run_key(r)[2:]: r for r in existing if r.get("mode") == "mapf"}
    out = []
    for algo in algorithms:
        if algo in MAPF_ONLY:
            continue
        for inst in instances:
            if on_target_of(inst) != "nothing":
                continue
            key = (algo, inst.set_name, inst.map_name, inst.num_agents, int(inst.seed))
            if (algo, mode) + key[1:] in done or key not in mapf:
                continue
            out.append({**mapf[key], "mode": "lmapf", "reused_from_mode": "mapf"})
    return out


# ------------------------------------------------------------------------------------------ work units


@dataclass
class Unit:
    """One work unit: ``algorithm`` on ``instances`` (one instance unless learned)."""

    algorithm: str
    mode: str
    instances: list[Instance]


def plan_units(instances: list[Instance], algorithms: list[str], mode: str, done: set[tuple], chunk: int,
               multiple: int = 16) -> tuple[list[Unit], list[str]]:
    """Work units for the runs not in ``done``, and notes about skipped combinations."""
    units: list[Unit] = []
    notes: list[str] = []
    for algo in algorithms:
        todo = []
        for inst in instances:
            if algo in MAPF_ONLY and on_target_of(inst) != "nothing":
                continue
            if run_key({"algorithm": algo, "mode": mode, "set": inst.set_name, "map_name": inst.map_name,
                        "num_agents": inst.num_agents, "seed": inst.seed}) in done:
                continue
            todo.append(inst)
        if algo in MAPF_ONLY and mode == "lmapf":
            notes.append(f"{algo}: a one-shot MAPF planner, not applicable to lifelong MAPF; skipped")
            todo = []  # a one-shot planner is no LMAPF algorithm: keep it out of the LMAPF comparison
        if algo in LEARNED:
            groups: dict[tuple, list[Instance]] = {}
            for inst in todo:
                groups.setdefault((inst.set_name, padded_shape(inst.grid.shape, multiple)), []).append(inst)
            for group in groups.values():
                for i in range(0, len(group), chunk):
                    units.append(Unit(algo, mode, group[i: i + chunk]))
        else:
            units.extend(Unit(algo, mode, [inst]) for inst in todo)
    return units, notes


_WORKER: dict = {}


def _init_worker(config: AlgoConfig, need_policy: bool) -> None:
    """Per-process set-up: one thread each for numba and torch, the policy loaded once."""
    import numba

    numba.set_num_threads(1)
    _WORKER["config"] = config
    if need_policy:
        import torch

        torch.set_num_threads(1)
        from .algorithms import load_policy

        _WORKER["policy"] = load_policy(config.checkpoint, config.device, config.precision, config.symmetries)


def run_unit(unit: Unit) -> list[dict]:
    """Run one unit in this process (after `_init_worker`)."""
    config: AlgoConfig = _WORKER["config"]
    if unit.algorithm in LEARNED:
        return run_learned(unit.instances, _WORKER["policy"], unit.algorithm, unit.mode, config)
    return [run_classical(inst, unit.algorithm, unit.mode, config) for inst in unit.instances]


def _ray_unit(config: AlgoConfig, need_policy: bool, unit: Unit) -> list[dict]:
    if _WORKER.get("config") != config:
        _init_worker(config, need_policy)
    return run_unit(unit)


def execute(units: list[Unit], config: AlgoConfig, workers: int = 1, ray_address: str | None = None) -> Iterator[list[dict]]:
    """Run ``units``; yields each unit's records as soon as it is done (any order)."""
    need_policy = any(u.algorithm in LEARNED for u in units)
    if ray_address is not None:
        ray = _import_ray()
        ray.init(address=ray_address, ignore_reinit_error=True)
        remote = ray.remote(num_cpus=1)(_ray_unit)
        pending = [remote.remote(config, need_policy, u) for u in units]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
        return
    if workers <= 1:
        _init_worker(config, need_policy)
        for u in units:
            yield run_unit(u)
        return
    with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, initargs=(config, need_policy)) as pool:
        # bounded submission: a few units in flight per worker
        it = iter(units)
        futures = set()
        for u in itertools.islice(it, 2 * workers):
            futures.add(pool.submit(run_unit, u))
        while futures:
            finished, futures = wait(futures, return_when=FIRST_COMPLETED)
            for f in finished:
                yield f.result()
                nxt = next(it, None)
                if nxt is not None:
                    futures.add(pool.submit(run_unit, nxt))


def _close_partial_line(path: Path) -> None:
    if path.exists() and path.stat().st_size and not path.read_bytes().endswith(b"\n"):
        with open(path, "a") as f:
            f.write("\n")


def evaluate(suite: list[str | Path], algorithms: Iterable[str], mode: str, out_dir: str | Path,
             config: AlgoConfig | None = None, workers: int = 1, ray_address: str | None = None,
             limit_per_cell: int | None = None, chunk: int = 32, progress: bool = True) -> dict:
    """Run every missing (instance x algorithm) of ``suite`` into ``out_dir/results.jsonl``.
    Returns ``{"written", "skipped", "reused", "notes", "instances"}``: new lines (reused ones included), lines
    already there, lines taken over from mapf-mode runs (`reuse_mapf_runs`), notes, instances in the suite."""
    config = config or AlgoConfig()
    algos = check_algorithms(algorithms)
    if ray_address is not None:
        _import_ray()
    files = discover_suite(suite, mode)
    instances = load_suite(files, limit_per_cell)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / RESULTS_FILE
    existing = read_results(path)
    check_settings(existing, algos, config)
    done = {run_key(r) for r in existing}
    reused = reuse_mapf_runs(existing, instances, algos, mode, done)
    done |= {run_key(r) for r in reused}
    multiple = 16
    if any(a in LEARNED for a in algos):
        from .algorithms import load_policy

        # on the CPU here (a CUDA context must not be created before the workers fork); fails early on a bad checkpoint
        multiple = load_policy(config.checkpoint, "cpu").model.config.multiple
    units, notes = plan_units(instances, algos, mode, done, chunk, multiple)
    total = sum(len(u.instances) for u in units)
    bar = None
    if progress and total:
        from tqdm import tqdm

        bar = tqdm(total=total, desc=f"railgun eval {mode}", unit="run", file=sys.stderr)
    written = 0
    _close_partial_line(path)
    with open(path, "a") as f:
        for recs in itertools.chain([reused] if reused else [], execute(units, config, workers, ray_address)):
            for r in recs:
                if "algo_seed" not in r:
                    r.update(run_settings(r["algorithm"], config))
                f.write(json.dumps(r, separators=(",", ":")) + "\n")
                f.flush()
            written += len(recs)
            if bar is not None and recs is not reused:
                bar.update(len(recs))
    if bar is not None:
        bar.close()
    if reused:
        notes.append(f"{len(reused)} run(s) with MAPF rules taken over from this folder's mapf-mode results (same episodes)")
    return {"written": written, "skipped": len(existing), "reused": len(reused), "notes": notes, "instances": len(instances)}


# ------------------------------------------------------------------------------------------ CLI


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """Options of ``railgun eval``."""
    ap.add_argument("--suite", nargs="+", required=True, metavar="PATH",
                    help="suite root (e.g. ../shared/pogema), its mapf/ or lmapf/ folder, or instance files")
    ap.add_argument("--algos", default="railgun-shield,pibt,lacam",
                    help=f"comma-separated, from {','.join(ALGORITHMS)} (default railgun-shield,pibt,lacam)")
    ap.add_argument("--mode", choices=("mapf", "lmapf"), default="mapf", help="MAPF or lifelong MAPF sets (default mapf)")
    ap.add_argument("--out", type=Path, required=True, help="output folder (results.jsonl, summary.md, scores.json, *.png)")
    ap.add_argument("--checkpoint", type=str, default=None, help="policy checkpoint folder (default: the shipped weights)")
    ap.add_argument("--ppo-model", default=None, help="SB3 zip of the ppo-decentralized agent")
    ap.add_argument("--lacam-time", type=float, default=AlgoConfig.lacam_time,
                    help=f"LaCAM planning time limit per instance, s (default {AlgoConfig.lacam_time})")
    ap.add_argument("--seed", type=int, default=0, help="algorithm seed (default 0)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                    help="local worker processes (default: 2, or 1 on a one-core machine)")
    ap.add_argument("--device", default=None, help="torch device of the policy (default: cuda if available, else cpu)")
    ap.add_argument("--ray", dest="ray_address", metavar="ADDRESS", help="run on a Ray cluster (e.g. auto); needs ray")
    ap.add_argument("--limit-per-cell", type=int, help="at most K instances per (set, agent count), for quick runs")
    ap.add_argument("--batch-size", type=int, default=AlgoConfig.batch_size, help="episodes per U-Net pass (default 16)")
    ap.add_argument("--precision", choices=("bf16", "fp32"), default=AlgoConfig.precision,
                    help="U-Net arithmetic: bf16 autocast (default; 2-3x faster on CPUs with AMX) or fp32")
    ap.add_argument("--action-mode", choices=ACTION_MODES, default=None,
                    help="learned policy: sample from the softmax or take the most likely action "
                         "(default: railgun-shield the shield's default, railgun sample)")
    ap.add_argument("--temperature", type=float, default=None,
                    help="softmax temperature of the learned policy (default: the policy's)")
    ap.add_argument("--no-swap", dest="swap", action="store_false",
                    help="railgun-shield without lacam3's corridor swap rule in PIBT")
    ap.add_argument("--patience", type=int, default=None,
                    help="railgun-shield: steps without progress before an agent follows distance preferences "
                         "(0: never; default: the shield's)")
    ap.add_argument("--distance-weight", type=float, default=None,
                    help="railgun-shield: bias of the preferences toward moves that lower the distance to the goal "
                         "(probabilities times exp(-w * change); 0: off; default: the shield's)")
    ap.add_argument("--swap-pause", type=int, default=None,
                    help="railgun-shield: steps an agent going back and forth plans without the swap rule "
                         "(0: never; default: the shield's)")
    ap.add_argument("--no-step-aside", dest="step_aside", action="store_const", const=False, default=None,
                    help="railgun-shield without the step-aside rule (pushed agents keep the policy's order)")
    ap.add_argument("--symmetries", type=int, choices=SYMMETRY_ENSEMBLES, default=1,
                    help="learned policy: average its log-probabilities over this many symmetries of the square "
                         "(a test-time ensemble; 1: off, the default)")
    ap.add_argument("--chunk", type=int, default=32, help="instances per learned work unit (default 32)")
    ap.add_argument("--published", type=Path, default=None,
                    help="published results folder (default: the published/ folder next to the suite, if any)")
    ap.add_argument("--no-published", action="store_true", help="compare own algorithms only")
    ap.add_argument("--no-report", action="store_true", help="only write results.jsonl")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    """Run ``railgun eval`` with parsed ``args``; returns the exit status."""
    from . import report
    from .published import find_published_root

    try:
        algos = check_algorithms(args.algos.split(","))
        config = AlgoConfig(checkpoint=args.checkpoint, lacam_time=args.lacam_time, seed=args.seed,
                            batch_size=args.batch_size, precision=args.precision, device=args.device,
                            action_mode=args.action_mode, temperature=args.temperature, patience=args.patience,
                            swap=args.swap, ppo_model=args.ppo_model, symmetries=args.symmetries,
                            distance_weight=args.distance_weight, swap_pause=args.swap_pause,
                            step_aside=args.step_aside)
        t0 = time.perf_counter()
        info = evaluate(args.suite, algos, args.mode, args.out, config, workers=args.workers,
                        ray_address=args.ray_address, limit_per_cell=args.limit_per_cell, chunk=args.chunk,
                        progress=not args.no_progress)
    except (SuiteError, AlgorithmError, RayUnavailableError, SettingsMismatchError) as exc:
        print(f"railgun eval: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    for note in info["notes"]:
        print(f"railgun eval: note: {note}", file=sys.stderr)
    print(f"railgun eval: {info['written']} new run(s), {info['skipped']} already in {Path(args.out) / RESULTS_FILE}; "
          f"{wall:.1f} s", file=sys.stderr)
    if args.no_report:
        return 0
    published = None
    if not args.no_published:
        published = args.published or find_published_root(args.suite[0])
    report.write_report(args.out, published=published, notes=info["notes"])
    print(f"railgun eval: report in {args.out} (summary.md, scores.json, *.png)", file=sys.stderr)
    return 0
