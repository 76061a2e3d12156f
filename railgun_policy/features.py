"""Policy input features: named, versioned feature sets that turn a MAPF state into a ``(C, H, W)`` map.

A *state* is: ``obstacles`` ``(H, W)`` bool (True = blocked), ``positions`` ``(N, 2)`` and ``goals`` ``(N, 2)``
int (row, col), and the agents' cost-to-go, either as distance fields ``(N, H, W)`` int32 to each agent's goal
(`railgun_env.distance.distance_fields`, `UNREACHABLE` on obstacles / unreachable cells; small maps), a
`railgun_env.DistanceStore` of the grid, or already gathered *neighbour costs* ``(N, 5)``: the cost-to-go at
the agent's cell and at the cells reached by its four moves (see `neighbour_costs`). Only those five values per
agent are ever read, so the work is O(N + H*W), never O(N*H*W).

Feature sets are registered by name (`FEATURE_SETS`, `get_feature_set`); each has a version, channel names, the
obstacle channel (the channel a model pads with 1) and the way its channels transform under the 8 symmetries
of the square (plain scalar maps, 2-vectors, or per-move groups). Agents with ``active[i] == False`` (POGEMA's
``on_target="finish"``) are left out of every channel. If two agents stand on one cell (an invalid state) the
higher index wins.

``paper`` (version 1), the 6 channels of RAILGUN (Tang et al., 2025), with these choices:
  0 ``obstacle``     1 on blocked cells, 0 elsewhere.
  1 ``agent_index``  (i + 1) / N at agent i's cell (N = number of agents, active or not), 0 elsewhere.
  2 ``goal_index``   (i + 1) / N at agent i's goal cell; when goals share a cell (lifelong MAPF) the largest
                     index wins. A goal may lie under another agent: the channels are independent.
  3 ``cost``         d / (H + W) at agent i's cell, d = its BFS cost-to-goal; -1 if its goal is unreachable
                     (no 2048 sentinel). 0 elsewhere.
  4 ``grad_dx``      column step of the move that lowers the cost (right = +1, left = -1), at the agent's cell.
  5 ``grad_dy``      row step of that move (down = +1, i.e. row + 1; up = -1).
     On a 4-connected grid every free neighbour's cost differs from the agent's by exactly one, so "lowers the
     most" means "lowers". Ties (several lowering moves; the authors broke them at random) are broken
     deterministically: (1) prefer a move along the axis with the larger remaining offset |goal - position|,
     (2) then a move whose sign agrees with the offset on its axis, (3) then the fixed order up, down, left,
     right. At the goal, or with an unreachable goal, the gradient is (0, 0). Rules (1)-(2) commute with the
     symmetries of the square; rule (3) cannot, so after a symmetry the gradient may name the other of two
     tied moves (e.g. |offset_row| == |offset_col|). The ``railgun_v1`` set avoids this by design.

``railgun_v1`` (version 1, the default `DEFAULT_FEATURE_SET`), built so that a U-Net can read a good action at
the agent's cell and see its neighbourhood's traffic; every channel transforms exactly under the symmetries:
  0 ``obstacle``     1 on blocked cells.
  1 ``agent``        1 at every agent's cell (agent density is what a convolution sees as congestion).
  2 ``at_goal``      1 at the cell of every agent standing on its goal.
  3-6 ``move_up``, ``move_down``, ``move_left``, ``move_right``: at the agent's cell, the effect of that move
                     on its cost-to-go: -1 lowers, +1 raises, 0 impossible (off the map or into an obstacle) or
                     the goal is unreachable.
  7 ``cost``         log(1 + d) / log(1 + H + W) at the agent's cell (-1 if unreachable): a bounded-ish
                     priority signal (far agents matter more) that does not blow up on long maze paths.
  8 ``goal``         1 at every cell that is some agent's goal (where agents will stop and stay).
  9 ``goal_drow``, 10 ``goal_dcol``: at the agent's cell, the straight offset to its goal divided by max(H, W)
                     (a 2-vector in [-1, 1]; which way the goal lies, even where the path winds).
  11 ``demand``      per cell, the number of agents (0..4) for which moving into it lowers their cost, / 4:
                     the cells that several agents want next, i.e. where conflicts are about to happen.

Symmetries: ``sym`` in 0..7 is "flip the columns if sym >= 4, then rotate counter-clockwise (sym % 4) times"
(numpy's ``rot90`` convention), see `transform_grid`, `transform_positions`, `transform_actions`,
`transform_features` and `augment`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from railgun_env.distance import UNREACHABLE, DistanceStore
from railgun_env.grid import MOVES, NUM_ACTIONS

__all__ = [
    "DEFAULT_FEATURE_SET",
    "FEATURE_SETS",
    "FeatureError",
    "FeatureSet",
    "NUM_SYMMETRIES",
    "TRANSFORMED_ACTION",
    "augment",
    "build_features",
    "build_features_batch",
    "features_from_simulator",
    "gather_agent_logits",
    "get_feature_set",
    "inverse_symmetry",
    "legal_action_mask",
    "neighbour_costs",
    "register_feature_set",
    "transform_actions",
    "transform_features",
    "transform_grid",
    "transform_logits",
    "transform_positions",
]

NUM_SYMMETRIES = 8


class FeatureError(ValueError):
    """Bad input to a feature builder or helper (shapes, cells off the map, unknown feature set)."""


# --------------------------------------------------------------------------------------------- state checks
def _check_state(obstacles, positions, goals, active) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    obs = np.asarray(obstacles)
    if obs.ndim != 2 or obs.shape[0] == 0 or obs.shape[1] == 0:
        raise FeatureError(f"obstacles must be a non-empty (H, W) array, got shape {obs.shape}")
    obs = obs.astype(bool, copy=False)
    pos = _as_cells(positions, "positions")
    gl = _as_cells(goals, "goals")
    if gl.shape != pos.shape:
        raise FeatureError(f"{pos.shape[0]} positions but {gl.shape[0]} goals")
    _check_cells(obs[None], np.zeros(pos.shape[0], np.int64), pos, gl)
    if active is None:
        act = np.ones(pos.shape[0], dtype=bool)
    else:
        act = np.asarray(active, dtype=bool)
        if act.shape != (pos.shape[0],):
            raise FeatureError(f"active must have shape ({pos.shape[0]},), got {act.shape}")
    return obs, pos, gl, act


def _check_cells(obs: np.ndarray, batch: np.ndarray, positions: np.ndarray, goals: np.ndarray) -> None:
    """Agents' cells and goals must lie on the map and off obstacles: ``obs (B, H, W)``, agent k in state
    ``batch[k]`` (the state is named in the error when there are several)."""
    nb, h, w = obs.shape
    for what, cells in (("position", positions), ("goal", goals)):
        bad = (cells[:, 0] < 0) | (cells[:, 0] >= h) | (cells[:, 1] < 0) | (cells[:, 1] >= w)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise FeatureError(f"{what} of agent {i} at {cells[i].tolist()} is outside the {h}x{w} map")
        on_obs = obs[batch, cells[:, 0], cells[:, 1]]
        if on_obs.any():
            i = int(np.flatnonzero(on_obs)[0])
            state = f" (state {int(batch[i])})" if nb > 1 else ""
            raise FeatureError(f"{what} of agent {i}{state} at {cells[i].tolist()} is on an obstacle")


def _block_obstacle_moves(costs: np.ndarray, obs: np.ndarray, batch: np.ndarray, positions: np.ndarray) -> None:
    """Set the costs ``(K, 5)`` of moves into obstacles to `UNREACHABLE` in place (``obs (B, H, W)``): they are
    never improvements, whatever the caller's fields hold there."""
    rr, cc, _ = _neighbour_cells(obs.shape[1:], positions)
    costs[:, 1:][obs[batch[:, None], rr[:, 1:], cc[:, 1:]]] = UNREACHABLE


def _as_cells(value, what: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise FeatureError(f"{what} must be an (N, 2) array of (row, col), got shape {arr.shape}")
    if arr.dtype.kind not in "iu":
        raise FeatureError(f"{what} must hold integers, got dtype {arr.dtype}")
    return arr.astype(np.int64, copy=False)


# --------------------------------------------------------------------------------------------- gathering
def _neighbour_cells(shape: tuple[int, int], positions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, cols (clipped into the map) and in-bounds mask of the 5 cells each action reaches: ``(N, 5)`` each."""
    h, w = shape
    rr = positions[:, 0:1] + MOVES[None, :, 0]
    cc = positions[:, 1:2] + MOVES[None, :, 1]
    inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    return np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1), inside


def legal_action_mask(obstacles: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """``(N, 5)`` bool: action a of agent i is legal if it stays on the map and off obstacles (wait always is).

    Other agents are ignored (conflicts are the simulator's / shield's business).
    """
    obs = np.asarray(obstacles, dtype=bool)
    if obs.ndim != 2:
        raise FeatureError(f"obstacles must be (H, W), got shape {obs.shape}")
    pos = _as_cells(positions, "positions")
    rr, cc, inside = _neighbour_cells(obs.shape, pos)
    legal = inside & ~obs[rr, cc]
    legal[:, 0] = True
    return legal


def neighbour_costs(
    distances: np.ndarray | DistanceStore,
    positions: np.ndarray,
    goals: np.ndarray | None = None,
) -> np.ndarray:
    """Cost-to-go of each agent at its cell and after each of its four moves: ``(N, 5)`` int64.

    Column a is the cost at the cell action a leads to (0 = the agent's own cell); moves off the map or into
    obstacles give `UNREACHABLE`. ``distances`` is either ``(N, H, W)`` fields (field i leads to agent i's goal)
    or the grid's `DistanceStore`, in which case ``goals`` ``(N, 2)`` picks each agent's
    field (no ``(N, H, W)`` stack is built).
    """
    pos = _as_cells(positions, "positions")
    n = pos.shape[0]
    if isinstance(distances, DistanceStore):
        if goals is None:
            raise FeatureError("neighbour_costs with a DistanceStore needs the agents' goals")
        gl = _as_cells(goals, "goals")
        if gl.shape[0] != n:
            raise FeatureError(f"{n} positions but {gl.shape[0]} goals")
        w = distances.width
        return distances.neighbour_costs(gl[:, 0] * w + gl[:, 1], pos[:, 0] * w + pos[:, 1])
    d = np.asarray(distances)
    if d.ndim != 3 or d.shape[0] != n:
        raise FeatureError(f"distances must be (N, H, W) with N = {n} agents, got shape {d.shape}")
    rr, cc, inside = _neighbour_cells(d.shape[1:], pos)
    out = d[np.arange(n)[:, None], rr, cc].astype(np.int64)
    out[~inside] = UNREACHABLE
    return out


def _costs_for(obs, pos, gl, distances, costs) -> np.ndarray:
    if costs is not None:
        c = np.asarray(costs)
        if c.shape != (pos.shape[0], NUM_ACTIONS):
            raise FeatureError(f"costs must be (N, 5) = ({pos.shape[0]}, 5), got shape {c.shape}")
        c = c.astype(np.int64)
    elif distances is not None:
        shape = distances.obstacles.shape if isinstance(distances, DistanceStore) else np.shape(distances)[1:]
        if len(shape) == 2 and tuple(shape) != obs.shape:
            raise FeatureError(f"distances are for a {shape[0]}x{shape[1]} map but the map is {obs.shape[0]}x{obs.shape[1]}")
        c = neighbour_costs(distances, pos, gl)
    else:
        raise FeatureError("give either distances (fields or a DistanceStore) or precomputed costs (N, 5)")
    _block_obstacle_moves(c, obs[None], np.zeros(pos.shape[0], np.int64), pos)
    return c


def _move_effect(costs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(reachable (N,), lowers (N, 4), raises (N, 4)) from neighbour costs (N, 5)."""
    d0 = costs[:, :1]
    reachable = costs[:, 0] < UNREACHABLE
    legal = costs[:, 1:] < UNREACHABLE
    lowers = legal & (costs[:, 1:] < d0) & reachable[:, None]
    raises = legal & (costs[:, 1:] > d0) & reachable[:, None]
    return reachable, lowers, raises


# --------------------------------------------------------------------------------------------- feature sets
@dataclass(frozen=True)
class _Agents:
    """The active agents of a batch of states, flattened: agent k belongs to state ``batch[k]``, where it is
    agent ``index[k]`` of ``count[k]``; ``costs`` are its neighbour costs ``(K, 5)``."""

    batch: np.ndarray
    positions: np.ndarray
    goals: np.ndarray
    costs: np.ndarray
    index: np.ndarray
    count: np.ndarray


Builder = Callable[[np.ndarray, np.ndarray, _Agents], None]
"""``builder(out (B,C,H,W) float32 zeroed, obstacles (B,H,W) bool, agents)`` fills ``out``; one implementation
serves a single state (B = 1) and a batch."""


@dataclass(frozen=True)
class FeatureSet:
    """A named, versioned recipe for ``(C, H, W)`` float32 policy inputs.

    ``vectors`` lists ``(row_channel, col_channel)`` pairs holding a 2-vector per cell; ``move_groups`` lists
    channel 4-tuples indexed by the moves (up, down, left, right). Both are remapped by `transform_features`;
    all other channels are plain maps.
    """

    name: str
    version: int
    channels: tuple[str, ...]
    builder: Builder = field(repr=False, compare=False)
    obstacle_channel: int = 0
    vectors: tuple[tuple[int, int], ...] = ()
    move_groups: tuple[tuple[int, int, int, int], ...] = ()
    description: str = ""

    @property
    def num_channels(self) -> int:
        return len(self.channels)

    def channel(self, name: str) -> int:
        """Index of the channel called ``name``."""
        try:
            return self.channels.index(name)
        except ValueError:
            raise FeatureError(f"feature set {self.name!r} has no channel {name!r}; channels: {self.channels}") from None

    def spec(self) -> dict:
        """JSON-able identity of this feature set (for checkpoints): name, version, channels, obstacle channel."""
        return {"name": self.name, "version": self.version, "channels": list(self.channels), "obstacle_channel": self.obstacle_channel}

    def build(
        self,
        obstacles: np.ndarray,
        positions: np.ndarray,
        goals: np.ndarray,
        distances: np.ndarray | DistanceStore | None = None,
        *,
        costs: np.ndarray | None = None,
        active: np.ndarray | None = None,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """The ``(C, H, W)`` float32 features of one state (see the module docstring for the inputs)."""
        obs, pos, gl, act = _check_state(obstacles, positions, goals, active)
        c = _costs_for(obs, pos, gl, distances, costs)
        idx = np.flatnonzero(act)
        agents = _Agents(np.zeros(idx.size, np.int64), pos[idx], gl[idx], c[idx], idx, np.full(idx.size, pos.shape[0]))
        out = self._output(out, (self.num_channels,) + obs.shape)
        self.builder(out[None], obs[None], agents)
        return out

    @staticmethod
    def _output(out: np.ndarray | None, shape: tuple) -> np.ndarray:
        """``out`` zeroed (after checking it is float32 of ``shape``), or a new zero array of ``shape``."""
        if out is None:
            return np.zeros(shape, dtype=np.float32)
        if out.shape != shape or out.dtype != np.float32:
            raise FeatureError(f"out must be float32 of shape {shape}, got {out.dtype} {out.shape}")
        out[...] = 0.0
        return out

    def build_flat(
        self,
        obstacles: np.ndarray,
        batch: np.ndarray,
        positions: np.ndarray,
        goals: np.ndarray,
        costs: np.ndarray,
        index: np.ndarray,
        count: np.ndarray,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Features ``(B, C, H, W)`` of B same-sized states given as one flat list of K agents (no Python loop
        over states): ``obstacles (B, H, W)``; per agent its state ``batch (K,)``, cell, goal, neighbour costs
        ``(K, 5)`` (`neighbour_costs`), and its ``index`` among the ``count`` agents of its state (only the
        ``paper`` set reads those two). Inactive agents are simply left out of the list."""
        obs = np.asarray(obstacles)
        if obs.ndim != 3 or 0 in obs.shape:
            raise FeatureError(f"obstacles must be a non-empty (B, H, W) array, got shape {obs.shape}")
        obs = obs.astype(bool, copy=False)
        nb, h, w = obs.shape
        pos, gl = _as_cells(positions, "positions"), _as_cells(goals, "goals")
        k = pos.shape[0]
        bi, ix, ct = (np.asarray(a, dtype=np.int64).reshape(-1) for a in (batch, index, count))
        c = np.asarray(costs)
        if gl.shape[0] != k or bi.shape[0] != k or ix.shape[0] != k or ct.shape[0] != k or c.shape != (k, NUM_ACTIONS):
            raise FeatureError(f"positions ({k}), goals, batch, index, count and costs (K, 5) must describe the same "
                               f"agents; got {gl.shape[0]}, {bi.shape[0]}, {ix.shape[0]}, {ct.shape[0]} and {c.shape}")
        if k and (bi.min() < 0 or bi.max() >= nb):
            raise FeatureError(f"batch indices must be in 0..{nb - 1}")
        _check_cells(obs, bi, pos, gl)
        c = c.astype(np.int64)
        _block_obstacle_moves(c, obs, bi, pos)
        out = self._output(out, (nb, self.num_channels, h, w))
        self.builder(out, obs, _Agents(bi, pos, gl, c, ix, ct))
        return out


FEATURE_SETS: dict[str, FeatureSet] = {}
DEFAULT_FEATURE_SET = "railgun_v1"


def register_feature_set(fs: FeatureSet, overwrite: bool = False) -> FeatureSet:
    """Add ``fs`` to `FEATURE_SETS` (refuses to replace an existing name unless ``overwrite``)."""
    if fs.name in FEATURE_SETS and not overwrite:
        raise FeatureError(f"feature set {fs.name!r} is already registered")
    if not 0 <= fs.obstacle_channel < fs.num_channels:
        raise FeatureError(f"obstacle_channel {fs.obstacle_channel} outside 0..{fs.num_channels - 1}")
    FEATURE_SETS[fs.name] = fs
    return fs


def get_feature_set(name: str | FeatureSet | None = None) -> FeatureSet:
    """Look up a feature set by name (None: the default); a `FeatureSet` is returned as is."""
    if isinstance(name, FeatureSet):
        return name
    key = DEFAULT_FEATURE_SET if name is None else name
    try:
        return FEATURE_SETS[key]
    except KeyError:
        raise FeatureError(f"unknown feature set {key!r}; known: {sorted(FEATURE_SETS)}") from None


def _paper_gradient(pos: np.ndarray, gl: np.ndarray, lowers: np.ndarray) -> np.ndarray:
    """Action (1..4) of the tie-broken lowering move per agent, 0 where none lowers: ``(N,)``."""
    off = gl - pos  # (N, 2) row, col offsets
    ar, ac = np.abs(off[:, 0]), np.abs(off[:, 1])
    moves = MOVES[1:]  # (4, 2)
    on_row_axis = moves[:, 0] != 0  # up, down move along rows
    axis_pref = np.where(on_row_axis[None, :], (ar > ac)[:, None], (ac > ar)[:, None])
    sign = np.where(on_row_axis[None, :], np.sign(off[:, 0])[:, None] * moves[None, :, 0], np.sign(off[:, 1])[:, None] * moves[None, :, 1])
    score = 100 * axis_pref.astype(np.int64) + 10 * (sign > 0) - np.arange(4)[None, :]
    score = np.where(lowers, score, np.iinfo(np.int64).min)
    best = np.argmax(score, axis=1) + 1
    return np.where(lowers.any(axis=1), best, 0)


def _build_paper(out, obs, agents: _Agents) -> None:
    h, w = obs.shape[1:]
    out[:, 0] = obs
    if agents.batch.size == 0:
        return
    b, p, g, c = agents.batch, agents.positions, agents.goals, agents.costs
    pr, pc = p[:, 0], p[:, 1]
    value = ((agents.index + 1) / agents.count).astype(np.float32)
    order = np.argsort(agents.index, kind="stable")  # on an (invalid) shared cell the largest index is written last
    out[b[order], 1, pr[order], pc[order]] = value[order]
    np.maximum.at(out, (b, 2, g[:, 0], g[:, 1]), value)
    reachable, lowers, _ = _move_effect(c)
    out[b, 3, pr, pc] = np.where(reachable, c[:, 0] / float(h + w), -1.0)
    a = _paper_gradient(p, g, lowers)
    out[b, 4, pr, pc] = MOVES[a, 1]
    out[b, 5, pr, pc] = MOVES[a, 0]


def _build_railgun_v1(out, obs, agents: _Agents) -> None:
    nb, h, w = obs.shape
    out[:, 0] = obs
    if agents.batch.size == 0:
        return
    b, p, g, c = agents.batch, agents.positions, agents.goals, agents.costs
    pr, pc = p[:, 0], p[:, 1]
    out[b, 1, pr, pc] = 1.0
    at_goal = (p == g).all(axis=1)
    out[b[at_goal], 2, pr[at_goal], pc[at_goal]] = 1.0
    reachable, lowers, raises = _move_effect(c)
    effect = raises.astype(np.float32) - lowers.astype(np.float32)  # (n, 4): -1 lowers, +1 raises, 0 impossible
    for k in range(4):
        out[b, 3 + k, pr, pc] = effect[:, k]
    cost = np.log1p(np.minimum(c[:, 0], UNREACHABLE - 1).astype(np.float64)) / np.log1p(h + w)
    out[b, 7, pr, pc] = np.where(reachable, cost, -1.0)
    out[b, 8, g[:, 0], g[:, 1]] = 1.0
    scale = float(max(h, w))
    out[b, 9, pr, pc] = (g[:, 0] - pr) / scale
    out[b, 10, pr, pc] = (g[:, 1] - pc) / scale
    # demand: each lowering move of each agent adds 1/4 to the cell it leads to (lowering moves stay on the map)
    tr = pr[:, None] + MOVES[None, 1:, 0]
    tc = pc[:, None] + MOVES[None, 1:, 1]
    flat = ((b[:, None] * h + tr) * w + tc)[lowers]
    out[:, 11] = (np.bincount(flat, minlength=nb * h * w).reshape(nb, h, w) * 0.25).astype(np.float32)


register_feature_set(
    FeatureSet(
        name="paper",
        version=1,
        channels=("obstacle", "agent_index", "goal_index", "cost", "grad_dx", "grad_dy"),
        builder=_build_paper,
        obstacle_channel=0,
        vectors=((5, 4),),
        description="RAILGUN's 6 channels, normalised, deterministic tie-break",
    )
)
register_feature_set(
    FeatureSet(
        name="railgun_v1",
        version=1,
        channels=(
            "obstacle",
            "agent",
            "at_goal",
            "move_up",
            "move_down",
            "move_left",
            "move_right",
            "cost",
            "goal",
            "goal_drow",
            "goal_dcol",
            "demand",
        ),
        builder=_build_railgun_v1,
        obstacle_channel=0,
        vectors=((9, 10),),
        move_groups=((3, 4, 5, 6),),
        description="per-move cost effects, goal marks and demand; exactly symmetry-equivariant",
    )
)


def build_features(
    obstacles: np.ndarray,
    positions: np.ndarray,
    goals: np.ndarray,
    distances: np.ndarray | DistanceStore | None = None,
    feature_set: str | FeatureSet | None = None,
    *,
    costs: np.ndarray | None = None,
    active: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Features ``(C, H, W)`` float32 of one state with the named feature set (default `DEFAULT_FEATURE_SET`).

    ``distances``: ``(N, H, W)`` fields, or a `DistanceStore`; or pass ``costs`` ``(N, 5)`` from `neighbour_costs`.
    """
    return get_feature_set(feature_set).build(obstacles, positions, goals, distances, costs=costs, active=active, out=out)


def build_features_batch(
    states: Sequence[dict],
    feature_set: str | FeatureSet | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Features of several same-sized states stacked to ``(B, C, H, W)`` float32 (``torch.from_numpy`` ready).

    Each state is a dict with keys ``obstacles``, ``positions``, ``goals`` and one of ``distances`` / ``costs``
    (optionally ``active``).
    """
    fs = get_feature_set(feature_set)
    if len(states) == 0:
        raise FeatureError("build_features_batch needs at least one state")
    shape = np.shape(states[0]["obstacles"])
    for b, s in enumerate(states):
        if np.shape(s["obstacles"]) != shape:
            raise FeatureError(f"state {b} has a {np.shape(s['obstacles'])} map, state 0 has {shape}; batch same-sized maps")
    parts = []
    for b, s in enumerate(states):
        obs, pos, gl, act = _check_state(s["obstacles"], s["positions"], s["goals"], s.get("active"))
        c = _costs_for(obs, pos, gl, s.get("distances"), s.get("costs"))
        idx = np.flatnonzero(act)
        parts.append((obs, np.full(idx.size, b), pos[idx], gl[idx], c[idx], idx, np.full(idx.size, pos.shape[0])))
    obs, batch, pos, gl, c, idx, count = zip(*parts)
    return fs.build_flat(np.stack(obs), np.concatenate(batch), np.concatenate(pos), np.concatenate(gl),
                         np.concatenate(c), np.concatenate(idx), np.concatenate(count), out=out)


def features_from_simulator(sim, feature_set: str | FeatureSet | None = None, out: np.ndarray | None = None) -> np.ndarray:
    """Features ``(C, H, W)`` of a `railgun_env.Simulator`'s current state (uses the instance's distance cache)."""
    inst = sim.instance
    return build_features(
        inst.grid.obstacles, sim.positions, sim.goals, inst.distances, feature_set, active=sim.active, out=out
    )


# --------------------------------------------------------------------------------------------- logits mapping
def gather_agent_logits(logits, positions, batch_index=None):
    """Per-agent action logits read at the agents' cells (numpy arrays or torch tensors).

    - ``logits (5, H, W)``, ``positions (N, 2)`` -> ``(N, 5)``;
    - ``logits (B, 5, H, W)``, ``positions (B, N, 2)`` -> ``(B, N, 5)``;
    - ``logits (B, 5, H, W)``, ``positions (N, 2)`` and ``batch_index (N,)`` -> ``(N, 5)``.
    """
    shape = tuple(logits.shape)
    is_torch = not isinstance(logits, np.ndarray)
    if is_torch:
        import torch

        pos = torch.as_tensor(positions, device=logits.device, dtype=torch.long)
    else:
        pos = np.asarray(positions, dtype=np.int64)
    if tuple(pos.shape[-1:]) != (2,):
        raise FeatureError(f"positions must end in a (row, col) axis of size 2, got shape {tuple(pos.shape)}")
    h, w = shape[-2:]
    if pos.numel() if is_torch else pos.size:
        rmin, rmax = int(pos[..., 0].min()), int(pos[..., 0].max())
        cmin, cmax = int(pos[..., 1].min()), int(pos[..., 1].max())
        if rmin < 0 or cmin < 0 or rmax >= h or cmax >= w:
            raise FeatureError(f"positions fall outside the {h}x{w} logits map")
    if len(shape) == 3:
        if pos.ndim != 2 or batch_index is not None:
            raise FeatureError(f"(C, H, W) logits take positions (N, 2) and no batch_index, got {tuple(pos.shape)}")
        return logits[:, pos[:, 0], pos[:, 1]].T
    if len(shape) != 4:
        raise FeatureError(f"logits must be (C, H, W) or (B, C, H, W), got shape {shape}")
    if batch_index is not None:
        bi = torch.as_tensor(batch_index, device=logits.device, dtype=torch.long) if is_torch else np.asarray(batch_index, np.int64)
        if pos.ndim != 2 or tuple(bi.shape) != (pos.shape[0],):
            raise FeatureError(f"batch_index must be (N,) for positions (N, 2); got {tuple(bi.shape)} and {tuple(pos.shape)}")
        return logits[bi, :, pos[:, 0], pos[:, 1]]
    if pos.ndim != 3 or pos.shape[0] != shape[0]:
        raise FeatureError(f"batched logits {shape} need positions (B, N, 2) with B = {shape[0]}, got {tuple(pos.shape)}")
    b = pos.shape[0]
    if is_torch:
        bi = torch.arange(b, device=logits.device)[:, None]
    else:
        bi = np.arange(b)[:, None]
    return logits[bi, :, pos[..., 0], pos[..., 1]]


# --------------------------------------------------------------------------------------------- symmetries
def _check_sym(sym: int) -> int:
    if not isinstance(sym, (int, np.integer)) or not 0 <= int(sym) < NUM_SYMMETRIES:
        raise FeatureError(f"symmetry must be an integer in 0..7, got {sym!r}")
    return int(sym)


def _transform_delta(dr, dc, sym: int):
    """Image of a displacement (d_row, d_col) under ``sym`` (flip columns, then rotate CCW)."""
    if sym >= 4:
        dc = -dc
    for _ in range(sym % 4):
        dr, dc = -dc, dr
    return dr, dc


def _action_permutation(sym: int) -> np.ndarray:
    """``perm[a]`` = the action that plays the role of action a after ``sym``: ``(5,)``."""
    perm = np.zeros(NUM_ACTIONS, dtype=np.int64)
    for a, (dr, dc) in enumerate(MOVES.tolist()):
        tr, tc = _transform_delta(dr, dc, sym)
        perm[a] = int(np.flatnonzero((MOVES[:, 0] == tr) & (MOVES[:, 1] == tc))[0])
    return perm


_PERMS = np.stack([_action_permutation(s) for s in range(NUM_SYMMETRIES)])
TRANSFORMED_ACTION = _PERMS
"""``TRANSFORMED_ACTION[sym, a]``: the action that plays the role of action ``a`` after symmetry ``sym`` ``(8, 5)``."""


def inverse_symmetry(sym: int) -> int:
    """The symmetry that undoes ``sym``."""
    sym = _check_sym(sym)
    return sym if sym >= 4 else (4 - sym) % 4


def transform_grid(arr, sym: int):
    """Apply symmetry ``sym`` to the last two axes of a ``(..., H, W)`` numpy array or torch tensor.

    Rotations by an odd multiple of 90 degrees give ``(..., W, H)``. numpy results may be views.
    """
    sym = _check_sym(sym)
    if arr.ndim < 2:
        raise FeatureError(f"transform_grid needs a (..., H, W) array, got shape {tuple(arr.shape)}")
    if isinstance(arr, np.ndarray):
        a = arr[..., ::-1] if sym >= 4 else arr
        return np.rot90(a, sym % 4, axes=(-2, -1))
    import torch

    a = torch.flip(arr, dims=(-1,)) if sym >= 4 else arr
    return torch.rot90(a, sym % 4, dims=(-2, -1))


def transform_positions(positions: np.ndarray, height: int, width: int, sym: int) -> np.ndarray:
    """Cells ``(..., 2)`` of an ``height x width`` map after symmetry ``sym`` (matches `transform_grid`)."""
    sym = _check_sym(sym)
    p = np.asarray(positions, dtype=np.int64)
    if p.shape[-1:] != (2,):
        raise FeatureError(f"positions must be (..., 2), got shape {p.shape}")
    r, c = p[..., 0], p[..., 1]
    h, w = height, width
    if sym >= 4:
        c = w - 1 - c
    for _ in range(sym % 4):
        r, c = w - 1 - c, r
        h, w = w, h
    return np.stack([r, c], axis=-1)


def transform_actions(actions, sym: int):
    """Remap action labels (0 wait, 1 up, 2 down, 3 left, 4 right) under ``sym``; negative labels (ignore) stay.

    Works on numpy integer arrays and torch integer tensors of any shape.
    """
    sym = _check_sym(sym)
    perm = _PERMS[sym]
    if isinstance(actions, np.ndarray) or np.isscalar(actions):
        a = np.asarray(actions)
        if a.size and a.max() >= NUM_ACTIONS:
            raise FeatureError(f"action labels must be < {NUM_ACTIONS}, got {int(a.max())}")
        return np.where(a >= 0, perm[np.clip(a, 0, NUM_ACTIONS - 1)], a)
    import torch

    if actions.numel() and int(actions.max()) >= NUM_ACTIONS:
        raise FeatureError(f"action labels must be < {NUM_ACTIONS}, got {int(actions.max())}")
    p = torch.as_tensor(perm, device=actions.device, dtype=actions.dtype)
    return torch.where(actions >= 0, p[actions.clamp(0, NUM_ACTIONS - 1)], actions)


def transform_logits(logits, sym: int):
    """Per-cell action scores ``(..., 5, H, W)`` (numpy or torch) after ``sym``: cells moved, action channels permuted."""
    sym = _check_sym(sym)
    if logits.ndim < 3 or logits.shape[-3] != NUM_ACTIONS:
        raise FeatureError(f"logits must be (..., 5, H, W), got shape {tuple(logits.shape)}")
    g = transform_grid(logits, sym)
    inv = np.argsort(_PERMS[sym])  # new channel b holds old channel inv[b]
    if isinstance(g, np.ndarray):
        return np.ascontiguousarray(g[..., inv, :, :])
    import torch

    return g[..., torch.as_tensor(inv, device=g.device), :, :]


def transform_features(features, sym: int, feature_set: str | FeatureSet | None = None):
    """Features ``(..., C, H, W)`` (numpy or torch) of the transformed state, from the original's features.

    Cells are moved with `transform_grid`; the feature set's vector channels are rotated / reflected and its
    per-move channels permuted.
    """
    fs = get_feature_set(feature_set)
    sym = _check_sym(sym)
    if features.ndim < 3 or features.shape[-3] != fs.num_channels:
        raise FeatureError(f"features must be (..., {fs.num_channels}, H, W) for {fs.name!r}, got shape {tuple(features.shape)}")
    g = transform_grid(features, sym)
    is_np = isinstance(g, np.ndarray)
    out = np.array(g) if is_np else g.clone()
    for rch, cch in fs.vectors:
        vr, vc = _transform_delta(g[..., rch, :, :], g[..., cch, :, :], sym)
        out[..., rch, :, :] = vr
        out[..., cch, :, :] = vc
    perm = _PERMS[sym]
    for group in fs.move_groups:
        for k in range(4):
            out[..., group[perm[k + 1] - 1], :, :] = g[..., group[k], :, :]
    return out


def augment(features, action_map, sym: int, feature_set: str | FeatureSet | None = None):
    """One symmetry of a training example: ``features (..., C, H, W)`` and per-cell ``action_map (..., H, W)``
    (labels 0..4, negative = no agent) -> both transformed consistently."""
    return transform_features(features, sym, feature_set), transform_actions(transform_grid(action_map, sym), sym)
