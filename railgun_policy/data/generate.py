"""Generate an expert dataset: maps and scenarios from a preset, solved by LaCAM*, stored as shards.

Work is split by map: shard ``map-00042.npz`` holds every scenario of map 42. Maps and scenarios are
derived from ``(seed, map index, agent count, scenario index)``; the solutions too when the preset's
expert budget is a node count (`DatasetPreset.deterministic`; with a time budget they depend on the
machine's speed). A run is resumable because finished shards on disk are skipped (each is written
atomically), and the manifest is written last. Local process pool by default; Ray (optional extra) with ``ray_address``.
"""

from __future__ import annotations

import itertools
import json
import os
import sys
import time
import warnings
from concurrent.futures import as_completed
from pathlib import Path
from typing import Callable

import numpy as np

from railgun_env.generators import city_grid, maze_grid, random_grid, rooms_grid, sample_starts_goals, warehouse_grid
from railgun_env.grid import Grid
from railgun_env.instance import Instance, atomic_write_text

from ..workers import worker_pool
from .presets import PRESETS, DatasetPreset
from .shards import Shard, ShardError, Trajectory

SETTINGS_FILE = "settings.json"
MANIFEST_FILE = "manifest.json"
DAGGER_FORMAT = "railgun-dagger-v1"
"""Format of an on-policy round's folder (`railgun_policy.data.dagger`)."""


class DatasetError(RuntimeError):
    """A dataset folder that does not match the requested settings, or is incomplete."""


def shard_name(map_index: int) -> str:
    return f"map-{map_index:05d}.npz"


MAPS_FILE = "maps.json"


def map_sources(paths: list[str | Path], names: str | None = None) -> dict[str, Grid]:
    """The user's maps of ``railgun data generate --maps``: MovingAI ``.map`` (or POGEMA text) files, folders
    (their ``*.map`` files, recursively) and POGEMA-style ``maps.json`` files, by name (a file's stem, a
    ``maps.json`` key), in the order given (folders sorted). ``names``: comma-separated shell patterns
    (``validation-mazes-*``) that keep only the maps whose names match one. Raises `DatasetError` for a missing
    path, a folder without maps, two maps of one name or no map left."""
    import fnmatch

    from railgun_env import load_map, load_maps

    found: dict[str, Grid] = {}

    def add(name: str, grid: Grid, origin: Path) -> None:
        if name in found:
            raise DatasetError(f"two maps are named {name!r} (the second from {origin}); rename one")
        found[name] = Grid(grid.obstacles, name=name)

    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise DatasetError(f"--maps: {path} not found")
        try:
            if path.is_dir():
                files = sorted(path.rglob("*.map"))
                if not files:
                    raise DatasetError(f"--maps: folder {path} holds no .map files")
                for f in files:
                    add(f.stem, load_map(f), f)
            elif path.name.endswith((".json", ".json.gz")):
                for name, grid in load_maps(path).items():
                    add(name, grid, path)
            else:
                add(path.stem, load_map(path), path)
        except ValueError as exc:
            if isinstance(exc, DatasetError):
                raise
            raise DatasetError(f"--maps: {path}: {exc}") from exc
    if names:
        patterns = [p.strip() for p in names.split(",") if p.strip()]
        found = {k: v for k, v in found.items() if any(fnmatch.fnmatchcase(k, p) for p in patterns)}
    if not found:
        raise DatasetError(f"--maps: no map{' matches --map-names ' + names if names else ''} in {', '.join(map(str, paths))}")
    return found


def maps_json_text(grids: dict[str, Grid]) -> str:
    """The ``maps.json`` text of ``grids`` (POGEMA layout ``{name: [row, ...]}``, '#' obstacles)."""
    return json.dumps({name: g.to_string().split("\n") for name, g in grids.items()}, indent=0) + "\n"


def preset_for_maps(base: DatasetPreset, grids: dict[str, Grid], **overrides) -> DatasetPreset:
    """``base``'s recipe (scenarios, expert budget) on the user's ``grids`` (`map_sources`)."""
    import hashlib

    from .presets import get_preset

    digest = hashlib.sha256(maps_json_text(grids).encode()).hexdigest()
    return get_preset(base.name, **{**overrides, "map_kind": "files", "num_maps": len(grids), "height": 0, "width": 0,
                                    "map_names": list(grids), "maps_digest": digest})


def check_maps_fit(preset: DatasetPreset, grids: dict[str, Grid]) -> None:
    """`DatasetError` naming the first map whose largest connected area cannot hold the preset's biggest scenario
    (distinct starts, distinct goals, no goal on its own start)."""
    most = max(n for n, _ in preset.scenarios)
    for name, grid in grids.items():
        labels = grid.components()
        sizes = np.bincount(labels[labels >= 0].ravel()) if (labels >= 0).any() else np.zeros(1, dtype=np.int64)
        if sizes.max() < most + 1:
            raise DatasetError(f"map {name!r} ({grid.height}x{grid.width}): its largest connected area has "
                               f"{int(sizes.max())} free cells, too few for {most} agents; lower --scenarios")


def map_for(preset: DatasetPreset, map_index: int, seed: int, root: str | Path | None = None) -> Grid:
    """The ``map_index``-th map of the preset: generated from ``(seed, map_index)`` (its kind, size and
    parameters drawn from them for a mixture), or for ``map_kind="files"``
    read from ``root/maps.json`` (the dataset folder's copy of the user's maps)."""
    if preset.map_kind == "files":
        if root is None:
            raise DatasetError("a dataset of given maps needs its folder to read its maps.json")
        return _dataset_maps(str(Path(root).resolve()))[preset.map_names[map_index]]
    rng, map_seed, kind = _map_draw(preset, map_index, seed)
    height, width = preset.height, preset.width
    if preset.size_range is not None:
        height, width = (int(v) for v in rng.integers(preset.size_range[0], preset.size_range[1] + 1, size=2))
    if kind == "maze":
        density = float(rng.uniform(*preset.wall_density))
        straight = float(rng.uniform(*preset.straightness))
        grid = maze_grid(height, width, wall_density=density, straightness=straight, seed=map_seed)
    elif kind == "random":
        grid = random_grid(height, width, density=float(rng.uniform(*preset.density)), seed=map_seed)
    elif kind == "rooms":
        low = int(rng.integers(2, 6))
        grid = rooms_grid(height, width, room_size=(low, low + int(rng.integers(1, 8))),
                          extra_doors=float(rng.uniform(0.0, 0.6)), seed=map_seed)
    elif kind == "city":
        low = int(rng.integers(3, 9))
        grid = city_grid(height, width, block_size=(low, low + int(rng.integers(1, 10))), street_width=(1, int(rng.integers(1, 4))),
                         building_fill=float(rng.uniform(0.5, 0.9)), open_blocks=float(rng.uniform(0.0, 0.2)), seed=map_seed)
    elif kind == "warehouse":
        grid = _warehouse_like(height, width, rng)
    else:
        raise ValueError(f"preset map_kind must be one of 'maze', 'random', 'rooms', 'city', 'warehouse', 'mix', "
                         f"'files', got {preset.map_kind!r}")
    return Grid(grid.obstacles, name=f"{preset.name}-map-{map_index:05d}")


def _map_draw(preset: DatasetPreset, map_index: int, seed: int) -> tuple[np.random.Generator, int, str]:
    """The map's random stream (after its seed and kind were drawn), its generator seed and its kind."""
    rng = np.random.default_rng([seed, map_index, 0])
    map_seed = int(rng.integers(2**31))
    kind = preset.map_kind
    if kind == "mix":
        kinds = [k for k, _ in preset.map_mix]
        weights = np.array([w for _, w in preset.map_mix], dtype=np.float64)
        kind = kinds[int(rng.choice(len(kinds), p=weights / weights.sum()))]
    return rng, map_seed, kind


def map_kind_of(preset: DatasetPreset, map_index: int, seed: int) -> str:
    """The generator kind of the preset's ``map_index``-th map (``"files"`` for given maps)."""
    return "files" if preset.map_kind == "files" else _map_draw(preset, map_index, seed)[2]


_MAPS_CACHE: dict[str, dict[str, Grid]] = {}


def _dataset_maps(root: str) -> dict[str, Grid]:
    from railgun_env import load_maps

    if root not in _MAPS_CACHE:
        path = Path(root) / MAPS_FILE
        if not path.exists():
            raise DatasetError(f"{root} has no {MAPS_FILE}: its maps were not copied (rerun railgun data generate --maps)")
        _MAPS_CACHE[root] = load_maps(path)
    return _MAPS_CACHE[root]


def _warehouse_like(height: int, width: int, rng: np.random.Generator) -> Grid:
    """A `warehouse_grid` with layout drawn from ``rng`` that fits in ``height x width`` (it may be smaller)."""
    margin, aisle, gap = int(rng.integers(1, 3)), int(rng.integers(1, 4)), int(rng.integers(1, 3))
    side = int(rng.integers(1, max(2, min(7, width // 5)) + 1))
    length = int(rng.integers(2, 11))
    shelf_rows = max(1, (height - 2 * margin + aisle) // (aisle + 1))
    shelves = max(1, (width - 2 * side + gap) // (length + gap))
    length = min(length, max(1, width - 2 * side))
    return warehouse_grid(shelf_rows=shelf_rows, shelves_per_row=shelves, shelf_length=length, shelf_gap=gap,
                          aisle_rows=aisle, margin_rows=margin, side_width=side)


def scenario_seeds(preset: DatasetPreset, map_index: int, seed: int, grid: Grid | None = None) -> list[tuple[int, int]]:
    """``(num_agents, instance_seed)`` of every scenario of a map, in storage order. With the preset's
    ``agent_densities`` the agent counts depend on the map (``grid``; built when not given)."""
    if preset.agent_densities:
        grid = map_for(preset, map_index, seed) if grid is None else grid
        labels = grid.components()
        usable = int(np.bincount(labels[labels >= 0]).max()) if (labels >= 0).any() else 0
        levels = [(max(2, min(preset.max_agents, round(f * usable), usable)), count, level)
                  for level, (f, count) in enumerate(preset.agent_densities)]
    else:
        levels = [(agents, count, agents) for agents, count in preset.scenarios]
    out = []
    for agents, count, key in levels:
        for k in range(count):
            s = np.random.SeedSequence([seed, map_index, key, k]).generate_state(1)[0]
            out.append((agents, int(s)))
    return out


def solve_instance(instance: Instance, preset: DatasetPreset, seed: int) -> Trajectory:
    """Run the expert (LaCAM*) on one instance and package the result (failures included).

    The search budget is a node limit (deterministic); the time limit only guards against slow machines.
    """
    from railgun_policy.planners import actions_from_moves, pogema_costs, validate_solution
    from railgun_policy.planners.lacam import plan as lacam_plan

    lower = instance.lower_bound_soc()
    sol = lacam_plan(instance, time_limit=preset.time_limit, seed=seed, node_limit=preset.node_limit,
                     **preset.expert_options)
    paths = sol.paths if sol.status == "solved" else None
    solved = paths is not None and paths.shape[0] - 1 <= preset.max_horizon
    if solved:
        validate_solution(instance, paths)
        actions = actions_from_moves(paths[:-1], paths[1:]).astype(np.uint8)
        soc = int(pogema_costs(paths, instance.goals).sum())
    else:
        actions = np.zeros((0, instance.num_agents), dtype=np.uint8)
        soc = -1
    return Trajectory(instance.starts.copy(), instance.goals.copy(), actions, solved, soc, lower, float(sol.runtime), seed)


def generate_shard(preset: DatasetPreset, map_index: int, seed: int, out_dir: str | Path, grid: Grid | None = None,
                   rival: str | None = None, rival_rollouts: int = 1) -> dict:
    """Build, solve and write the shard of one map (``grid``: that map, for given maps; ``rival``: a policy
    checkpoint whose shielded episodes compete with the teacher, ``rival_rollouts`` of them per MAPF instance:
    `railgun_policy.data.lifelong.lifelong_episodes`, `railgun_policy.data.expert_iteration.compete`); returns its
    statistics."""
    from railgun_policy.planners.warmup import warm_up

    warm_up()  # once per process: compiling must not eat the expert's time limit
    grid = grid if grid is not None else map_for(preset, map_index, seed, out_dir)
    scenarios = scenario_seeds(preset, map_index, seed, grid)
    if preset.mode == "lifelong":
        from .lifelong import lifelong_episodes, load_rival

        trajs, episodes = lifelong_episodes(preset, grid, map_kind_of(preset, map_index, seed), scenarios,
                                            None if rival is None else load_rival(rival))
    else:
        trajs, episodes = [], None
        policy = None
        if rival is not None:
            from .expert_iteration import compete
            from .lifelong import load_rival

            policy, episodes = load_rival(rival), []
        for agents, inst_seed in scenarios:
            starts, goals = sample_starts_goals(grid, agents, np.random.default_rng(inst_seed))
            inst = Instance(grid, starts, goals, name=grid.name, seed=inst_seed)
            traj = solve_instance(inst, preset, inst_seed)
            if policy is not None:
                traj, stats = compete(inst, traj, policy, rival_rollouts, preset.max_horizon)
                episodes.append(stats)
            trajs.append(traj)
    if episodes is not None:  # (written before the shard: a finished shard always has its statistics)
        atomic_write_text(episodes_file(out_dir, map_index), json.dumps({"map_index": map_index, "episodes": episodes}) + "\n")
    size = Shard(grid, trajs).save(Path(out_dir) / shard_name(map_index))
    return shard_stats(trajs, size)


def episodes_file(out_dir: str | Path, map_index: int) -> Path:
    """The statistics of the episodes of one map (a lifelong dataset's, a DAgger round's, a MAPF dataset's with a
    rival policy), written before its shard."""
    return Path(out_dir) / f"map-{map_index:05d}.json"


def shard_stats(trajs: list[Trajectory], size: int) -> dict:
    solved = [t for t in trajs if t.solved]
    return {
        "instances": len(trajs),
        "solved": len(solved),
        "samples": int(sum(t.horizon for t in solved)),
        "agent_samples": int(sum(t.horizon * t.num_agents for t in solved)),
        "soc": int(sum(t.soc for t in solved)),
        "lower_bound": int(sum(t.lower_bound for t in solved)),
        "solve_time": float(sum(t.solve_time for t in trajs)),
        "bytes": int(size),
    }


def shard_is_done(path: Path, preset: DatasetPreset, map_index: int, seed: int) -> bool:
    """Whether ``path`` holds the finished shard of map ``map_index``: it loads (`Shard.load` checks its
    arrays and paths) and has that map and those scenarios. A damaged or foreign file is deleted, with a
    warning, so that the shard is made again."""
    if not path.exists():
        return False
    try:
        shard = Shard.load(path)
    except ShardError as exc:
        problem = str(exc)
    else:
        expected = scenario_seeds(preset, map_index, seed)
        # (a lifelong scenario is stored as one trajectory per labelled state, all with the scenario's seed)
        found = [key for key, _ in itertools.groupby((t.num_agents, t.seed) for t in shard.trajectories)]
        if found != expected:
            problem = f"{path}: holds scenarios {found[:3]}..., expected {expected[:3]}..."
        elif not np.array_equal(shard.grid.obstacles, map_for(preset, map_index, seed, path.parent).obstacles):
            problem = f"{path}: holds another map than map {map_index} of this dataset"
        else:
            return True
    warnings.warn(f"{problem}; making this shard again", RuntimeWarning, stacklevel=3)
    path.unlink()
    return False


def _comparable(settings: dict) -> dict:
    """Settings without the preset's description (words about the recipe, not part of it)."""
    if not isinstance(settings.get("preset"), dict):  # a DAgger round's settings name no generation preset
        return settings
    return {**settings, "preset": {k: v for k, v in settings["preset"].items() if k != "description"}}


def _check_settings(out: Path, settings: dict) -> None:
    path = out / SETTINGS_FILE
    if path.exists():
        old = json.loads(path.read_text())
        if isinstance(old.get("preset"), dict):  # fields added to the preset since: their defaults
            old = {**old, "preset": DatasetPreset.from_json(old["preset"]).to_json()}
        if _comparable(old) != _comparable(settings):
            raise DatasetError(
                f"{out} already holds a dataset made with other settings ({path}); use another --out or delete it"
            )
    else:
        atomic_write_text(path, json.dumps(settings, indent=2) + "\n")


def generate_dataset(
    preset: DatasetPreset,
    out_dir: str | Path,
    seed: int = 0,
    workers: int = 1,
    ray_address: str | None = None,
    progress: bool = True,
    on_shard: Callable[[int], None] | None = None,
    grids: dict[str, Grid] | None = None,
    rival: str | None = None,
    rival_rollouts: int = 1,
) -> dict:
    """Generate (or finish generating) a dataset into ``out_dir``; returns the manifest.

    ``rival``: a policy checkpoint folder (``"shipped"``: the packaged weights) whose shielded episodes compete
    with the teacher for the labels (recorded with its SHA-256 in ``settings.json``): one per lifelong scenario,
    ``rival_rollouts`` per MAPF instance (expert iteration, `railgun_policy.data.expert_iteration`).
    ``grids``: the user's maps for a ``map_kind="files"`` preset (`map_sources`, `preset_for_maps`); they are
    copied to ``out_dir/maps.json``. Shards already on disk are kept; the manifest (counts, solver settings,
    statistics) is written once every shard exists. ``on_shard`` is called with the map index of each shard this
    run finishes, once its file is on disk (in completion order), e.g. to report progress or to stop the run there.
    """
    from tqdm.auto import tqdm

    if isinstance(rival_rollouts, bool) or not isinstance(rival_rollouts, int) or rival_rollouts < 1:
        raise DatasetError(f"rival_rollouts must be an integer >= 1, got {rival_rollouts!r}")
    if rival_rollouts != 1 and (rival is None or preset.mode == "lifelong"):
        raise DatasetError("--rival-rollouts K needs --rival and a MAPF preset (a lifelong scenario has one rival "
                           "episode)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if preset.mode == "lifelong":
        from dataclasses import asdict

        expert = {"algo": preset.teacher_algo, "options": asdict(preset.teacher()), "deterministic": preset.deterministic}
    else:
        expert = {"algo": "lacam*", "node_limit": preset.node_limit, "options": preset.expert_options,
                  "time_limit": preset.time_limit, "deterministic": preset.deterministic}
    settings = {"format": "railgun-dataset-v1", "preset": preset.to_json(), "seed": seed, "expert": expert}
    if rival is not None:
        from railgun_env.files import file_sha256

        from ..policy import checkpoint_folder, checkpoint_label

        folder = checkpoint_folder(rival).resolve()
        digest = file_sha256(folder / "model.safetensors")
        if digest is None:
            raise DatasetError(f"--rival {rival}: no model.safetensors in {folder}")
        rival = checkpoint_label(rival)
        settings["rival"] = {"path": rival, "sha256": digest}
        if preset.mode != "lifelong":
            settings["rival"]["rollouts"] = rival_rollouts
    if preset.map_kind == "files":
        if grids is None or list(grids) != list(preset.map_names):
            raise DatasetError("a preset of given maps needs those maps (grids=map_sources(...)) in its order")
        check_maps_fit(preset, grids)
    _check_settings(out, settings)
    if preset.map_kind == "files" and not (out / MAPS_FILE).exists():
        atomic_write_text(out / MAPS_FILE, maps_json_text(grids))
    for stale in out.glob(".map-*.tmp"):  # temporary files of a killed run
        stale.unlink()
    todo = [m for m in range(preset.num_maps) if not shard_is_done(out / shard_name(m), preset, m, seed)]
    t0 = time.perf_counter()
    bar = tqdm(total=preset.num_instances, initial=(preset.num_maps - len(todo)) * preset.instances_per_map,
               unit="inst", desc=f"data {preset.name}", disable=not progress)

    def finished(map_index: int) -> None:
        bar.update(preset.instances_per_map)
        if on_shard is not None:
            on_shard(map_index)

    try:
        grid_of = (lambda m: grids[preset.map_names[m]]) if preset.map_kind == "files" else (lambda m: None)
        if ray_address is not None:
            _run_ray(preset, todo, seed, out, ray_address, finished, grid_of, rival, rival_rollouts)
        elif workers <= 1:
            for m in todo:
                generate_shard(preset, m, seed, out, grid_of(m), rival, rival_rollouts)
                finished(m)
        else:
            with worker_pool(workers) as pool:
                futures = {pool.submit(generate_shard, preset, m, seed, out, grid_of(m), rival, rival_rollouts): m for m in todo}
                for f in as_completed(futures):
                    f.result()
                    finished(futures[f])
    finally:
        bar.close()
    return write_manifest(out, preset, settings, elapsed=time.perf_counter() - t0)


def _run_ray(preset: DatasetPreset, todo: list[int], seed: int, out: Path, address: str,
             finished: Callable[[int], None], grid_of, rival: str | None = None, rival_rollouts: int = 1) -> None:
    try:
        import ray
    except ImportError as exc:
        raise DatasetError("--ray needs the optional extra: pip install 'railgun[ray]'") from exc
    ray.init(address=None if address == "local" else address, ignore_reinit_error=True)
    remote = ray.remote(generate_shard)
    pending = {remote.remote(preset, m, seed, str(out), grid_of(m), rival, rival_rollouts): m for m in todo}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        ray.get(done)
        finished(pending.pop(done[0]))


def write_manifest(out: Path, preset: DatasetPreset, settings: dict, elapsed: float | None = None) -> dict:
    """Read every shard and write ``manifest.json`` (atomically)."""
    from .shards import Shard

    totals: dict = {}
    missing = [m for m in range(preset.num_maps) if not (out / shard_name(m)).exists()]
    if missing:
        raise DatasetError(f"{out}: {len(missing)} shards missing (first: {shard_name(missing[0])}); rerun to finish")
    per_agents: dict[int, dict] = {}
    for m in range(preset.num_maps):
        path = out / shard_name(m)
        shard = Shard.load(path)
        stats = shard_stats(shard.trajectories, path.stat().st_size)
        for k, v in stats.items():
            totals[k] = totals.get(k, 0) + v
        for t in shard.trajectories:
            d = per_agents.setdefault(t.num_agents, {"instances": 0, "solved": 0, "soc": 0, "lower_bound": 0})
            d["instances"] += 1
            d["solved"] += int(t.solved)
            if t.solved:
                d["soc"] += t.soc
                d["lower_bound"] += t.lower_bound
    manifest = {
        **settings,
        "description": preset.describe(),
        "shards": [shard_name(m) for m in range(preset.num_maps)],
        "totals": totals,
        "solve_rate": totals["solved"] / max(totals["instances"], 1),
        "soc_over_lower_bound": totals["soc"] / max(totals["lower_bound"], 1),
        "bytes_per_sample": totals["bytes"] / max(totals["samples"], 1),
        "per_num_agents": {
            str(n): {**d, "solve_rate": d["solved"] / d["instances"], "soc_over_lower_bound": d["soc"] / max(d["lower_bound"], 1)}
            for n, d in sorted(per_agents.items())
        },
    }
    if preset.map_kind == "files":
        manifest["maps"] = {"file": MAPS_FILE, "names": list(preset.map_names)}
    if preset.mode == "lifelong":
        from .lifelong import teacher_throughput

        manifest["teacher_throughput"] = teacher_throughput([episodes_file(out, m) for m in range(preset.num_maps)])
    elif "rival" in settings:
        from .expert_iteration import rival_summary

        manifest["rival_labels"] = rival_summary([episodes_file(out, m) for m in range(preset.num_maps)])
    if elapsed is not None:
        manifest["last_run_seconds"] = elapsed
    atomic_write_text(out / MANIFEST_FILE, json.dumps(manifest, indent=2) + "\n")
    return manifest


# ------------------------------------------------------------------------------------------ command line


def add_arguments(ap) -> None:
    """Arguments of ``railgun data generate``."""
    ap.add_argument("--preset", default="paper", choices=sorted(PRESETS), help="dataset preset (default paper)")
    ap.add_argument("--out", required=True, help="dataset folder (created; an unfinished one is resumed)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local worker processes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ray", default=None, metavar="ADDRESS", help="spread shards over a Ray cluster ('local' for a local one)")
    ap.add_argument("--num-maps", type=int, default=None, help="override the preset: number of maps")
    ap.add_argument("--map-kind", default=None, choices=["maze", "random", "mix"], help="override the preset: map generator")
    ap.add_argument("--size", default=None, metavar="HxW", help="override the preset: map size, e.g. 48x48")
    ap.add_argument("--scenarios", default=None, metavar="N:K,...",
                    help="override the preset: agents:scenarios-per-map list, e.g. 16:2,32:5")
    ap.add_argument("--node-limit", type=int, default=None, help="override the preset: LaCAM* node budget per instance")
    ap.add_argument("--refine-turns", type=int, default=None, help="override the preset: LaCAM* refinement turns per instance")
    ap.add_argument("--time-limit", type=float, default=None, help="override the preset: time limit per instance")
    ap.add_argument("--maps", nargs="+", default=None, metavar="PATH",
                    help="your own maps instead of generated ones: MovingAI .map files, folders of them, POGEMA-style "
                         "maps.json files (the preset gives the scenarios and the expert's budget)")
    ap.add_argument("--map-names", default=None, metavar="PATTERN,...",
                    help="with --maps: keep only maps whose names match one of these shell patterns")
    ap.add_argument("--held-out", type=int, default=0, metavar="K",
                    help="also write OUT/held-out.jsonl: K instances per map and agent count that are not in the "
                         "training data (for railgun solve / eval before and after training)")
    ap.add_argument("--rival", default=None, metavar="CHECKPOINT",
                    help="a policy checkpoint ('shipped': the packaged weights) whose shielded episodes compete with the "
                         "teacher's (expert iteration): lifelong presets, one episode per scenario, the higher throughput "
                         "gives the labels; MAPF presets, --rival-rollouts per instance, the best gives the labels where "
                         "its sum of costs is below the teacher's")
    ap.add_argument("--rival-rollouts", type=int, default=1, metavar="K",
                    help="MAPF presets with --rival: shielded rollouts per instance, batched (default 1)")
    ap.add_argument("--held-out-steps", type=int, default=256, help="episode length of the held-out instances (default 256)")


HELD_OUT_FILE = "held-out.jsonl"


def write_held_out(preset: DatasetPreset, out: Path, seed: int, per_cell: int, steps: int,
                   grids: dict[str, Grid] | None = None) -> Path:
    """``out/held-out.jsonl``: ``per_cell`` instances per (map, agent count) drawn from a seed stream that the
    training scenarios never use (POGEMA-style lines carrying their map, set ``held-out``); a lifelong preset's
    carry their goal sequences (``railgun eval --mode lmapf``)."""
    from railgun_env import write_pogema_instances

    instances = []
    for m in range(preset.num_maps):
        grid = grids[preset.map_names[m]] if grids is not None and preset.map_kind == "files" else map_for(preset, m, seed, out)
        counts = sorted({agents for agents, _ in scenario_seeds(preset, m, seed, grid)})
        for agents in counts:
            for k in range(per_cell):
                inst_seed = int(np.random.SeedSequence([seed, m, agents, k, 1]).generate_state(1)[0])
                if preset.mode == "lifelong":
                    from .lifelong import lifelong_instance

                    inst = lifelong_instance(grid, map_kind_of(preset, m, seed), agents, inst_seed, steps)
                    inst.set_name = "held-out"
                else:
                    starts, goals = sample_starts_goals(grid, agents, np.random.default_rng(inst_seed))
                    inst = Instance(grid, starts, goals, name=grid.name, seed=inst_seed, max_episode_steps=steps,
                                    set_name="held-out")
                instances.append(inst)
    path = out / HELD_OUT_FILE
    write_pogema_instances(instances, path, include_grid=True)
    return path


def main(args) -> int:
    """``railgun data generate``."""
    from .presets import get_preset, parse_scenarios

    if args.held_out < 0:
        raise SystemExit(f"railgun data generate: --held-out must be >= 0, got {args.held_out}")
    if args.maps and (args.num_maps or args.map_kind or args.size):
        raise SystemExit("railgun data generate: --maps gives the maps; --num-maps, --map-kind and --size do not apply")
    if args.map_names and not args.maps:
        raise SystemExit("railgun data generate: --map-names goes with --maps")
    overrides: dict = {"num_maps": args.num_maps, "map_kind": args.map_kind, "node_limit": args.node_limit,
                       "time_limit": args.time_limit}
    if args.size:
        try:
            h, w = (int(v) for v in args.size.lower().split("x"))
        except ValueError as exc:
            raise SystemExit(f"--size must look like 32x32, got {args.size!r}") from exc
        overrides.update(height=h, width=w)
    if args.refine_turns is not None:
        overrides["expert_options"] = {**get_preset(args.preset).expert_options, "refine_turns": args.refine_turns}
    if args.scenarios:
        overrides["scenarios"] = [list(s) for s in parse_scenarios(args.scenarios)]
    grids = None
    try:
        if args.maps:
            grids = map_sources(args.maps, args.map_names)
            preset = preset_for_maps(get_preset(args.preset), grids, **overrides)
        else:
            preset = get_preset(args.preset, **overrides)
        manifest = generate_dataset(preset, args.out, seed=args.seed, workers=args.workers, ray_address=args.ray,
                                    grids=grids, rival=args.rival, rival_rollouts=args.rival_rollouts)
    except (DatasetError, ValueError) as exc:
        raise SystemExit(f"railgun data generate: {exc}") from exc
    t = manifest["totals"]
    print(f"{args.out}: {manifest['description']}")
    if "teacher_throughput" in manifest:
        per = ", ".join(f"{kind} {row['mean']:.3f}" + (f" (rival {row['rival_mean']:.3f}, labels {row['labelled_mean']:.3f})"
                                                       if "rival_mean" in row else "")
                        for kind, row in manifest["teacher_throughput"].items())
        print(f"{args.out}: {t['samples']} labelled states, {manifest['bytes_per_sample']:.1f} bytes/sample; "
              f"teacher throughput {per}")
    else:
        print(f"{args.out}: {t['solved']}/{t['instances']} solved, {t['samples']} samples, "
              f"SoC/LB {manifest['soc_over_lower_bound']:.3f}, {manifest['bytes_per_sample']:.1f} bytes/sample")
    if "rival_labels" in manifest:
        rows = manifest["rival_labels"].values()
        share = sum(r["rival_share"] * r["instances"] for r in rows) / max(sum(r["instances"] for r in rows), 1)
        teacher, labels = sum(r["teacher_soc"] for r in rows), sum(r["labels_soc"] for r in rows)
        print(f"{args.out}: rival labels on {share:.1%} of the instances; SoC of the labels / the teacher's "
              f"{labels / max(teacher, 1):.4f} (instances the teacher solved)")
    if t["solved"] == 0:
        print(f"railgun data generate: {args.out}: the expert solved no instance, so the dataset holds no sample; "
              "raise --node-limit / --time-limit", file=sys.stderr)
        return 1
    if args.held_out:
        path = write_held_out(preset, Path(args.out), args.seed, args.held_out, args.held_out_steps, grids)
        print(f"{args.out}: held-out instances in {path}")
    return 0
