"""The shared runner of ``railgun eval`` and ``railgun solve``: every missing (instance x algorithm) run, in work
units on a local process pool or a Ray cluster, appended to one results file (`results.ResultsWriter`).

- `run`: instances x algorithms into a results file; resumable (a run already in the file, same algorithm,
  mode and instance, is skipped; lines are appended whole, so an interrupted run loses at most the runs in
  flight); refuses to mix runs made with other settings (`check_settings`).
- `evaluate` (``railgun eval``): the instances of a suite (`suite.discover_suite`) through `run`, into
  ``OUT/results.jsonl``.
- `solve` (``railgun solve``): instance files through `run` under MAPF rules, and optionally one Kei18
  ``result.txt`` per instance with its paths (`railgun_policy.planners.io`).

Work units: one instance for the classical algorithms, a chunk of up to ``chunk`` instances of one padded map
size for the learned ones (their U-Net passes are batched, see `algorithms.run_learned`).
"""

from __future__ import annotations

import dataclasses
import itertools
import sys
import warnings
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from railgun_env import Instance
from railgun_env.instance import InstanceError

from ..policy import padded_shape
from ..workers import worker_pool
from .algorithms import (
    GUIDED,
    LEARNED,
    MAPF_ONLY,
    NEEDS_POLICY,
    AlgoConfig,
    check_algorithms,
    on_target_of,
    run_classical,
    run_guided,
    run_learned,
)
from .results import RESULTS_FILE, ResultsWriter, read_results, run_key
from .suite import discover_suite, load_suite


DEFAULT_EPISODE_STEPS = 1024
"""``railgun solve``'s episode length for instances that carry none (MovingAI scenarios) when none is given."""


class SettingsMismatchError(ValueError):
    """The results file holds runs of an algorithm made with other settings (checkpoint, seed, LaCAM time)."""


class RayUnavailableError(RuntimeError):
    """``--ray`` was given but Ray is not installed."""


def _import_ray():
    try:
        import ray
    except ImportError:
        raise RayUnavailableError("--ray needs Ray (pip install 'ray[default]'); or run locally with --workers N") from None
    return ray


def check_settings(existing: list[dict], algorithms: list[str], config: AlgoConfig, mode: str = "mapf") -> None:
    """`SettingsMismatchError` if a record of one of ``algorithms`` in ``mode`` was made with other
    `AlgoConfig.run_settings` (settings may differ by mode: lifelong runs have their own defaults; records taken
    over from the other mode are not compared). Records of the older ``railgun solve`` schema
    (`results.normalize_record`) stored only some settings: only those are compared."""
    for algo in algorithms:
        want = config.run_settings(algo, mode)
        for r in existing:
            if r.get("algorithm") != algo or r.get("mode", mode) != mode or "reused_from_mode" in r:
                continue
            legacy = "legacy_schema" in r
            diff = {k: r.get(k) for k, v in want.items() if r.get(k) != v and not (legacy and k not in r)}
            if diff:
                raise SettingsMismatchError(
                    f"the output already has {algo} runs made with {diff}, this run uses "
                    f"{ {k: want[k] for k in diff} }; pick another output or the same settings")
            break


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
    """One work unit: ``algorithm`` on ``instances`` (one instance unless learned); ``paths_dir``: the folder
    for one ``result.txt`` per instance (None: none)."""

    algorithm: str
    mode: str
    instances: list[Instance]
    paths_dir: Path | None = None


def plan_units(instances: list[Instance], algorithms: list[str], mode: str, done: set[tuple], chunk: int,
               multiple: int = 16, paths_dir: Path | None = None) -> tuple[list[Unit], list[str]]:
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
                    units.append(Unit(algo, mode, group[i: i + chunk], paths_dir))
        else:
            units.extend(Unit(algo, mode, [inst], paths_dir) for inst in todo)
    return units, notes


_WORKER: dict = {}


def _init_worker(config: AlgoConfig, need_policy: bool, warm: bool = True) -> None:
    """Per-process set-up: one thread each for numba and torch, the policy loaded once, and (``warm``) everything
    compiled before the first timed run: no ``runtime`` and no LaCAM time limit includes compilation."""
    import numba

    from ..planners.warmup import warm_up, warm_up_instance

    numba.set_num_threads(1)
    _WORKER["config"] = config
    if warm:
        warm_up()
    if need_policy:
        import torch

        torch.set_num_threads(1)
        from .algorithms import load_policy

        _WORKER["policy"] = load_policy(config.checkpoint, config.device, config.precision, config.symmetries)
        if warm:
            for algo in LEARNED:  # the feature kernels, the shield's and the U-Net's first passes
                run_learned([warm_up_instance()], _WORKER["policy"], algo, "mapf", config)


def _paths_writer(unit: Unit, config: AlgoConfig):
    if unit.paths_dir is None:
        return None
    from ..planners.io import path_file, write_result_txt

    def write(instance: Instance, rec: dict, paths) -> None:
        write_result_txt(path_file(unit.paths_dir, instance), instance, paths, solver=rec["algorithm"],
                         solved=rec.get("status") == "solved",
                         extra={"soc": rec.get("solution_soc", rec.get("SoC")),
                                "makespan": rec.get("solution_makespan", rec.get("makespan")),
                                "comp_time": round(rec["runtime"] * 1000, 3), "seed": config.seed})

    return write


def run_unit(unit: Unit) -> list[dict]:
    """Run one unit in this process (after `_init_worker`); the records carry the run settings."""
    config: AlgoConfig = _WORKER["config"]
    hook = _paths_writer(unit, config)
    if unit.algorithm in LEARNED:
        recs = run_learned(unit.instances, _WORKER["policy"], unit.algorithm, unit.mode, config, hook)
    elif unit.algorithm in GUIDED:
        recs = [run_guided(inst, unit.algorithm, unit.mode, config, _WORKER["policy"], hook) for inst in unit.instances]
    else:
        recs = [run_classical(inst, unit.algorithm, unit.mode, config, hook) for inst in unit.instances]
    settings = config.run_settings(unit.algorithm, unit.mode)
    for r in recs:
        r.update(settings)
    return recs


def _ray_unit(config: AlgoConfig, need_policy: bool, warm: bool, unit: Unit) -> list[dict]:
    if _WORKER.get("config") != config:
        _init_worker(config, need_policy, warm)
    return run_unit(unit)


def execute(units: list[Unit], config: AlgoConfig, workers: int = 1, ray_address: str | None = None,
            warm: bool = True) -> Iterator[list[dict]]:
    """Run ``units``; yields each unit's records as soon as it is done (any order)."""
    need_policy = any(u.algorithm in NEEDS_POLICY for u in units)
    if ray_address is not None:
        ray = _import_ray()
        ray.init(address=ray_address, ignore_reinit_error=True)
        remote = ray.remote(num_cpus=1)(_ray_unit)
        pending = [remote.remote(config, need_policy, warm, u) for u in units]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
        return
    if workers <= 1:
        _init_worker(config, need_policy, warm)
        for u in units:
            yield run_unit(u)
        return
    with worker_pool(workers, _init_worker, (config, need_policy, warm)) as pool:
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


def validate_instances(instances: list[Instance], require_distinct_goals: bool | None = None) -> None:
    """Check every instance before anything runs; an `InstanceError` names the first bad one by where it was
    read (``file:line``) and its identity. Goals must be distinct under MAPF rules (default: unless lifelong)."""
    for inst in instances:
        distinct = on_target_of(inst) != "restart" if require_distinct_goals is None else require_distinct_goals
        try:
            inst.validate(require_distinct_goals=distinct)
        except InstanceError as exc:
            where = f"{inst.source}: " if inst.source else ""
            raise InstanceError(f"{where}instance {inst.map_name!r} with {inst.num_agents} agents, seed {inst.seed}: "
                                f"{exc}") from exc


def drop_duplicates(instances: list[Instance]) -> list[Instance]:
    """``instances`` without repeats of an identity ``(set, map_name, num_agents, seed)`` (a results file holds one
    run per identity and algorithm); repeats are dropped with one `RuntimeWarning`."""
    first: dict[tuple, Instance] = {}
    out, repeats = [], []
    for inst in instances:
        key = (inst.set_name, inst.map_name, inst.num_agents, int(inst.seed))
        if key in first:
            repeats.append((inst, first[key]))
        else:
            first[key] = inst
            out.append(inst)
    if repeats:
        inst, orig = repeats[0]
        where = f"{inst.source}: " if inst.source else ""
        more = f" ({len(repeats)} duplicate instance(s) in all)" if len(repeats) > 1 else ""
        warnings.warn(f"{where}duplicate of instance {inst.map_name!r} with {inst.num_agents} agents, seed {inst.seed}"
                      f"{' (' + orig.source + ')' if orig.source else ''}; run once{more}", RuntimeWarning, stacklevel=3)
    return out


def run(instances: list[Instance], algorithms: Iterable[str], mode: str, results: str | Path,
        config: AlgoConfig | None = None, workers: int = 1, ray_address: str | None = None, chunk: int = 32,
        progress: bool = True, paths_dir: str | Path | None = None, warm: bool = True,
        desc: str = "railgun") -> dict:
    """Run every missing (instance x algorithm) into the results file ``results`` (see the module docstring).
    Runs of an algorithm already in the file with other settings (`check_settings`: checkpoint, LaCAM time,
    seed, shield, ...) are refused, also when nothing is left to do, so a run is never taken for one made with
    other settings. Returns ``{"written", "skipped", "reused", "notes", "instances"}``: new records (reused ones included),
    records already there, records taken over from mapf-mode runs (`reuse_mapf_runs`), notes, instances."""
    config = config or AlgoConfig()
    if config.checkpoint is None and mode == "lmapf":  # lifelong runs default to the shipped lifelong model
        from ..policy import shipped_checkpoint

        config = dataclasses.replace(config, checkpoint=shipped_checkpoint(mode))
    algos = check_algorithms(algorithms)
    instances = drop_duplicates(instances)
    if ray_address is not None:
        _import_ray()
    path = Path(results)
    existing = read_results(path)
    check_settings(existing, algos, config, mode)
    done = {run_key(r) for r in existing}
    reused = reuse_mapf_runs(existing, instances, algos, mode, done)
    done |= {run_key(r) for r in reused}
    multiple = 16
    if any(a in NEEDS_POLICY for a in algos):
        from .algorithms import load_policy

        # on the CPU here (a CUDA context must not be created before the workers fork); fails early on a bad checkpoint
        multiple = load_policy(config.checkpoint, "cpu").model.config.multiple
    if paths_dir is not None:
        paths_dir = Path(paths_dir)
        paths_dir.mkdir(parents=True, exist_ok=True)
    units, notes = plan_units(instances, algos, mode, done, chunk, multiple, paths_dir)
    total = sum(len(u.instances) for u in units)
    bar = None
    if progress and total:
        from tqdm import tqdm

        bar = tqdm(total=total, desc=f"{desc} {mode}", unit="run", file=sys.stderr)
    with ResultsWriter(path) as writer:
        if reused:
            writer.write(reused)
        if units:
            for recs in execute(units, config, workers, ray_address, warm):
                writer.write(recs)
                if bar is not None:
                    bar.update(len(recs))
    if bar is not None:
        bar.close()
    if reused:
        notes.append(f"{len(reused)} run(s) with MAPF rules taken over from this folder's mapf-mode results (same episodes)")
    return {"written": writer.written, "skipped": len(existing), "reused": len(reused), "notes": notes,
            "instances": len(instances)}


def evaluate(suite: list[str | Path], algorithms: Iterable[str], mode: str, out_dir: str | Path,
             config: AlgoConfig | None = None, workers: int = 1, ray_address: str | None = None,
             limit_per_cell: int | None = None, chunk: int = 32, progress: bool = True) -> dict:
    """``railgun eval``: every missing (instance x algorithm) of ``suite`` into ``out_dir/results.jsonl``
    (`run`; at most ``limit_per_cell`` instances per set and agent count)."""
    check_algorithms(algorithms)
    if ray_address is not None:
        _import_ray()
    instances = load_suite(discover_suite(suite, mode), limit_per_cell)
    validate_instances(instances)  # the whole suite, before the first run
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return run(instances, algorithms, mode, out_dir / RESULTS_FILE, config, workers, ray_address, chunk, progress,
               desc="railgun eval")


def solve(instances: list[Instance], out: str | Path, algorithm: str = "lacam", config: AlgoConfig | None = None,
          max_episode_steps: int | None = None, paths_dir: str | Path | None = None, workers: int = 1,
          progress: bool = True) -> dict:
    """``railgun solve``: ``algorithm`` on every instance not yet in the results file ``out``, under MAPF rules
    (goal sequences are dropped), episodes of ``max_episode_steps`` (default: the instance's, else
    `DEFAULT_EPISODE_STEPS`); ``paths_dir``: one ``result.txt`` per instance there. All instances are
    validated first (`InstanceError` naming the first bad one; nothing is run then). Returns `run`'s dict."""
    check_algorithms([algorithm])
    validate_instances(instances, require_distinct_goals=True)
    for inst in instances:
        inst.goal_sequences = None
        inst.max_episode_steps = int(max_episode_steps or inst.max_episode_steps or DEFAULT_EPISODE_STEPS)
    return run(instances, [algorithm], "mapf", out, config, workers, chunk=32, progress=progress, paths_dir=paths_dir,
               warm=True, desc=f"railgun solve {algorithm}")
