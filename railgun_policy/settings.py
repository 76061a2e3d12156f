"""Settings as values: frozen, validated dataclasses, with command-line flags generated from their fields.

- `ShieldConfig`: the CS-PIBT shield of the learned policy (`RailgunPolicy.episode`).
- `SamplingConfig`: how the learned policy turns probabilities into actions or preference orders.
- `LifelongLaCAMConfig`: the windowed re-planning of the lifelong teacher ``lacam-lifelong``.
- `WindowLNSConfig`: ``pibt-lns`` (and ``railgun-lns``), a PIBT window refined by LNS, re-planned on a rolling horizon.

Settings fields are declared with `setting(default, help, ...)`; `add_arguments(parser, cls)` adds one flag
per field of a settings dataclass (the flag's type from the field's, help text, choices and flag name from
its ``metadata``; a bool that defaults to True gets ``--no-<name>``), and `from_arguments(cls, args)` builds
the dataclass back from the parsed namespace. The training configs (`railgun_policy.train.TrainConfig`, the
PPO configs of `railgun_policy.rl`) declare their fields the same way. Stored run settings are
`dataclasses.asdict` of these objects.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field
from typing import Any, TypeVar

ACTION_MODES = ("sample", "argmax")
"""How the learned policy picks actions: from the softmax, or the most likely one."""

SHIELDED_TEMPERATURE = 0.3
"""Softmax temperature of the shielded policy when none is given (chosen on the POGEMA dev sets, see the README)."""
UNSHIELDED_TEMPERATURE = 1.0
"""Softmax temperature of the unshielded policy when none is given (the RAILGUN paper's sampling)."""
RUN_DEFAULTS = {"distance_weight": (8.0, 2.0), "push_cost": (0.5, 0.0), "team_patience": (16, 0),
                "rescue_patience": (16, 0), "rescue_deadline": (32, 0)}
"""The `ShieldConfig` fields whose default (None) depends on the kind of run: (one-shot MAPF, lifelong). Chosen on
the POGEMA dev sets (docs/shield.md, "Defaults"): in lifelong runs distance weight 8 lowered the throughput, and the
push prices with the team handoff lowered it by 0.02%, so lifelong runs keep the shield as it was before them; the
rescue plans (one-shot MAPF, chosen on the dev sets in 2026-12-24's session 19; their deadline in 2026-12-25's
session 24) plan to goals that do not change."""


class SettingsError(ValueError):
    """A settings value out of its range; the message names the setting."""


def setting(default: Any = dataclasses.MISSING, help: str = "", *, default_factory: Any = dataclasses.MISSING,
            **flag: Any) -> Any:
    """A settings dataclass field with the metadata of its command-line flag (`add_arguments`): ``help``, and
    optionally ``option`` (the flag's name instead of ``--field-name``), ``flags`` (more option strings),
    ``choices``, ``metavar``, ``type`` (a converter of the flag's text instead of the field type's)."""
    return field(default=default, default_factory=default_factory, metadata={"help": help, **flag})


def with_default(base: type, name: str, default: Any) -> Any:
    """The field ``name`` of the dataclass ``base`` (its flag's help and metadata) with another default, for a
    subclass that redeclares it: ``map: str = with_default(PPOConfig, "map", "random")``."""
    return setting(default, **base.__dataclass_fields__[name].metadata)


@dataclass(frozen=True)
class ShieldConfig:
    """The CS-PIBT shield: the policy's preferences go through PIBT, so the actions are collision-free.

    The defaults were chosen by measurement on the POGEMA dev sets (see the README); ``distance_weight``,
    ``push_cost``, ``team_patience``, ``rescue_patience`` and ``rescue_deadline`` None are resolved per kind of
    run (`resolved`,
    `RUN_DEFAULTS`: one-shot MAPF unless told it is lifelong)."""

    patience: int = setting(2,
        "steps without a new low of an agent's distance to its goal before it follows PIBT's distance order "
        "(ties by the policy's probabilities) until it makes progress; 0: off")
    fallback_hold: int = setting(16,
        "steps an agent keeps PIBT's distance order after the patience fallback last fired for it, even once it "
        "makes progress again (its goal ends the hold): a policy that keeps leading a free agent off its shortest "
        "path loses it for a while, not for one step; 0: off")
    distance_weight: float | None = setting(None,
        "w: the preferences are the policy's probabilities times exp(-w * change), change in {-1, 0, +1} the "
        "move's change of the distance to the goal; 0: off; default: 8 in one-shot MAPF, 2 in lifelong runs",
        type=float)
    swap: bool = setting(True,
        "lacam3's swap rule in PIBT: two agents facing each other in a corridor exchange places")
    swap_pause: int = setting(2,
        "steps an agent seen going back and forth between two cells off its goal (A, B, A, B) plans without "
        "the swap rule; 0: never")
    step_aside: bool = setting(True,
        "an agent pushed by a higher-priority one takes, after the moves toward its goal, the moves off its "
        "pusher's way")
    rule_switch: int = setting(16,
        "steps without a new low of an agent's distance to its goal after which it plans under the other "
        "step-aside rule, switching back and forth every that many steps until it progresses, each switch with "
        "a random raise of its PIBT priority (so a stuck group is reordered); 0: off")
    switch_fallback: bool = setting(True,
        "the rule switch alternates the progress fallback too: in every other period of rule_switch steps "
        "without a new low the agent plans with the policy's preferences instead of the distance order (and "
        "its fallback hold is suspended), so a group that livelocks on distance orders gets the policy's")
    push_cost: float | None = setting(None,
        "lambda: entering the cell of an agent settled on its goal costs lambda * (steps since it arrived + 2) more "
        "in the cost-to-go behind the distance bias and the fallback, so agents in transit detour where a detour "
        "is cheaper than the push (one-shot MAPF: a push late in an episode costs the pushed agent all its time "
        "since arriving); 0: off; default: 0.5 in one-shot MAPF, off in lifelong runs", type=float)
    push_radius: int = setting(16,
        "push_cost counts the settled agents within this many steps of an agent (its detours are planned in that "
        "ball, beyond it by distance)")
    team_patience: int | None = setting(None,
        "steps without a new low of any agent's distance to its goal after which the whole team plans as "
        "pibt-aside (PIBT's distance orders with the swap and step-aside rules; no policy, push prices or rule "
        "switch) until an agent first reaches its current goal; 0: off; default: 16 in one-shot MAPF, off in "
        "lifelong runs", type=int)
    rescue_patience: int | None = setting(None,
        "steps without a new low of the agents' summed distance to their goals after which LaCAM* plans the "
        "current configuration (within rescue_nodes and rescue_refine_turns) and the team follows that plan to "
        "its goals; where it finds none the shield goes on and tries again after as many steps; 0: off; "
        "default: 16 in one-shot MAPF, off in lifelong runs (pibt-lns and railgun-lns use the same rescue "
        "settings)", type=int)
    rescue_deadline: int | None = setting(None,
        "D: a rescue plan (rescue_patience) is also asked for when the steps left in the episode are at most D "
        "plus the largest distance of an agent to its goal (attempts stay rescue_patience steps apart), because "
        "the summed distance can keep falling while a few agents are locked; 0: off; default: 32 in one-shot "
        "MAPF, off in lifelong runs", type=int)
    rescue_fit: bool = setting(True,
        "rescue plans (rescue_patience) know the steps left in the episode: LaCAM* prefers plans with less summed "
        "lateness past the episode's limit over cheaper ones and re-plans the latest agents first")
    rescue_nodes: int = setting(20000,
        "high-level nodes a rescue plan (rescue_patience) may expand at most; with the turn budget the plan does "
        "not depend on the machine's speed")
    rescue_refine_turns: int = setting(4,
        "LaCAM* refinement turns of a rescue plan after its first solution (rescue_patience)")
    rescue_max_agents: int = setting(1024,
        "teams of more active agents get no rescue plan (rescue_patience): LaCAM*'s time grows with the team "
        "(on random maps about 0.3 s for 64 agents, 8 s for 2,000, and no first node within 10 s for 8,000)")

    def __post_init__(self) -> None:
        _check_int(self, "patience", minimum=0)
        _check_int(self, "fallback_hold", minimum=0)
        if self.distance_weight is not None:
            _check_float(self, "distance_weight", minimum=0.0)
        _check_bool(self, "swap")
        _check_int(self, "swap_pause", minimum=0)
        _check_bool(self, "step_aside")
        _check_int(self, "rule_switch", minimum=0)
        _check_bool(self, "switch_fallback")
        if self.push_cost is not None:
            _check_float(self, "push_cost", minimum=0.0)
        _check_int(self, "push_radius", minimum=1)
        if self.team_patience is not None:
            _check_int(self, "team_patience", minimum=0)
        if self.rescue_patience is not None:
            _check_int(self, "rescue_patience", minimum=0)
        if self.rescue_deadline is not None:
            _check_int(self, "rescue_deadline", minimum=0)
        _check_bool(self, "rescue_fit")
        _check_int(self, "rescue_nodes", minimum=1)
        _check_int(self, "rescue_refine_turns", minimum=0)
        _check_int(self, "rescue_max_agents", minimum=1)

    def resolved(self, lifelong: bool = False) -> "ShieldConfig":
        """This config with the fields left None (`RUN_DEFAULTS`) filled in for a lifelong (``on_target="restart"``)
        or a one-shot run."""
        given = {name: getattr(self, name) for name in RUN_DEFAULTS}
        return dataclasses.replace(self, **{name: RUN_DEFAULTS[name][int(lifelong)] if value is None else value
                                            for name, value in given.items()})


@dataclass(frozen=True)
class SamplingConfig:
    """How the learned policy picks actions (unshielded) or preference orders (shielded).

    ``action_mode`` None: ``"argmax"`` for the shielded policy in lifelong runs, ``"sample"`` otherwise;
    ``temperature`` None: `SHIELDED_TEMPERATURE` with the shield, `UNSHIELDED_TEMPERATURE` without (`resolved`).
    The lifelong choice was made on generated held-out instances and holds on the dev lifelong sets (seeds 0-2,
    the shipped lifelong model: +0.3% random, +0.8% mazes, +0.7% warehouse; docs/lifelong.md)."""

    action_mode: str | None = setting(None,
        "sample from the softmax (the shield's preference order sampled without replacement) or take the "
        "most likely action (preferences sorted by probability); default: argmax for the shielded policy in "
        "lifelong runs, sample otherwise", choices=ACTION_MODES)
    temperature: float | None = setting(None,
        "softmax temperature of the learned policy (default: 0.3 with the shield, 1 without)", type=float)

    def __post_init__(self) -> None:
        check_choices(self)
        if self.temperature is not None:
            _check_float(self, "temperature", exclusive_minimum=0.0)

    def resolved(self, shielded: bool, lifelong: bool = False) -> "SamplingConfig":
        """This config with the action mode and temperature filled in for a shielded or unshielded policy, in a
        lifelong (``on_target="restart"``) or one-shot run."""
        mode = self.action_mode or ("argmax" if shielded and lifelong else "sample")
        temperature = self.temperature
        if temperature is None:
            temperature = SHIELDED_TEMPERATURE if shielded else UNSHIELDED_TEMPERATURE
        return dataclasses.replace(self, action_mode=mode, temperature=temperature)


@dataclass(frozen=True)
class LifelongLaCAMConfig:
    """The lifelong teacher ``lacam-lifelong`` (`railgun_policy.planners.lifelong.LifelongLaCAM`): every
    ``replan_every`` steps LaCAM plans from the current positions toward the current goals and the first
    ``replan_every`` steps of its plan are executed (RHCR-like rolling horizon; LaCAM resolves conflicts over
    its whole plan, so the collision window is the plan's length).

    The budget of one re-plan: at most ``replan_node_limit`` high-level nodes and ``replan_refine_turns``
    LaCAM* refinement turns after the first solution, within ``replan_time_limit`` seconds. A budget that
    ends by nodes or turns makes the episode independent of the machine's speed (deterministic for a
    seed); the time limit is a safety net. No plan within the budget: that step is PIBT's."""

    replan_every: int = setting(12,
        "lacam-lifelong: steps of each LaCAM plan executed before the next re-plan (k)")
    replan_node_limit: int = setting(20000,
        "lacam-lifelong: high-level LaCAM nodes per re-plan; no plan within it: PIBT's step")
    replan_refine_turns: int = setting(4,
        "lacam-lifelong: LaCAM* refinement turns after the first plan (0: the first plan)")
    replan_time_limit: float = setting(2.0,
        "lacam-lifelong: seconds per re-plan (a safety net; the node and turn budgets keep runs deterministic)")
    carry_priorities: bool = setting(True,
        "lacam-lifelong: each re-plan's PIBT priorities start from the steps since each agent's last goal "
        "(step-wise PIBT's precedence kept across re-plans)")
    release_arrivals: bool = setting(True,
        "lacam-lifelong: an agent that reaches its goal inside a window leaves the plan and heads for its next "
        "goal with PIBT around the planned moves until the next re-plan")
    window_check: bool = setting(False,
        "lacam-lifelong: at each re-plan also roll PIBT out for the window and execute whichever of the two "
        "makes more summed progress toward the current goals in it")

    def __post_init__(self) -> None:
        _check_bool(self, "carry_priorities")
        _check_bool(self, "release_arrivals")
        _check_bool(self, "window_check")
        _check_int(self, "replan_every", minimum=1)
        _check_int(self, "replan_node_limit", minimum=1)
        _check_int(self, "replan_refine_turns", minimum=0)
        _check_float(self, "replan_time_limit", exclusive_minimum=0.0)


@dataclass(frozen=True)
class WindowLNSConfig:
    """``pibt-lns`` and ``railgun-lns`` (`railgun_policy.planners.lifelong.WindowLNS`): rolling-horizon planning
    for lifelong MAPF. Every ``lns_replan_every`` steps PIBT is rolled out ``lns_window`` steps toward the current
    goals, the window is refined by ``lns_rounds`` LNS re-plans of ``lns_subset`` agents (windowed space-time A*:
    an agent's cost is its arrival step, or the window plus its distance left at the window's end), and its first
    ``lns_replan_every`` steps are executed. Budgets are counts, so episodes are deterministic for a seed."""

    lns_window: int = setting(16, "pibt-lns: planning window (steps)")
    lns_replan_every: int = setting(1, "pibt-lns: steps of each refined window executed before the next re-plan")
    lns_rounds: int = setting(64, "pibt-lns: LNS re-plans per window (0: the PIBT window as it is)")
    lns_subset: int = setting(8, "pibt-lns: agents re-planned per LNS round")
    lns_expansions: int = setting(4000, "pibt-lns: space-time A* states expanded per agent before a round is given up")
    lns_warm_start: bool = setting(True,
        "pibt-lns: refine the previous window (shifted, extended by PIBT) instead of a fresh PIBT window when it "
        "is cheaper")

    def __post_init__(self) -> None:
        _check_int(self, "lns_window", minimum=1)
        _check_int(self, "lns_replan_every", minimum=1)
        _check_int(self, "lns_rounds", minimum=0)
        _check_int(self, "lns_subset", minimum=1)
        _check_int(self, "lns_expansions", minimum=1)
        _check_bool(self, "lns_warm_start")
        if self.lns_replan_every > self.lns_window:
            raise SettingsError(f"lns_replan_every ({self.lns_replan_every}) must not exceed lns_window "
                                f"({self.lns_window})")

    def policy_arguments(self) -> dict:
        """The keyword arguments of `railgun_policy.planners.lifelong.WindowLNS` (less ``seed``)."""
        return {"window": self.lns_window, "replan_every": self.lns_replan_every, "lns_rounds": self.lns_rounds,
                "subset_size": self.lns_subset, "max_expansions": self.lns_expansions,
                "warm_start": self.lns_warm_start}


def check_choices(obj: Any, error: type[ValueError] = SettingsError) -> None:
    """Raise ``error`` naming the first field of the settings dataclass ``obj`` whose value is not one of the
    field's ``choices`` (`setting` metadata)."""
    for f in dataclasses.fields(obj):
        choices = f.metadata.get("choices")
        value = getattr(obj, f.name)
        if value is None and f.default is None:  # a field whose default None means "chosen later"
            continue
        if choices is not None and value not in choices:
            raise error(f"{f.name} must be one of {tuple(choices)}, got {value!r}")


def _check_bool(obj: Any, name: str) -> None:
    if not isinstance(getattr(obj, name), bool):
        raise SettingsError(f"{name} must be True or False, got {getattr(obj, name)!r}")


def _check_int(obj: Any, name: str, minimum: int) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, int) and not (isinstance(value, float) and value.is_integer()):
        raise SettingsError(f"{name} must be a whole number, got {value!r}")
    if value < minimum:
        raise SettingsError(f"{name} must be >= {minimum}{' (0: off)' if minimum == 0 else ''}, got {value}")
    object.__setattr__(obj, name, int(value))


def _check_float(obj: Any, name: str, minimum: float | None = None, exclusive_minimum: float | None = None) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SettingsError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if minimum is not None and not value >= minimum:
        raise SettingsError(f"{name} must be >= {minimum} (0: off), got {value}")
    if exclusive_minimum is not None and not value > exclusive_minimum:
        raise SettingsError(f"{name} must be > {exclusive_minimum}, got {value}")
    object.__setattr__(obj, name, value)


# ------------------------------------------------------------------------------------------ command-line flags

T = TypeVar("T")


def _option(f: dataclasses.Field) -> str:
    return f.metadata.get("option") or "--" + f.name.replace("_", "-")


def _json_object(text: str) -> dict:
    """A flag's JSON object text as a dict (`argparse.ArgumentTypeError` naming the problem otherwise)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not valid JSON ({exc.msg} at character {exc.pos}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object such as '{{\"density\": 0.2}}', got {text!r}")
    return value


def _field_kind(hint: Any) -> tuple[Any, type | None]:
    """The type of a flag's value(s) (``X | None``: ``X``) and the sequence type of a field that holds several
    (``tuple[X, ...]``, ``list[X]``; else None)."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1:
            hint = args[0]
    origin = typing.get_origin(hint)
    if origin in (tuple, list):
        return (typing.get_args(hint) or (str,))[0], origin
    return origin or hint, None


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return dataclasses.MISSING


def add_arguments(parser: argparse.ArgumentParser | argparse._ArgumentGroup, cls: type, skip: tuple[str, ...] = (),
                  defaults: dict | None = None) -> None:
    """One flag per field of the settings dataclass ``cls`` (nested settings dataclasses: their fields'
    flags), except the fields in ``skip``. The argparse destination is the field name; ``defaults``
    overrides the field defaults shown and used by this parser.

    The field's type gives the flag's: a bool that defaults to False is ``--name``, one that defaults to True
    ``--no-name``; ``X | None`` takes an ``X``; ``tuple[X, ...]`` one or more; ``dict`` a JSON object; a
    field without a default is a required flag. Help, name and choices come from the field's metadata
    (`setting`)."""
    defaults = defaults or {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        default = defaults.get(f.name, _default(f))
        if dataclasses.is_dataclass(default):
            inner = {g.name: getattr(default, g.name) for g in dataclasses.fields(default)}
            add_arguments(parser, type(default), skip, {**inner, **defaults})
            continue
        meta = f.metadata
        help_text = meta.get("help", "")
        extra = tuple(meta.get("flags", ()))
        if hints[f.name] is bool:
            if default:
                parser.add_argument(meta.get("option") or "--no-" + f.name.replace("_", "-"), *extra, dest=f.name,
                                    action="store_false", help=f"{help_text} (on by default; this flag turns it off)")
            else:
                parser.add_argument(_option(f), *extra, dest=f.name, action="store_true", help=help_text)
            continue
        kind, sequence = _field_kind(hints[f.name])
        kwargs: dict[str, Any] = {"dest": f.name, "type": meta.get("type") or (_json_object if kind is dict else kind)}
        if default is dataclasses.MISSING:
            kwargs["required"] = True
        else:
            kwargs["default"] = default
            if default not in (None, (), []):
                help_text += f" (default {json.dumps(default) if isinstance(default, dict) else default})"
        kwargs["help"] = help_text
        if sequence is not None:
            kwargs["nargs"] = "+"
        for key in ("choices", "metavar"):
            if key in meta:
                kwargs[key] = meta[key]
        if "option" in meta and "metavar" not in meta and "choices" not in meta:
            kwargs["metavar"] = meta["option"].lstrip("-").replace("-", "_").upper()
        parser.add_argument(_option(f), *extra, **kwargs)


def from_arguments(cls: type[T], args: argparse.Namespace, **overrides: Any) -> T:
    """The settings dataclass ``cls`` from a namespace parsed with `add_arguments` (fields without a flag
    keep their defaults; ``overrides`` win; several values of a ``tuple`` field become a tuple)."""
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if f.name in overrides:
            values[f.name] = overrides[f.name]
            continue
        default = _default(f)
        if dataclasses.is_dataclass(default):
            values[f.name] = from_arguments(type(default), args)
        elif hasattr(args, f.name):
            value = getattr(args, f.name)
            if _field_kind(hints[f.name])[1] is tuple and isinstance(value, list):
                value = tuple(value)
            elif isinstance(value, (dict, list)):
                value = type(value)(value)  # not the parser's default object
            values[f.name] = value
    return cls(**values)
