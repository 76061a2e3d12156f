"""Command lines of the shared runner: ``railgun eval`` (suites, then the report) and ``railgun solve``
(instance files, optional paths files). The algorithm settings are the flags of `AlgoConfig` and its
`ShieldConfig` / `SamplingConfig` (`railgun_policy.settings.add_arguments`)."""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from railgun_env.instance import InstanceError

from ..errors import positive_int
from ..settings import SettingsError, add_arguments, from_arguments
from .algorithms import ALGORITHMS, NEEDS_POLICY, AlgoConfig, AlgorithmError, check_algorithms
from .results import RESULTS_FILE
from .runner import RayUnavailableError, SettingsMismatchError, evaluate, solve
from .suite import SuiteError

EVAL_DESCRIPTION = """Evaluate algorithms on POGEMA-style suites under POGEMA's episode rules: one JSON line per run in
OUT/results.jsonl (resumable), then the report (summary.md, scores.json, plots).

A suite is a root folder holding mapf/ and lmapf/ (e.g. ../shared/pogema; --mode picks one), one of those
folders, or single .jsonl / .jsonl.gz files. Work runs in a local process pool (--workers) or on a Ray
cluster (--ray ADDRESS, needs pip install ray)."""


def add_eval_arguments(ap: argparse.ArgumentParser) -> None:
    """Options of ``railgun eval``."""
    ap.add_argument("--suite", nargs="+", required=True, metavar="PATH",
                    help="suite root (e.g. ../shared/pogema), its mapf/ or lmapf/ folder, or instance files")
    ap.add_argument("--algos", default="railgun-shield,pibt,lacam",
                    help=f"comma-separated, from {','.join(ALGORITHMS)} (default railgun-shield,pibt,lacam)")
    ap.add_argument("--mode", choices=("mapf", "lmapf"), default="mapf", help="MAPF or lifelong MAPF sets (default mapf)")
    ap.add_argument("--out", type=Path, required=True, help="output folder (results.jsonl, summary.md, scores.json, *.png)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                    help="local worker processes (default: 2, or 1 on a one-core machine)")
    ap.add_argument("--ray", dest="ray_address", metavar="ADDRESS", help="run on a Ray cluster (e.g. auto); needs ray")
    ap.add_argument("--limit-per-cell", type=positive_int, help="at most K instances per (set, agent count), for quick runs")
    ap.add_argument("--chunk", type=positive_int, default=32, help="instances per learned work unit (default 32)")
    ap.add_argument("--published", type=Path, default=None,
                    help="published results folder (default: the published/ folder next to the suite, if any)")
    ap.add_argument("--no-published", action="store_true", help="compare own algorithms only")
    ap.add_argument("--no-report", action="store_true", help="only write results.jsonl")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    group = ap.add_argument_group("algorithm settings")
    add_arguments(group, AlgoConfig)
    group.add_argument("--weights", dest="checkpoint", default=None,
                       help="the same as --checkpoint (as in railgun solve), e.g. OUT/best of railgun train")


def eval_main(args: argparse.Namespace) -> int:
    """Run ``railgun eval`` with parsed ``args``; returns the exit status."""
    from . import report
    from .published import PublishedFormatError, choose_published, remember_published

    try:
        algos = check_algorithms(args.algos.split(","))
        config = from_arguments(AlgoConfig, args)
        published = choose_published(args.suite[0], args.published, args.no_published)  # a bad one: before the runs
        t0 = time.perf_counter()
        info = evaluate(args.suite, algos, args.mode, args.out, config, workers=args.workers,
                        ray_address=args.ray_address, limit_per_cell=args.limit_per_cell, chunk=args.chunk,
                        progress=not args.no_progress)
    except (SuiteError, AlgorithmError, SettingsError, RayUnavailableError, SettingsMismatchError,
            PublishedFormatError) as exc:
        print(f"railgun eval: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    for note in info["notes"]:
        print(f"railgun eval: note: {note}", file=sys.stderr)
    print(f"railgun eval: {info['written']} new run(s), {info['skipped']} already in {Path(args.out) / RESULTS_FILE}; "
          f"{wall:.1f} s", file=sys.stderr)
    remember_published(args.out, published)  # railgun report --results OUT compares with the same
    if args.no_report:
        return 0
    report.write_report(args.out, published=published, notes=info["notes"])
    print(f"railgun eval: report in {args.out} (summary.md, scores.json, *.png)", file=sys.stderr)
    return 0


def add_solve_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``railgun solve``."""
    src = p.add_argument_group("instances (either --instances, or --map with --scen)")
    src.add_argument("--instances", type=Path, help="POGEMA-style JSONL(.gz); maps.json is looked up beside/above it")
    src.add_argument("--maps", type=Path, help="maps.json to use instead of the one found beside --instances")
    src.add_argument("--map", type=Path, help="MovingAI .map file (with --scen)")
    src.add_argument("--scen", type=Path, help="MovingAI .scen file (with --map)")
    src.add_argument("-N", "--num-agents", nargs="+", metavar="N",
                     help="agents taken from --scen (default: all rows); several (-N 10 20 30 or -N 10,20,30): one "
                          "instance per count, the first N rows each (an agent-count sweep)")
    p.add_argument("--algo", choices=ALGORITHMS, default="lacam")
    p.add_argument("--max-episode-steps", type=positive_int, help="episode length (default: the instance's, else 1024)")
    p.add_argument("--out", type=Path, required=True, help="results JSONL (appended; runs already in it are skipped)")
    p.add_argument("--paths", type=Path, help="folder for one Kei18 result.txt per instance (<map>-<agents>-<seed>.txt)")
    p.add_argument("--svg", type=Path, help="folder for one SVG animation per instance with paths (<map>-<agents>-<seed>.svg)")
    p.add_argument("--model", "--weights", dest="model", default=None,
                   help="railgun-shield / railgun / railgun-lacam / railgun-lns: checkpoint folder (as --checkpoint); "
                        "ppo-decentralized: SB3 zip "
                        "(as --ppo-model; PPO.load unpickles it, so a crafted zip can run code: load only files you "
                        "trust)")
    p.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    p.add_argument("--limit", type=positive_int, help="only the first LIMIT instances")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_arguments(p.add_argument_group("algorithm settings"), AlgoConfig, defaults={"lacam_time": 1.0})


def agent_counts(values: list[str] | None) -> list[int | None]:
    """``-N`` values (``["10", "20,30"]``) as agent counts ``[10, 20, 30]``; ``[None]`` (all rows) when not given.
    `SystemExit` naming a value that is not an integer or a repeated count (`read_scen` checks the range)."""
    if not values:
        return [None]
    out: list[int | None] = []
    for part in ",".join(values).split(","):
        part = part.strip()
        if not part:
            continue
        if not part.lstrip("-").isdigit():
            raise SystemExit(f"railgun solve: -N takes integer agent counts, got {part!r}")
        if int(part) in out:
            raise SystemExit(f"railgun solve: -N {part} is given twice")
        out.append(int(part))
    return out or [None]


def solve_main(args: argparse.Namespace) -> int:
    """Run ``railgun solve`` with parsed ``args``; returns the exit status (bad input: `SystemExit` with the reason)."""
    from railgun_env import iter_pogema_instances, read_scen

    if args.instances is not None:
        if args.map is not None or args.scen is not None:
            raise SystemExit("railgun solve: give either --instances or --map/--scen, not both")
        if args.num_agents:
            raise SystemExit("railgun solve: -N goes with --scen (an --instances file fixes its agent counts)")
        instances = list(iter_pogema_instances(args.instances, args.maps))
    elif args.scen is not None:
        instances = [read_scen(args.scen, grid=args.map, num_agents=n) for n in agent_counts(args.num_agents)]
    else:
        raise SystemExit("railgun solve: give --instances FILE or --map X.map --scen X.scen")
    if args.limit is not None:
        instances = instances[: args.limit]
    model = {}
    if args.model is not None:
        model = {"checkpoint": args.model} if args.algo in NEEDS_POLICY else {"ppo_model": args.model}
    with tempfile.TemporaryDirectory() as tmp:
        paths_dir = args.paths if args.paths is not None or args.svg is None else Path(tmp)
        try:
            config = from_arguments(AlgoConfig, args, **model)
            info = solve(instances, args.out, args.algo, config, max_episode_steps=args.max_episode_steps,
                         paths_dir=paths_dir, workers=args.workers, progress=not args.no_progress)
        except (InstanceError, AlgorithmError, SettingsError, SettingsMismatchError) as exc:
            raise SystemExit(f"railgun solve: {exc}") from exc
        n = info["written"]
        print(f"railgun solve: {n} new result line(s) in {args.out} ({info['instances'] - n} already there)", file=sys.stderr)
        if args.svg is not None:
            k = write_svgs(instances, paths_dir, args.svg)
            print(f"railgun solve: {k} SVG animation(s) in {args.svg}", file=sys.stderr)
    return 0


def write_svgs(instances, paths_dir: Path, svg_dir: Path) -> int:
    """An SVG animation in ``svg_dir`` for each instance whose paths file in ``paths_dir`` holds paths and has no
    SVG yet (named as the paths file, ``.svg``); returns how many were written."""
    from railgun_env import svg_animation

    from ..planners.io import path_file, read_result_txt

    svg_dir.mkdir(parents=True, exist_ok=True)
    written = 0
    for inst in instances:
        src = path_file(paths_dir, inst)
        dst = svg_dir / Path(src.name).with_suffix(".svg")
        if not src.exists() or dst.exists():
            continue
        _, paths = read_result_txt(src)
        if paths is None:  # no solution found: nothing to animate
            continue
        svg_animation(inst.grid, paths, inst.goals, path=dst)
        written += 1
    return written
