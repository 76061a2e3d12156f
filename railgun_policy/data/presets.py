"""Dataset presets: which maps, how many scenarios with how many agents, and the expert's budget."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace


LIFELONG_TEACHERS = ("lacam-lifelong", "pibt-lns")
"""The algorithms that can drive a lifelong preset's episodes (``DatasetPreset.teacher_algo``)."""


def _teacher_config(algo: str) -> type:
    """The settings dataclass of lifelong teacher ``algo``."""
    from ..settings import LifelongLaCAMConfig, WindowLNSConfig

    return WindowLNSConfig if algo == "pibt-lns" else LifelongLaCAMConfig


@dataclass(frozen=True)
class DatasetPreset:
    """A recipe for an expert dataset.

    ``scenarios`` lists ``(num_agents, scenarios_per_map)``; each map gets that many instances per
    agent count. ``wall_density`` and ``straightness`` are ranges: every maze map draws its own values
    uniformly from them (``map_kind="maze"``; the default wall density range gives 55-92% free cells, mean
    about 72%, close to POGEMA's maze maps, mean 70%); ``density`` is the range for ``"random"`` maps.
    The expert is LaCAM* (with lacam3-style LNS refinement) under a per-instance budget: optionally
    ``node_limit`` high-level nodes, ``expert_options`` for `railgun_policy.planners.lacam.LaCAM` (e.g.
    ``refine_turns``, a count of refinement turns after the first solution) and ``time_limit`` seconds.
    A budget that ends by nodes or turns (with a generous time limit as a safety net) makes generation
    deterministic (`deterministic`) as long as no instance reaches the safety limit (on the first 9 maps of
    ``paper``, one 128-agent instance of 1,143 took 9.6 s of its 10 s once and ran out the next time); a pure
    time budget depends on the machine's speed. Each instance's solve time is stored in its shard.
    ``max_horizon`` caps the stored solution length (longer solutions count as failures).

    ``map_kind="files"``: the maps are the user's own (``railgun data generate --maps``), copied into the
    dataset folder's ``maps.json``; ``map_names`` are their names in shard order, ``maps_digest`` the SHA-256 of
    that file (so a resumed run checks it has the same maps), and ``height``/``width`` are unused (0).

    Map mixtures (``map_kind="mix"``): each map draws its kind from ``map_mix`` (``(kind, weight)`` pairs of
    `MIX_KINDS`) and, when ``size_range`` is set, its height and width uniformly from that range (inclusive).
    ``agent_densities`` (``(fraction, scenarios_per_map)`` pairs) replaces ``scenarios``: a map gets
    ``round(fraction * free cells of its largest component)`` agents (at least 2, at most ``max_agents``)
    per level, so one preset covers sparse and dense maps of every size.

    ``mode="lifelong"``: every scenario is a lifelong episode of ``episode_steps`` steps (POGEMA's goal
    streams: each next goal uniform over the agent's component, on warehouse-like maps over the cells beside the
    shelves) driven by the lifelong teacher ``teacher_algo`` (`LIFELONG_TEACHERS`: ``lacam-lifelong``,
    `railgun_policy.planners.lifelong.LifelongLaCAM`, its `railgun_policy.settings.LifelongLaCAMConfig` fields in
    ``expert_options``; or ``pibt-lns``, `railgun_policy.planners.lifelong.WindowLNS`, its
    `railgun_policy.settings.WindowLNSConfig` fields; ``node_limit`` and ``time_limit`` are the one-shot
    expert's and unused), and every ``label_stride``-th state is stored with the teacher's next joint action
    (`railgun_policy.data.lifelong`).
    """

    name: str
    map_kind: str = "maze"
    height: int = 32
    width: int = 32
    num_maps: int = 180
    scenarios: tuple[tuple[int, int], ...] = ((16, 2), (32, 5), (64, 20), (96, 40), (128, 60))
    wall_density: tuple[float, float] = (0.1, 0.8)
    straightness: tuple[float, float] = (0.0, 0.9)
    density: tuple[float, float] = (0.1, 0.3)
    node_limit: int | None = None
    expert_options: dict = field(default_factory=lambda: {"refine_turns": 2, "slice_rounds": 32})
    time_limit: float = 10.0
    max_horizon: int = 512
    map_mix: tuple[tuple[str, float], ...] = ()
    size_range: tuple[int, int] | None = None
    agent_densities: tuple[tuple[float, int], ...] = ()
    max_agents: int = 256
    description: str = ""
    map_names: tuple[str, ...] = ()
    maps_digest: str = ""
    mode: str = "mapf"
    episode_steps: int = 256
    label_stride: int = 1
    teacher_algo: str = "lacam-lifelong"

    def __post_init__(self) -> None:
        problems = []

        def whole(name: str, low: int) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                problems.append(f"{name} must be an integer >= {low}, got {v!r}")

        if self.map_kind not in MAP_KINDS:
            problems.append(f"map_kind must be one of {MAP_KINDS} ('files': given maps), got {self.map_kind!r}")
        if self.map_kind == "files":
            if len(self.map_names) != self.num_maps or not self.maps_digest:
                problems.append(f"a preset of given maps needs num_maps ({self.num_maps}) map_names "
                                f"(got {len(self.map_names)}) and their maps_digest")
        else:
            for name in ("height", "width"):
                whole(name, 2)
        if self.map_kind == "mix" and not self.map_mix:
            problems.append("map_kind='mix' needs map_mix, e.g. (('maze', 1.0), ('rooms', 1.0))")
        for pair in self.map_mix:
            if len(pair) != 2 or pair[0] not in MIX_KINDS or not pair[1] > 0:
                problems.append(f"map_mix entries must be (kind in {MIX_KINDS}, weight > 0), got {tuple(pair)!r}")
        if self.size_range is not None and not 3 <= self.size_range[0] <= self.size_range[1]:
            problems.append(f"size_range must be (low, high) with 3 <= low <= high, got {self.size_range!r}")
        for pair in self.agent_densities:
            if len(pair) != 2 or not 0 < pair[0] < 1 or pair[1] < 1:
                problems.append(f"agent_densities entries must be (0 < fraction < 1, count >= 1), got {tuple(pair)!r}")
        whole("max_agents", 1)
        whole("num_maps", 1)
        whole("episode_steps", 1)
        whole("label_stride", 1)
        if self.mode not in MODES:
            problems.append(f"mode must be one of {MODES}, got {self.mode!r}")
        elif self.mode == "lifelong":
            if self.teacher_algo not in LIFELONG_TEACHERS:
                problems.append(f"teacher_algo must be one of {LIFELONG_TEACHERS}, got {self.teacher_algo!r}")
            else:
                config = _teacher_config(self.teacher_algo)
                try:
                    config(**self.expert_options)
                except (TypeError, ValueError) as exc:
                    problems.append(f"a lifelong preset's expert_options are {config.__name__} fields: {exc}")
        whole("max_horizon", 1)
        if self.node_limit is not None:
            whole("node_limit", 1)
        if isinstance(self.time_limit, bool) or not isinstance(self.time_limit, (int, float)) \
                or not math.isfinite(self.time_limit) or self.time_limit <= 0:
            problems.append(f"time_limit must be a positive number of seconds, got {self.time_limit!r}")
        if not self.scenarios:
            problems.append("scenarios must list at least one (num_agents, scenarios_per_map) pair")
        for pair in self.scenarios:
            ok = len(pair) == 2 and all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in pair)
            if not ok:
                problems.append(f"scenarios entries must be (num_agents >= 1, count >= 1), got {tuple(pair)!r}")
        for name in ("wall_density", "straightness", "density"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi <= 1.0:
                problems.append(f"{name} must be a range (low, high) with 0 <= low <= high <= 1, got {(lo, hi)!r}")
        if problems:
            raise ValueError(f"dataset preset {self.name!r}: " + "; ".join(problems))

    @property
    def deterministic(self) -> bool:
        """Whether the expert's budget is a node count (so a seed fixes the whole dataset)."""
        if self.mode == "lifelong":  # node and turn budgets per re-plan; lacam-lifelong's time limit is the safety net
            return self.teacher_algo == "pibt-lns" or self.teacher().replan_time_limit >= 5.0
        budgeted = self.node_limit is not None or self.expert_options.get("refine_turns") is not None
        return budgeted and self.time_limit >= 5.0

    def teacher(self):
        """The lifelong teacher's settings of a lifelong preset: a `railgun_policy.settings.LifelongLaCAMConfig`
        (``teacher_algo="lacam-lifelong"``) or `railgun_policy.settings.WindowLNSConfig` (``"pibt-lns"``)."""
        if self.mode != "lifelong":
            raise ValueError(f"dataset preset {self.name!r} is a {self.mode} preset: its expert is LaCAM*, not the lifelong teacher")
        return _teacher_config(self.teacher_algo)(**self.expert_options)

    @property
    def instances_per_map(self) -> int:
        return sum(k for _, k in (self.agent_densities or self.scenarios))

    @property
    def num_instances(self) -> int:
        return self.num_maps * self.instances_per_map

    def to_json(self) -> dict:
        d = asdict(self)
        d["scenarios"] = [list(s) for s in self.scenarios]
        d["wall_density"], d["straightness"], d["density"] = list(self.wall_density), list(self.straightness), list(self.density)
        d["map_mix"] = [list(m) for m in self.map_mix]
        d["agent_densities"] = [list(a) for a in self.agent_densities]
        d["size_range"] = None if self.size_range is None else list(self.size_range)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "DatasetPreset":
        """Inverse of `to_json`; keys that older versions wrote and this one no longer has are ignored."""
        d = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        d["scenarios"] = tuple(tuple(s) for s in d["scenarios"])
        for key in ("wall_density", "straightness", "density"):
            d[key] = tuple(d[key])
        d["map_names"] = tuple(d.get("map_names", ()))
        d["map_mix"] = tuple((str(k), float(w)) for k, w in d.get("map_mix", ()))
        d["agent_densities"] = tuple((float(f), int(k)) for f, k in d.get("agent_densities", ()))
        if d.get("size_range") is not None:
            d["size_range"] = tuple(int(v) for v in d["size_range"])
        return cls(**d)

    def describe(self) -> str:
        """What this recipe generates, in words, from its fields (the manifest's description)."""
        if self.agent_densities:
            scen = ", ".join(f"{k} x {100 * f:g}% of the free cells as agents" for f, k in self.agent_densities)
        else:
            scen = ", ".join(f"{k} x {n} agents" for n, k in self.scenarios)
        if self.map_kind == "files":
            maps = f"{self.num_maps} given map{'s' if self.num_maps != 1 else ''}"
            if self.num_maps <= 4:
                maps += f" ({', '.join(self.map_names)})"
        else:
            kinds = "/".join(k for k, _ in self.map_mix) if self.map_kind == "mix" else self.map_kind
            lo, hi = self.size_range if self.size_range is not None else (None, None)
            size = f"{lo}-{hi} cells a side" if lo is not None else f"{self.height}x{self.width}"
            maps = f"{self.num_maps} {kinds} maps {size}"
        if self.mode == "lifelong":
            teacher = ", ".join(f"{k}={v}" for k, v in asdict(self.teacher()).items())
            return (f"{maps}; per map {scen} lifelong episodes of {self.episode_steps} steps, every "
                    f"{self.label_stride}. state labelled by {self.teacher_algo} ({teacher})")
        budget = []
        if self.node_limit is not None:
            budget.append(f"{self.node_limit} nodes")
        budget += [f"{k}={v}" for k, v in sorted(self.expert_options.items())]
        budget.append(f"{self.time_limit:g} s limit")
        return f"{maps}; per map {scen} scenarios; LaCAM* with {', '.join(budget)}"


TEACHER_TURNS = 128
"""LaCAM* refinement turns of the teacher in the ``paper-refined`` and ``mix`` presets (measured against label
SoC / lower bound: docs/training.md, "Teacher budget")."""

MIX_KINDS = ("maze", "random", "warehouse", "rooms", "city")
"""Map generators a ``map_kind="mix"`` preset can draw from (`railgun_policy.data.generate.map_for`)."""
MAP_KINDS = ("maze", "random", "mix", "files")
MODES = ("mapf", "lifelong")

_LIFELONG = DatasetPreset(
    name="lifelong",
    mode="lifelong",
    map_kind="mix",
    map_mix=(("warehouse", 2.0), ("random", 1.0), ("maze", 1.0)),
    size_range=(17, 48),
    num_maps=400,
    agent_densities=((0.03, 1), (0.08, 1), (0.13, 1), (0.18, 1)),
    max_agents=192,
    episode_steps=256,
    label_stride=2,
    expert_options={"replan_time_limit": 10.0},
    description="400 maps 17-48 cells a side (warehouse-like with goals beside the shelves, random, mazes), "
                "3-18% of the free cells as agents (at most 192); lifelong episodes of 256 steps driven by "
                "lacam-lifelong (its defaults, a 10 s safety net per re-plan), every 2nd state labelled",
)
"""The ``lifelong`` preset; ``lifelong-lns`` is the same maps and scenarios with the ``pibt-lns`` teacher."""

PRESETS: dict[str, DatasetPreset] = {
    "paper": DatasetPreset(
        name="paper",
        description="RAILGUN's training set: 180 maze maps 32x32, {2,5,20,40,60} scenarios with {16,32,64,96,128} "
                    "agents; LaCAM* with 2 refinement turns per instance",
    ),
    "small": DatasetPreset(
        name="small",
        num_maps=48,
        scenarios=((16, 2), (32, 3), (64, 5), (96, 5), (128, 5)),
        description="a first real run: 48 maze maps 32x32 (the paper preset's maps and expert), 20 scenarios per "
                    "map with 16-128 agents (960 instances)",
    ),
    "paper-refined": DatasetPreset(
        name="paper-refined",
        expert_options={"refine_turns": TEACHER_TURNS, "slice_rounds": 32},
        time_limit=300.0,
        description=f"the paper preset's maps and scenarios with the measured teacher budget: LaCAM* with {TEACHER_TURNS} "
                    "refinement turns per instance (docs/training.md, 'Teacher budget')",
    ),
    "mix": DatasetPreset(
        name="mix",
        map_kind="mix",
        map_mix=(("maze", 3.0), ("random", 2.0), ("warehouse", 1.5), ("rooms", 1.5), ("city", 2.0)),
        size_range=(16, 64),
        num_maps=1000,
        agent_densities=((0.02, 1), (0.05, 2), (0.1, 3), (0.15, 4), (0.2, 4)),
        max_agents=256,
        expert_options={"refine_turns": TEACHER_TURNS, "slice_rounds": 32},
        time_limit=300.0,
        description="1,000 maps 16-64 cells a side: mazes, random, warehouse-like, rooms and city-like; 2-20% of the "
                    f"free cells as agents (at most 256); LaCAM* with {TEACHER_TURNS} refinement turns per instance",
    ),
    "lifelong": _LIFELONG,
    "lifelong-lns": replace(
        _LIFELONG,
        name="lifelong-lns",
        teacher_algo="pibt-lns",
        expert_options={},
        description="the lifelong preset's maps and scenarios (400 maps 17-48 cells a side: warehouse-like, random, "
                    "mazes; 3-18% of the free cells as agents, at most 192; 256-step episodes), driven by pibt-lns "
                    "(its defaults), every 2nd state labelled",
    ),
    "tiny-lifelong": DatasetPreset(
        name="tiny-lifelong",
        mode="lifelong",
        map_kind="mix",
        map_mix=(("warehouse", 1.0), ("random", 1.0), ("maze", 1.0)),
        size_range=(10, 14),
        num_maps=3,
        agent_densities=((0.1, 1),),
        episode_steps=16,
        expert_options={"replan_every": 4, "replan_node_limit": 300, "replan_refine_turns": 0},
        description="for tests: 3 mixed maps 10-14 cells a side, 10% of the free cells as agents, 16-step "
                    "lifelong episodes",
    ),
    "tiny-mix": DatasetPreset(
        name="tiny-mix",
        map_kind="mix",
        map_mix=(("maze", 1.0), ("random", 1.0), ("warehouse", 1.0), ("rooms", 1.0), ("city", 1.0)),
        size_range=(10, 14),
        num_maps=5,
        agent_densities=((0.05, 1), (0.1, 1)),
        node_limit=300,
        expert_options={},
        description="for tests: 5 mixed maps 10-14 cells a side, 5% and 10% of the free cells as agents",
    ),
    "tiny": DatasetPreset(
        name="tiny",
        height=12,
        width=12,
        num_maps=4,
        scenarios=((4, 2), (8, 2)),
        node_limit=300,
        expert_options={},
        description="for tests: 4 maze maps 12x12, 4 and 8 agents",
    ),
}


def get_preset(name: str, **overrides) -> DatasetPreset:
    """A named preset, optionally with fields replaced (``get_preset("paper", num_maps=20)``)."""
    if name not in PRESETS:
        raise ValueError(f"unknown dataset preset {name!r}; choose one of {sorted(PRESETS)}")
    base = PRESETS[name].to_json()
    unknown = set(overrides) - set(base)
    if unknown:
        raise ValueError(f"unknown preset fields {sorted(unknown)}")
    given = {k: v for k, v in overrides.items() if v is not None and k != "description"}
    changed = {k: v for k, v in json.loads(json.dumps(given)).items() if v != base[k]}
    base.update(given)
    preset = DatasetPreset.from_json(json.loads(json.dumps(base)))
    if changed:  # the named preset's description no longer says what this recipe makes
        preset = DatasetPreset.from_json({**preset.to_json(), "description": f"{name}, changed: " + preset.describe()})
    return preset


def parse_scenarios(text: str) -> tuple[tuple[int, int], ...]:
    """Parse ``"16:2,32:5"`` (agents:scenarios per map) into a scenarios tuple."""
    out = []
    for part in text.split(","):
        try:
            agents, count = part.split(":")
            out.append((int(agents), int(count)))
        except ValueError as exc:
            raise ValueError(f"bad scenario spec {part!r}; expected AGENTS:COUNT, e.g. 16:2,32:5") from exc
    return tuple(out)
