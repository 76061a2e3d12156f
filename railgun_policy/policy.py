"""`RailgunPolicy`: the U-Net behind one interface for scripts, evaluation, supervised training and RL.

A *state* is anything `railgun_env.baselines.as_agent_state` reads: a `railgun_env.Simulator` or a Railgun
env (its instance, current positions and goals), an observation dict of the Gymnasium envs (``"map"`` with
obstacles in channel 0, ``"positions"``, ``"goals"``), or a tuple ``(obstacles, positions, goals)``.

``logits(state) -> (5, H, W)``. With ``symmetries=8`` (or 4) the logits are a test-time ensemble: the mean
log-probabilities of the U-Net over the symmetries of the square of the input (each mapped back),
renormalised, from one batched pass. Moves off the map or into obstacles are masked.

Actions come from an `Episode` (``policy.episode(shield=ShieldConfig(...), sampling=SamplingConfig(...),
seed=...)``), which holds the settings and the per-episode state: with a `ShieldConfig` the actions go through
PIBT with the policy's preferences (CS-PIBT, Veerapaneni et al. 2024) and are collision-free; with
``shield=None`` they are the raw per-agent actions, which the simulator then resolves with its collision
system (as in the paper). ``policy.reset(seed)`` / ``policy.act(state, shield=..., sampling=...)`` play one
episode held by the policy, for scripts.

Checkpoints are folders with ``model.safetensors`` and ``config.json`` (model config, feature set name and
version, package version); loading refuses a feature set or model that does not match.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from railgun_env.baselines import AgentState, as_agent_state
from railgun_env.distance import distance_store
from railgun_env.files import atomic_write, atomic_write_text
from railgun_env.grid import NUM_ACTIONS

from .features import (
    gather_agent_logits,
    get_feature_set,
    inverse_symmetry,
    legal_action_mask,
    transform_features,
    transform_logits,
)
from .planners.pibt import (
    distance_preferences_kernel,
    initial_priorities,
    neighbor_table,
    pibt_step,
    preferences_from_scores,
    update_priorities,
)
from .planners.push_cost import PushPrices
from .planners.rescue import RescueRule
from .settings import SamplingConfig, ShieldConfig
from .unet import UNet, UNetConfig, tiled_forward

CHECKPOINT_FORMAT = "railgun-checkpoint-v1"
PRECISIONS = ("auto", "bf16", "fp32")
"""U-Net arithmetic: bfloat16 autocast with channels-last tensors, float32, or ``"auto"``: bf16 where the device
computes it natively (`native_bf16`), else fp32."""
SYMMETRY_ENSEMBLES = (1, 4, 8)
"""Test-time ensembles `RailgunPolicy` offers: 1 (off), 4 (the rotations), 8 (rotations and reflections)."""
SHIPPED_WEIGHTS = Path(__file__).resolve().parent / "weights" / "default"
"""Folder of the pretrained checkpoint shipped inside the package (the default of MAPF runs)."""
SHIPPED_LIFELONG_WEIGHTS = Path(__file__).resolve().parent / "weights" / "lifelong"
"""The second shipped model, fine-tuned on lifelong labels (docs/lifelong.md): the default of lifelong runs."""
SHIPPED_NAMES = {"shipped": SHIPPED_WEIGHTS, "shipped-lifelong": SHIPPED_LIFELONG_WEIGHTS}
"""Names of the shipped checkpoints, accepted wherever a checkpoint folder is."""


def shipped_checkpoint(mode: str = "mapf") -> str:
    """The name of the shipped checkpoint for ``mode``: ``"shipped-lifelong"`` for lifelong runs (``"lmapf"``)
    when this installation has it, else ``"shipped"``."""
    lifelong = mode == "lmapf" and (SHIPPED_LIFELONG_WEIGHTS / "model.safetensors").exists()
    return "shipped-lifelong" if lifelong else "shipped"


def native_bf16(device: str | torch.device) -> bool:
    """Whether ``device`` computes bfloat16 natively: a CUDA GPU that supports it, or a CPU with AVX-512 BF16 or
    AMX. Elsewhere bf16 autocast is emulated: on an AVX2-only CPU a training step of the ``small`` U-Net took about
    14x longer than in float32 (docs/training.md)."""
    device = torch.device(device)
    if device.type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    if device.type == "cpu":
        checks = (getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported"))
        return any(bool(check()) for check in checks if check is not None)
    return False


def resolve_precision(precision: str, device: str | torch.device | None = None) -> str:
    """``"bf16"`` or ``"fp32"``: ``precision`` itself, or for ``"auto"`` bf16 where ``device`` (None: CUDA if
    available, else the CPU) computes it natively. Raises ValueError for another name."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision != "auto":
        return precision
    return "bf16" if native_bf16(device or ("cuda" if torch.cuda.is_available() else "cpu")) else "fp32"


def checkpoint_label(path: str | Path | None) -> str:
    """How results name a checkpoint: its `SHIPPED_NAMES` name (None: ``"shipped"``), else its resolved path."""
    if path is None or str(path) in SHIPPED_NAMES:
        return str(path or "shipped")
    return str(Path(path).resolve())


def checkpoint_folder(path: str | Path | None) -> Path:
    """The folder of a checkpoint: a path, a name of `SHIPPED_NAMES`, or None (the default shipped weights)."""
    if path is None:
        return SHIPPED_WEIGHTS
    return SHIPPED_NAMES.get(str(path), Path(path))


MAX_PASS_CELLS = 1 << 19
"""Maps with more padded cells than this (e.g. beyond 512x1024) run the U-Net in row bands (`tiled_forward`) unless
`RailgunPolicy` is given ``band_rows``; the whole-map pass's activations grow with the map."""

def distance_log_bias(move_dist: np.ndarray, distance_weight: float) -> np.ndarray:
    """The log of the shield's distance bias, ``(N, 5)``: ``-w * delta``, delta in {-1, 0, +1} the change of each
    agent's distance to its goal by the action, from ``move_dist`` ``(N, 5)`` (distance after each action, inf
    where blocked; blocked actions get 0)."""
    delta = np.where(np.isfinite(move_dist), np.clip(move_dist - move_dist[:, :1], -1.0, 1.0), 0.0)
    return -distance_weight * delta


def distance_biased(probs: np.ndarray, move_dist: np.ndarray, distance_weight: float) -> np.ndarray:
    """The shield's distance bias: ``probs`` ``(N, 5)`` times ``exp(distance_log_bias(move_dist, w))`` (blocked
    actions keep their probability). ``distance_weight`` w = 0 returns ``probs``."""
    if distance_weight <= 0:
        return probs
    return probs * np.exp(distance_log_bias(move_dist, distance_weight))


def _log_softmax(logits: np.ndarray) -> np.ndarray:
    """Log-probabilities over the action axis (axis 0) of ``(5, H, W)`` logits."""
    shifted = logits - logits.max(axis=0, keepdims=True)
    return shifted - np.log(np.exp(shifted).sum(axis=0, keepdims=True))


class CheckpointError(ValueError):
    """A checkpoint folder that is missing, corrupt, or does not match this package."""


def _as_state(state: Any) -> AgentState:
    """Read a state with `railgun_env.baselines.as_agent_state`; attach the grid's distance store when it has none."""
    s = as_agent_state(state)
    if s.distances is None:
        s.distances = distance_store(s.obstacles)
    return s


def padded_shape(shape: tuple[int, int], multiple: int) -> tuple[int, int]:
    """``(H, W)`` rounded up to multiples of ``multiple`` (the size the U-Net runs at)."""
    h, w = shape
    return (h + (-h) % multiple, w + (-w) % multiple)


class RailgunPolicy:
    """A U-Net with its feature set, on a device. See the module docstring for states and modes."""

    def __init__(self, model: UNet, feature_set: str | None = None, device: str | torch.device | None = None,
                 meta: dict | None = None, precision: str = "fp32", symmetries: int = 1,
                 band_rows: int | None = None) -> None:
        self.feature_set = get_feature_set(feature_set)
        if model.config.in_channels != self.feature_set.num_channels:
            raise CheckpointError(
                f"model takes {model.config.in_channels} input channels, feature set {self.feature_set.name!r} "
                f"has {self.feature_set.num_channels}"
            )
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.precision = resolve_precision(precision, self.device)
        """``"bf16"`` or ``"fp32"`` (``"auto"`` resolved for this device)."""
        if symmetries not in SYMMETRY_ENSEMBLES:
            raise ValueError(f"symmetries must be one of {SYMMETRY_ENSEMBLES}, got {symmetries!r}")
        self.symmetries = int(symmetries)
        if band_rows is not None and band_rows < 1:
            raise ValueError(f"band_rows must be >= 1 (or None: automatic), got {band_rows}")
        self.band_rows = band_rows
        self.model = model.to(self.device).eval()
        if self.precision == "bf16":
            self.model = self.model.to(memory_format=torch.channels_last)
        self.meta = dict(meta or {})
        self._nbr: np.ndarray | None = None
        self._nbr_key: tuple | None = None
        self.current_episode: Episode | None = None
        """The episode `act` plays (started by `reset`, or by the first `act`)."""

    # ------------------------------------------------------------------ construction and checkpoints
    @classmethod
    def from_preset(cls, preset: str = "small", feature_set: str | None = None, device=None, seed: int = 0) -> "RailgunPolicy":
        """A freshly initialised policy (seeded weights)."""
        fs = get_feature_set(feature_set)
        torch.manual_seed(seed)
        model = UNet(UNetConfig.preset(preset, in_channels=fs.num_channels, obstacle_channel=fs.obstacle_channel))
        return cls(model, fs.name, device, meta={"preset": preset})

    @classmethod
    def from_pretrained(cls, path: str | Path | None = None, device=None, precision: str = "fp32",
                        symmetries: int = 1, band_rows: int | None = None) -> "RailgunPolicy":
        """Load a checkpoint folder (``None`` or ``"shipped"``: the weights shipped with the package,
        ``"shipped-lifelong"``: the shipped lifelong model, `SHIPPED_NAMES`). ``precision="bf16"``
        runs the U-Net under bfloat16 autocast (faster on CPUs with AMX / AVX-512 BF16, far slower on others;
        logits differ slightly), ``"auto"`` where the device computes bf16 natively (`resolve_precision`);
        ``symmetries``: the test-time symmetry ensemble (1: off, 4 or 8; see the module docstring);
        ``band_rows``: run the U-Net in row bands of this many rows (bounded memory on large maps; None: only
        maps beyond `MAX_PASS_CELLS`, see `railgun_policy.unet.tiled_forward`)."""
        folder = checkpoint_folder(path)
        config, state = load_checkpoint(folder)
        fs = get_feature_set(config["feature_set"]["name"])
        if fs.spec() != config["feature_set"]:
            raise CheckpointError(
                f"checkpoint {folder} was trained with feature set {config['feature_set']}, "
                f"this package's {fs.name!r} is {fs.spec()}"
            )
        model = UNet(UNetConfig.from_dict(config["model"]))
        try:
            model.load_state_dict(state, strict=True)
        except RuntimeError as exc:
            raise CheckpointError(f"checkpoint {folder}: weights do not match the model config: {exc}") from exc
        return cls(model, fs.name, device, meta=config, precision=precision, symmetries=symmetries, band_rows=band_rows)

    def save(self, folder: str | Path, extra: dict | None = None) -> Path:
        """Write ``model.safetensors`` + ``config.json`` into ``folder`` (atomically, file by file)."""
        cfg = {**self.meta, **(extra or {})}
        return save_checkpoint(folder, self.model, self.feature_set.name, cfg)

    # ------------------------------------------------------------------ inference
    def features(self, state) -> np.ndarray:
        """``(C, H, W)`` float32 input features of a state."""
        s = _as_state(state)
        return self.feature_set.build(s.obstacles, s.positions, s.goals, s.distances, active=s.active)

    @torch.no_grad()
    def logits(self, state) -> np.ndarray:
        """``(5, H, W)`` float32 action logits of a state; a list of states gives a list of such arrays from
        one U-Net pass (their maps must share one padded size, see `padded_shape`)."""
        states = state if isinstance(state, list) else [state]
        feats = [self.features(s) for s in states]
        shapes = {padded_shape(f.shape[1:], self.model.config.multiple) for f in feats}
        if len(shapes) != 1:
            raise ValueError(f"a batch of states needs maps of one padded size, got {sorted(shapes)}")
        if self.symmetries == 1:
            crops = self._forward(feats)
        else:  # the ensemble: every symmetry image of every state in one pass, log-probabilities mapped back
            k = self.symmetries
            images = [transform_features(f, sym, self.feature_set) if sym else f for f in feats for sym in range(k)]
            outs = self._forward(images)
            crops = []
            for b in range(len(feats)):
                acc = np.zeros((NUM_ACTIONS,) + feats[b].shape[1:], dtype=np.float64)
                for sym in range(k):
                    lg = _log_softmax(outs[b * k + sym].astype(np.float64))
                    acc += transform_logits(lg, inverse_symmetry(sym)) if sym else lg
                crops.append(_log_softmax(acc / k).astype(np.float32))
        return crops if isinstance(state, list) else crops[0]

    def _forward(self, feats: list[np.ndarray]) -> list[np.ndarray]:
        """The U-Net's ``(5, h, w)`` logits of each ``(C, h, w)`` input, one pass per padded size."""
        multiple = self.model.config.multiple
        groups: dict[tuple[int, int], list[int]] = {}
        for b, f in enumerate(feats):
            groups.setdefault(padded_shape(f.shape[1:], multiple), []).append(b)
        crops: list[np.ndarray | None] = [None] * len(feats)
        for (hp, wp), members in groups.items():
            xt = torch.from_numpy(self.padded_batch([feats[b] for b in members])).to(self.device)
            band = self.band_rows or (hp if hp * wp <= MAX_PASS_CELLS else max(1, MAX_PASS_CELLS // wp))
            if self.precision == "bf16":
                with torch.autocast(device_type=self.device.type, dtype=torch.bfloat16):
                    out = tiled_forward(self.model, xt.contiguous(memory_format=torch.channels_last), band)
            else:
                out = tiled_forward(self.model, xt, band)
            out = out.float().cpu().numpy()
            for j, b in enumerate(members):
                crops[b] = out[j, :, : feats[b].shape[1], : feats[b].shape[2]]
        return crops

    def padded_batch(self, feats: list[np.ndarray]) -> np.ndarray:
        """``(B, C, hp, wp)`` float32 input of ``(C, h, w)`` feature arrays whose maps share one padded size
        (`padded_shape`), padded as the U-Net pads a single input: obstacle channel 1, other channels 0."""
        hp, wp = padded_shape(feats[0].shape[1:], self.model.config.multiple)
        k_obs = self.feature_set.obstacle_channel
        x = np.zeros((len(feats), feats[0].shape[0], hp, wp), dtype=np.float32)
        for j, f in enumerate(feats):
            _, h, w = f.shape
            x[j, :, :h, :w] = f
            x[j, k_obs, h:, :] = 1.0
            x[j, k_obs, :, w:] = 1.0
        return x

    def agent_probabilities(self, state, temperature: float = 1.0, logits: np.ndarray | None = None) -> np.ndarray:
        """``(N, 5)`` action probabilities of the agents, illegal moves (off map, into obstacles) set to 0.
        ``logits`` ``(5, H, W)``: use these (e.g. from a batched `logits` call) instead of a forward pass."""
        if temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        s = _as_state(state)
        lg = self.logits(s) if logits is None else np.asarray(logits)
        logit = gather_agent_logits(lg, np.asarray(s.positions)).astype(np.float64) / temperature
        if not np.isfinite(logit).all():
            bad = np.flatnonzero(~np.isfinite(logit).all(axis=1))
            raise FloatingPointError(f"the U-Net gave non-finite logits (NaN or inf) for agents {bad[:5].tolist()}"
                                     f"{' ...' if bad.size > 5 else ''}: its weights are broken or overflow")
        legal = legal_action_mask(s.obstacles, s.positions)
        logit = np.where(legal, logit, -np.inf)
        logit -= logit.max(axis=1, keepdims=True)
        p = np.exp(logit)
        return p / p.sum(axis=1, keepdims=True)

    def episode(self, shield: ShieldConfig | bool | None = True, sampling: SamplingConfig | None = None,
                seed: int = 0) -> "Episode":
        """A new episode of this policy with fixed settings: ``shield`` (a `ShieldConfig`; True: its
        defaults; None or False: unshielded), ``sampling`` (None: `SamplingConfig` defaults) and the seed of
        its sampling stream. Episodes share the model and the per-grid caches, so several can run side by
        side; ``episode.reset(seed)`` / ``episode.act(state)`` make it a step-wise baseline (e.g. for
        `railgun_env.baselines.run_episode`)."""
        return Episode(self, _shield_config(shield), sampling or SamplingConfig(), seed)

    def reset(self, seed: int = 0) -> None:
        """Start a new episode for `act`, its sampling stream seeded with ``seed``."""
        self.current_episode = Episode(self, ShieldConfig(), SamplingConfig(), seed)

    def act(self, state, shield: ShieldConfig | bool | None = True, sampling: SamplingConfig | None = None,
            logits: np.ndarray | None = None) -> np.ndarray:
        """Per-agent actions ``(N,)`` int64 of a state, in the episode `reset` started (`current_episode`),
        with these settings for this step (see `episode` for ``shield`` and ``sampling``). ``logits``
        ``(5, H, W)``: precomputed logits of this state (see `logits` on a list of states)."""
        if self.current_episode is None:
            self.reset()
        ep = self.current_episode
        return ep._act(state, _shield_config(shield), (sampling or SamplingConfig()).resolved(shield not in (None, False)),
                       logits)

    def _neighbor_table(self, obstacles: np.ndarray) -> np.ndarray:
        key = (obstacles.shape, np.ascontiguousarray(obstacles).tobytes())
        if self._nbr_key != key:
            self._nbr, self._nbr_key = neighbor_table(obstacles), key
        return self._nbr


def _shield_config(shield: ShieldConfig | bool | None) -> ShieldConfig | None:
    """The resolved `ShieldConfig` of ``shield`` (True: the defaults; fields left None: one-shot MAPF's values,
    `ShieldConfig.resolved`)."""
    if shield is True:
        return ShieldConfig().resolved()
    if shield is None or shield is False:
        return None
    if not isinstance(shield, ShieldConfig):
        raise TypeError(f"shield must be a ShieldConfig, True or None, got {type(shield).__name__}")
    return shield.resolved()


@dataclass
class ShieldStep:
    """What one shielded `Episode.act` decided before PIBT planned the joint move: each agent's ``first_choice``
    ``(N,)`` (the head of its preference order, sampled from the policy's probabilities at the episode's
    temperature times the distance bias), ``log_bias`` ``(N, 5)`` (the log of that bias; zeros without it) and
    ``on_fallback`` ``(N,)`` bool (the agents whose order the progress fallback replaced by the distance order)."""

    first_choice: np.ndarray
    log_bias: np.ndarray
    on_fallback: np.ndarray


@dataclass
class _ShieldState:
    """The shield's per-episode counters: each agent's goal at the last step, best distance to it and steps
    since that low (``patience``), the step until which it keeps distance preferences (``fallback_hold``),
    the team's steps without a new low and whether it is handed to pibt-aside (``team_patience``), the agents'
    last four positions and the step each agent may use the swap rule again (``swap_pause``)."""

    goals: np.ndarray
    best: np.ndarray
    stall: np.ndarray
    no_swap_until: np.ndarray
    hold_until: np.ndarray
    clock: int  # this episode's step: the state's clock, or the calls so far for states without one
    arrived: np.ndarray  # whether each agent has stood on its current goal (``team_patience``)
    team_idle: int = 0  # steps since any agent's distance reached a new low
    handed_off: bool = False  # the team plans as pibt-aside until a first arrival
    history: list = field(default_factory=list)
    history_t: int = -1
    rescue: RescueRule = field(default_factory=RescueRule)  # the rescue plans and the progress count they wait on


class Episode:
    """One episode of a `RailgunPolicy`: its settings (``shield``: a `ShieldConfig` or None, ``sampling``: a
    `SamplingConfig` with the temperature resolved) and its own state: the sampling stream, the shield's PIBT
    priorities and progress counters. ``reset(seed=None)`` restarts it (from its seed when None);
    ``act(state, logits=None) -> (N,)`` actions; ``last_step`` is the last shielded act's `ShieldStep` (what it
    chose before PIBT; None before the first).

    ``sampling.action_mode="sample"`` draws from the softmax (the shield's preference order is then sampled
    without replacement), ``"argmax"`` takes the most likely action (preferences sorted by probability).
    The shield's settings (`ShieldConfig`): ``distance_weight`` w: the preferences come from the policy's
    probabilities times ``exp(-w * delta)``, delta in {-1, 0, +1} the change of the agent's distance to its goal by
    the action (0: the policy alone). ``patience``: an agent whose distance to its goal has not reached a new low
    for this many steps gets PIBT's distance order as its preferences (ties by the policy's probabilities) until it
    does; with PIBT's priorities this keeps a stuck agent from waiting forever (0: off). ``fallback_hold``: after
    the fallback last fired for an agent it keeps the distance order for that many more steps (or until it reaches
    its goal), so a policy that keeps leading a free agent astray (one step back, one step forward) cannot hold it
    to a third of its speed. ``swap``: lacam3's swap rule inside PIBT, so two agents facing each other in a
    corridor exchange places instead of pushing each other back and forth. ``swap_pause``: an agent seen going back
    and forth between two cells off its goal (A, B, A, B) plans the next ``swap_pause`` steps without the swap rule:
    pushes and swap retreats can otherwise alternate forever in a corridor (0: never). ``step_aside``: an agent
    pushed by a higher-priority one takes, after the moves that bring it closer to its own goal, the moves off its
    pusher's way (`railgun_policy.planners.pibt_step`'s ``aside``). ``rule_switch``: an agent whose distance has not
    reached a new low for that many steps plans under the other step-aside rule (and switches back and forth every
    that many steps until it progresses), each switch raising its priority by a random amount, so a group in a
    livelock gets another rule and another order (0: off); with ``switch_fallback`` every other such period also
    hands the agent back to the policy's preferences (the fallback and its hold paused), since a group can livelock
    on distance orders too. ``push_cost`` prices entering the cells of agents settled on their goals in the
    cost-to-go behind the distance bias and the fallback (`planners.push_cost`); ``team_patience``: a team
    without a new low of any agent's distance for that many steps plans as pibt-aside until an agent first
    reaches its goal; ``rescue_patience``: after that many steps without a new low of the agents' summed distance,
    LaCAM* plans the configuration (``rescue_nodes``, ``rescue_refine_turns``) and the team follows the plan while
    the state is the planned one (``rescues`` and ``rescue_steps`` count the plans found and the steps they moved);
    ``rescue_deadline`` D: a plan is also asked for once the steps left (states from a simulator know the episode's
    limit) are at most D plus the farthest agent's distance, and ``rescue_fit`` plans it to the steps left. There
    are no rescue plans in states known to be lifelong (from a simulator with ``on_target="restart"``), whatever
    the settings: their goals change under a plan.
    A config's fields left None are resolved for one-shot MAPF (`ShieldConfig.resolved`).
    """

    def __init__(self, policy: RailgunPolicy, shield: ShieldConfig | None, sampling: SamplingConfig, seed: int = 0) -> None:
        self.policy = policy
        self.shield = shield.resolved() if shield is not None else None
        self.sampling = sampling.resolved(shield is not None)
        self.seed = seed
        self.reset()

    @property
    def rescues(self) -> int:
        """Rescue plans found this episode (``rescue_patience``)."""
        return 0 if self.state is None else self.state.rescue.plans

    @property
    def rescue_steps(self) -> int:
        """Steps of this episode whose actions came from a rescue plan."""
        return 0 if self.state is None else self.state.rescue.steps

    def reset(self, seed: int | None = None) -> None:
        """Start the episode again: the sampling stream from ``seed`` (None: this episode's seed), no priorities."""
        self.seed = self.seed if seed is None else seed
        self.rng = np.random.default_rng(self.seed)
        self.priorities: np.ndarray | None = None
        self.state: _ShieldState | None = None
        self.last_step: ShieldStep | None = None
        self._push_prices: PushPrices | None = None  # push_cost: the settled agents' clocks

    def act(self, state, logits: np.ndarray | None = None) -> np.ndarray:
        """Per-agent actions ``(N,)`` int64 (``logits`` ``(5, H, W)``: this state's, precomputed)."""
        return self._act(state, self.shield, self.sampling, logits)

    def _act(self, state, shield: ShieldConfig | None, sampling: SamplingConfig, logits: np.ndarray | None) -> np.ndarray:
        policy, rng = self.policy, self.rng
        s = _as_state(state)
        probs = policy.agent_probabilities(s, sampling.temperature, logits)
        positions = np.asarray(s.positions, dtype=np.int64)
        if shield is None:
            if sampling.action_mode == "argmax":
                return probs.argmax(axis=1).astype(np.int64)
            u = rng.random((len(probs), 1))
            return np.minimum((probs.cumsum(axis=1) < u).sum(axis=1), NUM_ACTIONS - 1).astype(np.int64)
        goals = np.asarray(s.goals, dtype=np.int64)
        nbr = policy._neighbor_table(s.obstacles)
        patience = shield.patience
        # each agent's distance to its goal after each action (for the distance bias and the progress fallback)
        needs_distances = shield.distance_weight > 0 or patience > 0 or shield.team_patience > 0
        move_dist = _move_distances(s, nbr, positions, goals) if needs_distances else None
        plain_move_dist = move_dist
        if shield.push_cost > 0 and move_dist is not None:
            if self._push_prices is None:
                self._push_prices = PushPrices(shield.push_cost, shield.push_radius)
            clock = s.t if s.t is not None else (self.state.clock + 1 if self.state is not None else 0)
            move_dist = self._push_prices.move_costs(s.distances, nbr, s.cells, s.goal_cells, clock, move_dist,
                                                     active=s.active, new_episode=s.t == 0)
        log_bias = np.zeros_like(probs)
        if shield.distance_weight > 0:
            log_bias = distance_log_bias(move_dist, shield.distance_weight)
            probs = probs * np.exp(log_bias)
        prefs = preferences_from_scores(probs, sample=sampling.action_mode == "sample", rng=rng)
        self.last_step = ShieldStep(first_choice=prefs[:, 0].copy(), log_bias=log_bias,
                                    on_fallback=np.zeros(len(positions), dtype=bool))
        dist_now = s.distances.cell_distances(s.goal_cells, s.cells)
        if self.priorities is None or len(self.priorities) != len(positions) or s.t == 0:
            self.priorities = initial_priorities(dist_now, rng)
            self.state = _ShieldState(goals=goals.copy(), best=dist_now.copy(), stall=np.zeros(len(goals), np.int64),
                                      no_swap_until=np.full(len(goals), -1, np.int64),
                                      hold_until=np.full(len(goals), -1, np.int64),
                                      clock=s.t if s.t is not None else 0, arrived=dist_now == 0)
            self.state.rescue.progress.update(int(dist_now.sum()))
        else:
            # an agent reached its goal if it stands on it, or (lifelong) if it was handed a new one
            st = self.state
            new_goal = (goals != st.goals).any(axis=1)
            reached = (positions == goals).all(axis=1) | new_goal
            self.priorities = update_priorities(self.priorities, reached)
            st.team_idle = 0 if (new_goal | (dist_now < st.best)).any() else st.team_idle + 1
            st.rescue.progress.update(int(dist_now.sum()), new_goal=bool(new_goal.any()))
            # a first arrival: on the goal for the first time, or (lifelong) the goal reached and replaced
            arrived_before = st.arrived & ~new_goal
            first_arrival = new_goal | ((dist_now == 0) & ~arrived_before)
            st.arrived = arrived_before | (dist_now == 0)
            if first_arrival.any() and st.handed_off:
                st.handed_off = False
                st.history.clear()  # (the swap pause's history has a gap)
            better = reached | (dist_now < st.best)
            st.best = np.where(better, dist_now, st.best)
            st.stall = np.where(better | (dist_now == 0), 0, st.stall + 1)
            st.hold_until[reached] = -1
            st.goals = goals.copy()
            st.clock = s.t if s.t is not None else st.clock + 1  # states without a clock count one step per call
        st = self.state
        if shield.rescue_patience > 0 and not s.lifelong:
            # the summed distance made no new low for rescue_patience steps: LaCAM* plans the configuration and
            # the team follows the plan (a failed plan waits another rescue_patience steps)
            # (or, with rescue_deadline, the steps left fall to the deadline plus the farthest agent's distance)
            steps_left = s.horizon - st.clock if s.horizon is not None else None
            live = dist_now if s.active is None else dist_now[np.asarray(s.active, dtype=bool)]
            actions = st.rescue.actions(s.obstacles, positions, goals, s.active, self.rng, shield.rescue_patience,
                                        shield.rescue_nodes, shield.rescue_refine_turns, shield.rescue_max_agents,
                                        shield.rescue_deadline, steps_left, int(live.max(initial=0)),
                                        shield.rescue_fit)
            if actions is not None:
                self.last_step.on_fallback = np.ones(len(positions), dtype=bool)
                return actions
        if shield.team_patience > 0 and (st.handed_off or st.team_idle >= shield.team_patience):
            # the team made no progress for team_patience steps: it plans as pibt-aside until an agent first
            # reaches its current goal (the per-agent rules above have had their turn)
            st.handed_off = True
            self.last_step.on_fallback = np.ones(len(positions), dtype=bool)
            tie = rng.random(plain_move_dist.shape)
            prefs = np.empty(plain_move_dist.shape, dtype=np.int64)
            distance_preferences_kernel(s.cells.astype(np.int32), nbr, plain_move_dist, tie, prefs)
            all_agents = np.ones(len(positions), dtype=bool)
            _, actions = pibt_step(s.obstacles, positions, prefs, self.priorities, goals=goals, distances=s.distances,
                                   swap=all_agents, nbr=nbr, aside=all_agents, active=s.active)
            return actions
        # the rule switch's other period: stalls rule_switch..2 rule_switch - 1, 3 rule_switch.., ...
        other_period = (st.stall // shield.rule_switch) % 2 == 1 if shield.rule_switch > 0 else None
        if patience > 0:
            stuck_now = st.stall >= patience
            if shield.fallback_hold > 0:  # (reaching the goal has cleared an agent's hold)
                st.hold_until[stuck_now] = st.clock + shield.fallback_hold
                stuck_now |= st.clock < st.hold_until
            if other_period is not None and shield.switch_fallback:
                stuck_now &= ~other_period  # that period goes back to the policy's order
            self.last_step.on_fallback = stuck_now
            stuck = np.flatnonzero(stuck_now)
            if len(stuck):
                # actions by ascending distance of the cell they lead to, ties by probability, blocked last
                key = move_dist[stuck] + 0.5 * (1.0 - probs[stuck])
                prefs[stuck] = np.argsort(key, axis=1, kind="stable")
        swap_mask = np.full(len(positions), bool(shield.swap))
        if shield.swap and shield.swap_pause > 0:
            swap_mask &= self._swap_allowed(st.clock, positions, goals, shield.swap_pause)
        aside_mask = np.full(len(positions), bool(shield.step_aside))
        if other_period is not None:
            # A group stuck in a livelock under one rule is seldom stuck under the other: an agent without
            # progress for rule_switch steps switches the step-aside rule, and again every rule_switch steps;
            # at each switch its priority rises by a random amount below rule_switch, which reorders the
            # stuck agents among themselves (their priorities otherwise all grow by one per step, in a fixed order)
            stall = st.stall
            aside_mask ^= other_period
            switching = (stall > 0) & (stall % shield.rule_switch == 0)
            if switching.any():
                self.priorities = self.priorities + np.where(switching, rng.random(len(stall)) * shield.rule_switch, 0.0)
        # the swap rule and stepping aside compare cost-to-go of adjacent cells (the store's codes); agents already
        # removed (on_target="finish") are off the map: PIBT plans the others, the removed ones wait
        _, actions = pibt_step(s.obstacles, positions, prefs, self.priorities, goals=goals, distances=s.distances,
                               swap=swap_mask, nbr=nbr, aside=aside_mask, active=s.active)
        return actions

    def _swap_allowed(self, t: int, positions: np.ndarray, goals: np.ndarray, pause: int) -> np.ndarray:
        """``(N,)`` bool: agents not paused from the swap rule; an agent whose last four cells were A, B, A, B
        (A != B, off its goal) is paused for the next ``pause`` steps."""
        st = self.state
        hist = st.history
        if st.history_t != t:  # one entry per time step, however often act is called
            hist.append(positions.copy())
            del hist[:-4]
            st.history_t = t
        if len(hist) == 4:  # (a new episode, or a new number of agents, starts a new history)
            a0, a1, a2, a3 = hist
            back_and_forth = (a3 == a1).all(1) & (a2 == a0).all(1) & (a3 != a2).any(1) & (a3 != goals).any(1)
            st.no_swap_until[back_and_forth] = t + pause
        return t >= st.no_swap_until


def _move_distances(s: AgentState, nbr: np.ndarray, positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """``(K, 5)`` float: each agent's distance to its goal after each action, inf where the move is blocked."""
    w = s.obstacles.shape[1]
    nxt = nbr[positions[:, 0] * w + positions[:, 1]]  # (K, 5) flat cells, -1 blocked
    d = s.distances.neighbour_costs(goals[:, 0] * w + goals[:, 1], positions[:, 0] * w + positions[:, 1])
    return np.where(nxt >= 0, d.astype(np.float64), np.inf)


# ---------------------------------------------------------------------------------------- checkpoint files


def save_checkpoint(folder: str | Path, model: UNet, feature_set: str, meta: dict | None = None) -> Path:
    """Write a checkpoint folder: ``model.safetensors`` and ``config.json``; returns the folder."""
    from safetensors.torch import save_file

    from . import __version__

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fs = get_feature_set(feature_set)
    config = {
        **(meta or {}),
        "format": CHECKPOINT_FORMAT,
        "railgun_version": __version__,
        "model": model.config.to_dict(),
        "feature_set": fs.spec(),
    }
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    atomic_write(folder / "model.safetensors", lambda tmp: save_file(state, str(tmp)))
    atomic_write_text(folder / "config.json", json.dumps(config, indent=2) + "\n")
    return folder


def load_checkpoint(folder: str | Path) -> tuple[dict, dict]:
    """Read ``(config, state_dict)`` of a checkpoint folder; `CheckpointError` naming the problem.

    The config is checked first (format, a valid U-Net config, a known feature set), then the tensor names and
    shapes in the weights file's header against those of the U-Net the config describes (built on torch's
    ``meta`` device, which allocates nothing), and only then are the weights read: a config that asks for a
    huge network, or weights of another one, fails before any large allocation."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    folder = Path(folder)
    cfg_path, weights = folder / "config.json", folder / "model.safetensors"
    if not cfg_path.exists() or not weights.exists():
        if folder in SHIPPED_NAMES.values():
            raise CheckpointError(f"no shipped weights in this installation ({folder}); pass a checkpoint path")
        raise CheckpointError(f"{folder} is not a checkpoint folder (needs config.json and model.safetensors)")
    try:
        config = json.loads(cfg_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"corrupt checkpoint config {cfg_path}: {exc}") from exc
    if not isinstance(config, dict):
        raise CheckpointError(f"corrupt checkpoint config {cfg_path}: not a JSON object")
    if config.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{cfg_path} has format {config.get('format')!r}, expected {CHECKPOINT_FORMAT!r}")
    for key in ("model", "feature_set"):
        if key not in config:
            raise CheckpointError(f"{cfg_path} lacks {key!r}")
    fs_spec = config["feature_set"]
    if not isinstance(fs_spec, dict) or not isinstance(fs_spec.get("name"), str):
        raise CheckpointError(f"{cfg_path}: 'feature_set' must be an object with a 'name', got {fs_spec!r}")
    try:
        get_feature_set(fs_spec["name"])
    except ValueError as exc:
        raise CheckpointError(f"{cfg_path}: {exc}") from exc
    try:
        model_config = UNetConfig.from_dict(config["model"])
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f"{cfg_path}: bad 'model' config: {exc}") from exc
    try:
        stored = _safetensors_shapes(weights)
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"corrupt checkpoint weights {weights}: {exc}") from exc
    with torch.device("meta"):
        expected = {k: tuple(v.shape) for k, v in UNet(model_config).state_dict().items()}
    if stored != expected:
        missing, extra = sorted(set(expected) - set(stored)), sorted(set(stored) - set(expected))
        wrong = [k for k in expected if k in stored and stored[k] != expected[k]]
        detail = (f"missing {missing[:3]}" if missing else f"unexpected {extra[:3]}" if extra
                  else f"{wrong[0]} is {list(stored[wrong[0]])}, the config needs {list(expected[wrong[0]])}")
        raise CheckpointError(f"checkpoint {folder}: weights do not match the model config: {detail}")
    try:
        state = load_file(str(weights))
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"corrupt checkpoint weights {weights}: {exc}") from exc
    broken = [k for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if broken:
        raise CheckpointError(f"checkpoint weights {weights}: {len(broken)} tensors hold NaN or inf (first: {broken[0]})")
    return config, state


def _safetensors_shapes(path: Path) -> dict[str, tuple[int, ...]]:
    """Tensor name -> shape from a safetensors file's header (no tensor data is read)."""
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        return {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
