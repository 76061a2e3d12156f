"""Group-relative policy-gradient fine-tuning, through the shield or without it (the engine of ``railgun
finetune-group``).

Each update draws instances from a dataset preset's generator (the maps and scenarios `railgun data generate`
would make with ``--seed``: keep that seed apart from the training data's and the held-out sets'), runs K
episodes of each (shielded, unshielded or both: ``rollout_shield``) with the current weights in lock-step
(`railgun_policy.lockstep.run_lockstep`, one batched U-Net pass per step) and scores each by its POGEMA sum of
costs. A rollout's advantage is its group's mean SoC minus its own, over the group's standard deviation (the
group-relative baseline of GRPO and MICPO); a group whose rollouts all cost the same teaches nothing and is
skipped. With ``agent_credit`` c > 0 each agent's advantage is (1 - c) times its rollout's plus c times its own:
its mean cost over the group minus its cost in this rollout, over its spread (one team scalar over a hundred
agents says little about any one of them).

The gradient is REINFORCE on what the policy chose inside the shield: for every agent off its goal that the
progress fallback left to the policy, the log-probability of the head of its preference order
(`railgun_policy.policy.ShieldStep.first_choice`) under the distribution it was sampled from (the U-Net's
logits at the shield's temperature plus the distance bias' log, illegal moves masked), times the rollout's
advantage. ``states_per_update`` states are drawn from the update's rollouts; the loss adds ``anchor_weight``
times KL(initial weights || model) on the agent cells of those states (`railgun_policy.train.masked_kl`). The
U-Net stays in evaluation mode (BatchNorm statistics frozen), as the rollouts ran it.

Unshielded rollouts (``rollout_shield`` ``"off"``, or every other group with ``"both"``) are the RAILGUN paper's
setting and MICPO's: every agent samples its action from the U-Net's softmax at the unshielded temperature (illegal
moves masked) and POGEMA's soft collision system resolves conflicts. There every agent's sampled action is the
policy's, on its goal too (stepping off a goal to let another agent pass is what an unshielded policy must learn),
so each is a term of the gradient, with no distance bias.

Lifelong (a preset of ``mode="lifelong"``, e.g. ``lifelong-lns``): the instances are that preset's lifelong
episodes (`railgun_policy.data.lifelong.lifelong_instance`: its goal streams) and the rollouts run under POGEMA's
lifelong rule (``on_target="restart"``) with the shield's lifelong settings, sampling at the shield's
temperature (a lifelong evaluation's argmax would make every rollout of a group alike). The score is throughput:
an agent's cost is minus the goals it reached, so a rollout's advantage is its goals against its group's mean
and an agent's own credit its goals against its mean; the gradient reads each state with the goals it had.

Resumable: ``OUT/last`` holds the weights and ``trainer.pt`` (optimizer state, update counter), written every
``save_every`` updates and at the end (each file atomically); ``OUT/log.csv`` gets one line per update.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from railgun_env import Instance, Simulator
from railgun_env.files import atomic_write, atomic_write_text
from railgun_env.generators import sample_starts_goals

from ..data.lifelong import arrived, lifelong_instance
from ..data.presets import PRESETS, get_preset
from ..features import legal_action_mask
from ..lockstep import RunningEpisode, run_lockstep
from ..planners import pogema_costs
from ..policy import RailgunPolicy, save_checkpoint
from ..settings import (SamplingConfig, ShieldConfig, add_arguments as add_settings_arguments, check_choices,
                        from_arguments, setting)
from ..train import _append_csv, load_anchor, load_trainer_state, masked_kl

ROLLOUT_SHIELDS = ("on", "off", "both")
"""How ``railgun finetune-group``'s rollouts run: through the shield, unshielded, or every other group each way."""

__all__ = ["ROLLOUT_SHIELDS", "GroupConfig", "GroupRollout", "add_arguments", "agent_advantages", "group_advantages",
           "group_rollouts", "main", "policy_gradient_loss", "train_group", "training_instance"]


@dataclass(frozen=True)
class GroupConfig:
    """One group-relative fine-tuning run (the flags of ``railgun finetune-group`` are generated from these
    fields)."""

    out: str = setting(help="run folder (created; an unfinished run is resumed from OUT/last)")
    init: str = setting("shipped", "checkpoint to start from; also the KL anchor")
    preset: str = setting("mix", "dataset preset whose map generator and scenarios make the training instances "
                                 "(a lifelong preset, e.g. lifelong-lns: lifelong episodes scored by throughput)",
                          choices=tuple(sorted(PRESETS)))
    seed: int = setting(1000, "map seed of the training instances: keep it apart from the seeds of the training "
                              "data and of held-out sets")
    rollouts: int = setting(8, "K: rollouts per instance (one group)")
    rollout_shield: str = setting("on", "rollouts through the shield (on), unshielded under POGEMA's soft "
                                        "collisions, every agent's sampled action learned (off), or every other "
                                        "group of an update each way (both)", choices=ROLLOUT_SHIELDS)
    groups_per_update: int = setting(2, "instances (groups) per update")
    states_per_update: int = setting(256, "rollout states the gradient step reads, drawn from the update's groups")
    updates: int = setting(100, "updates in all")
    lr: float = setting(1e-5, "AdamW learning rate (betas 0.9 / 0.999, weight decay 1e-3)")
    anchor_weight: float = setting(1.0, "weight of KL(initial weights || model) on agent cells; 0: none")
    agent_credit: float = setting(0.0, "c in [0, 1]: an agent's advantage is (1 - c) x its rollout's plus c x its "
                                       "own (its group mean cost minus its cost, over its spread in the group)")
    max_steps: int = setting(256, "episode length of the rollouts")
    push_cost: float | None = setting(None,
        "the shield's push_cost in the rollouts (ShieldConfig; 0: no push prices; default: the shield's for "
        "one-shot MAPF)", type=float)
    distance_weight: float | None = setting(None,
        "the shield's distance_weight in the rollouts (default: the shield's for one-shot MAPF)", type=float)
    team_patience: int | None = setting(None,
        "the shield's team_patience in the rollouts (0: no team handoff; default: the shield's for one-shot MAPF)",
        type=int)
    chunk: int = setting(32, "states per U-Net pass of the gradient step")
    save_every: int = setting(5, "updates between writes of OUT/last")
    max_minutes: float | None = setting(None, "stop after this many minutes (resumable)", type=float)

    def __post_init__(self) -> None:
        for name in ("rollouts", "groups_per_update", "states_per_update", "updates", "max_steps", "chunk",
                     "save_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.rollouts < 2:
            raise ValueError(f"rollouts must be >= 2 (a group needs a mean to compare with), got {self.rollouts}")
        if self.lr <= 0 or self.anchor_weight < 0:
            raise ValueError(f"lr must be > 0 and anchor_weight >= 0, got {self.lr} and {self.anchor_weight}")
        if not 0.0 <= self.agent_credit <= 1.0:
            raise ValueError(f"agent_credit must lie in [0, 1], got {self.agent_credit}")
        check_choices(self)  # (the dataset preset's name among them)
        self.shield()  # (validates push_cost, distance_weight and team_patience)

    def shielded(self, group: int) -> bool:
        """Whether the update's ``group``-th group (0-based) rolls out through the shield."""
        return self.rollout_shield == "on" or (self.rollout_shield == "both" and group % 2 == 0)

    @property
    def lifelong(self) -> bool:
        """Whether the preset makes lifelong episodes (scored by throughput)."""
        return get_preset(self.preset).mode == "lifelong"

    def shield(self) -> ShieldConfig:
        """The resolved shield of the rollouts (lifelong settings for a lifelong preset), without rescue plans
        (their actions are LaCAM*'s, not the policy's)."""
        return ShieldConfig(push_cost=self.push_cost, distance_weight=self.distance_weight,
                            team_patience=self.team_patience, rescue_patience=0).resolved(lifelong=self.lifelong)


@dataclass
class GroupRollout:
    """One rollout of a group: ``positions`` ``(T+1, N, 2)``, per step ``choices`` ``(T, N)`` (shielded: each
    agent's first preference; unshielded: its sampled action), ``log_bias`` ``(T, N, 5)`` and ``learn`` ``(T, N)``
    bool (shielded: off its goal and not on the progress fallback; unshielded: every agent: the steps whose choice
    was the policy's), ``costs`` ``(N,)`` per agent (one-shot: its POGEMA cost, ``soc`` their sum; lifelong: minus
    the goals it reached), the ``temperature`` the choices were drawn at and, lifelong, the ``goals`` ``(T+1, N,
    2)`` of each state (None: the instance's goals throughout)."""

    positions: np.ndarray
    choices: np.ndarray
    log_bias: np.ndarray
    learn: np.ndarray
    costs: np.ndarray
    temperature: float = SamplingConfig().resolved(True).temperature
    goals: np.ndarray | None = None

    @property
    def soc(self) -> int:
        return int(self.costs.sum())

    def goals_at(self, t: int, instance: Instance) -> np.ndarray:
        """``(N, 2)`` goals of state ``t``."""
        return instance.goals if self.goals is None else self.goals[t]


def training_instance(preset_name: str, seed: int, index: int, max_steps: int) -> Instance:
    """The ``index``-th training instance: map ``index`` of the preset at ``seed``, one of its scenarios
    (drawn from ``(seed, index)``); for a lifelong preset a lifelong instance with its goal streams."""
    from ..data.generate import map_for, map_kind_of, scenario_seeds

    preset = get_preset(preset_name)
    grid = map_for(preset, index, seed)
    scenarios = scenario_seeds(preset, index, seed, grid)
    agents, inst_seed = scenarios[int(np.random.default_rng([seed, index, 7]).integers(len(scenarios)))]
    if preset.mode == "lifelong":
        return lifelong_instance(grid, map_kind_of(preset, index, seed), agents, inst_seed, max_steps)
    starts, goals = sample_starts_goals(grid, agents, np.random.default_rng(inst_seed))
    return Instance(grid, starts, goals, name=grid.name, seed=inst_seed, max_episode_steps=max_steps)


class _ActionRecorder:
    """An unshielded policy `Episode` that keeps the actions of its last step (``last_actions``)."""

    def __init__(self, episode) -> None:
        self.episode = episode
        self.last_actions: np.ndarray | None = None

    def act(self, state, logits: np.ndarray | None = None) -> np.ndarray:
        self.last_actions = self.episode.act(state, logits)
        return self.last_actions


def group_rollouts(policy: RailgunPolicy, instance: Instance, rollouts: int, seed: int,
                   shield: ShieldConfig | None = None, shielded: bool = True) -> list[GroupRollout]:
    """``rollouts`` episodes of ``instance`` (sampling seeds from ``(seed, k)``) in lock-step, with what the policy
    chose at each step: through ``shield`` (None: its defaults), or with ``shielded=False`` unshielded (the
    policy's sampled actions under POGEMA's soft collisions). A lifelong ``instance`` (with goal streams) runs
    under the lifelong rule with the shield's lifelong settings and sampled choices, and is scored by the goals
    each agent reached (see `GroupRollout`)."""
    lifelong = instance.goal_sequences is not None
    shield = (shield or ShieldConfig()).resolved(lifelong=lifelong)
    sampling = SamplingConfig(action_mode="sample").resolved(shielded, lifelong=lifelong)
    steps: dict[int, list] = {k: [] for k in range(rollouts)}
    goals_seen: dict[int, list] = {k: [instance.goals.copy()] for k in range(rollouts)}
    no_bias = np.zeros((instance.num_agents, 5))
    every_agent = np.ones(instance.num_agents, dtype=bool)

    def keep(ep: RunningEpisode) -> None:
        before = goals_seen[ep.key][-1]  # the goals of the state the step was chosen in
        goals_seen[ep.key].append(ep.sim.goals.copy())
        if not shielded:
            steps[ep.key].append((ep.episode.last_actions.copy(), no_bias, every_agent))
            return
        last = ep.episode.last_step
        on_goal = (ep.positions[-2] == before).all(axis=1)
        steps[ep.key].append((last.first_choice, last.log_bias, ~on_goal & ~last.on_fallback))

    def episode(k: int) -> RunningEpisode:
        sim = Simulator(instance, collision_system="soft", on_target="restart" if lifelong else "nothing",
                        max_episode_steps=instance.max_episode_steps)
        seed_k = int(np.random.SeedSequence([seed, k]).generate_state(1)[0])
        run = policy.episode(shield=shield if shielded else None, sampling=sampling, seed=seed_k)
        return RunningEpisode(k, sim, run if shielded else _ActionRecorder(run), record=True)

    out: dict[int, GroupRollout] = {}
    for ep in run_lockstep(policy, (episode(k) for k in range(rollouts)), on_step=keep):
        choices, bias, learn = (np.stack(x) for x in zip(*steps[ep.key]))
        positions = ep.trajectory()
        if lifelong:
            goals = np.stack(goals_seen[ep.key]).astype(np.int64)
            reached = arrived(positions, goals).sum(axis=0)  # per agent
            out[ep.key] = GroupRollout(positions, choices, bias, learn, -reached, sampling.temperature, goals)
        else:
            out[ep.key] = GroupRollout(positions, choices, bias, learn, pogema_costs(positions, instance.goals),
                                       sampling.temperature)
    return [out[k] for k in range(rollouts)]


def group_advantages(socs: np.ndarray) -> np.ndarray:
    """Each rollout's advantage in its group: (mean SoC - its SoC) / the group's standard deviation; zeros
    when every rollout cost the same."""
    socs = np.asarray(socs, dtype=np.float64)
    std = socs.std()
    return np.zeros_like(socs) if std < 1e-9 else (socs.mean() - socs) / std


def agent_advantages(costs: np.ndarray, agent_credit: float) -> np.ndarray:
    """``(K, N)`` advantages of every agent in each of a group's K rollouts (``costs`` ``(K, N)``): ``1 - c``
    times its rollout's `group_advantages` plus ``c`` times its own (its mean cost over the group minus its
    cost, over its standard deviation there; 0 where the agent's cost never varies)."""
    costs = np.asarray(costs, dtype=np.float64)
    team = group_advantages(costs.sum(axis=1))[:, None]
    if agent_credit <= 0:
        return np.broadcast_to(team, costs.shape).copy()
    std = costs.std(axis=0)
    own = np.where(std > 1e-9, (costs.mean(axis=0) - costs) / np.where(std > 1e-9, std, 1.0), 0.0)
    return (1.0 - agent_credit) * team + agent_credit * own


def policy_gradient_loss(logits: torch.Tensor, choices: torch.Tensor, log_bias: torch.Tensor, legal: torch.Tensor,
                         weights: torch.Tensor, temperature: float) -> torch.Tensor:
    """Sum over agents of ``-weights * log q(choice)``, q the shield's sampling distribution: softmax over the
    legal actions of ``logits / temperature + log_bias`` (all ``(M, 5)``; ``choices`` and ``weights`` ``(M,)``)."""
    scores = (logits.float() / temperature + log_bias).masked_fill(~legal, float("-inf"))
    log_q = F.log_softmax(scores, dim=1).gather(1, choices[:, None]).squeeze(1)
    return -(weights * log_q).sum()


def _save(out: Path, policy: RailgunPolicy, optimizer, update: int, cfg: GroupConfig) -> None:
    save_checkpoint(out / "last", policy.model, policy.feature_set.name, {"finetune_group": asdict(cfg), "updates": update})
    atomic_write(out / "last" / "trainer.pt", lambda tmp: torch.save({"optimizer": optimizer.state_dict(),
                                                                      "update": update}, tmp))


def _gradient_step(policy: RailgunPolicy, anchor, groups: list, cfg: GroupConfig, rng: np.random.Generator) -> dict:
    """One AdamW step's gradient from the states of ``groups`` (``(instance, rollouts, (K, N) advantages)``)."""
    candidates = [(g, k, int(t)) for g, (_, rolls, adv) in enumerate(groups) for k, r in enumerate(rolls)
                  if adv[k].any() for t in np.flatnonzero(r.learn.any(axis=1))]
    if not candidates:
        return {"states": 0}
    pick = rng.choice(len(candidates), size=min(cfg.states_per_update, len(candidates)), replace=False)
    chosen = sorted(candidates[i] for i in pick)
    terms = sum(int(groups[g][1][k].learn[t].sum()) for g, k, t in chosen)
    cells = sum(groups[g][0].num_agents for g, _, _ in chosen)
    device = next(policy.model.parameters()).device
    pg_total = kl_total = 0.0
    by_group: dict[int, list] = {}
    for g, k, t in chosen:
        by_group.setdefault(g, []).append((k, t))
    for g, items in by_group.items():
        inst, rolls, adv = groups[g]
        obstacles = inst.grid.obstacles
        for lo in range(0, len(items), cfg.chunk):
            part = items[lo:lo + cfg.chunk]
            feats = [policy.feature_set.build(obstacles, rolls[k].positions[t], rolls[k].goals_at(t, inst),
                                              inst.distances) for k, t in part]
            x = torch.from_numpy(policy.padded_batch(feats)).to(device)
            out = policy.model(x)
            batch = torch.from_numpy(np.repeat(np.arange(len(part)), inst.num_agents)).to(device)
            pos = torch.from_numpy(np.concatenate([rolls[k].positions[t] for k, t in part])).to(device)
            agent_logits = out[batch, :, pos[:, 0], pos[:, 1]]
            learn = np.concatenate([rolls[k].learn[t] for k, t in part])
            weights = np.concatenate([adv[k] for k, _ in part]) * learn
            pg = policy_gradient_loss(
                agent_logits, torch.from_numpy(np.concatenate([rolls[k].choices[t] for k, t in part])).to(device),
                torch.from_numpy(np.concatenate([rolls[k].log_bias[t] for k, t in part])).float().to(device),
                torch.from_numpy(np.concatenate([legal_action_mask(obstacles, rolls[k].positions[t]) for k, t in part])).to(device),
                torch.from_numpy(weights).float().to(device), rolls[0].temperature) / max(terms, 1)
            loss = pg
            if anchor is not None and cfg.anchor_weight > 0:
                with torch.no_grad():
                    anchor_logits = anchor(x)[batch, :, pos[:, 0], pos[:, 1]]
                every_agent = torch.ones(len(agent_logits), device=device)
                kl = masked_kl(anchor_logits, agent_logits, every_agent) * len(agent_logits)  # the chunk's sum
                loss = loss + cfg.anchor_weight * kl / cells
                kl_total += float(kl.detach()) / cells
            loss.backward()
            pg_total += float(pg.detach())
    return {"states": len(chosen), "terms": terms, "pg_loss": pg_total, "anchor_kl": kl_total}


def train_group(cfg: GroupConfig, device: str = "cpu", progress: bool = True) -> Path:
    """Run (or resume) ``cfg``; returns the folder of the last weights."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    resume = (out / "last" / "trainer.pt").exists()
    policy = RailgunPolicy.from_pretrained(out / "last" if resume else cfg.init, device=device)
    anchor = (load_anchor(cfg.init, policy.feature_set.name, device, channels_last=False)
              if cfg.anchor_weight > 0 else None)
    model = policy.model.eval()  # BatchNorm statistics stay as trained: the rollouts ran the model this way
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr, betas=(0.9, 0.999), weight_decay=1e-3)
    start = 0
    if resume:
        state = load_trainer_state(out / "last" / "trainer.pt", keys=("optimizer", "update"))
        optimizer.load_state_dict(state["optimizer"])
        start = int(state["update"])
        _trim_log(out / "log.csv", start)  # lines of updates after the last save are redone
    shield = cfg.shield()
    lifelong = cfg.lifelong
    t_start = time.perf_counter()
    update = start
    for update in range(start, cfg.updates):
        if cfg.max_minutes is not None and time.perf_counter() - t_start > 60 * cfg.max_minutes:
            break
        t0 = time.perf_counter()
        groups = []
        for g in range(cfg.groups_per_update):
            index = update * cfg.groups_per_update + g
            inst = training_instance(cfg.preset, cfg.seed, index, cfg.max_steps)
            with torch.no_grad():
                rolls = group_rollouts(policy, inst, cfg.rollouts, seed=cfg.seed * 1_000_003 + index, shield=shield,
                                       shielded=cfg.shielded(g))
            groups.append((inst, rolls, agent_advantages(np.stack([r.costs for r in rolls]), cfg.agent_credit)))
        t_roll = time.perf_counter() - t0
        optimizer.zero_grad(set_to_none=True)
        stats = _gradient_step(policy, anchor, groups, cfg, np.random.default_rng([cfg.seed, update]))
        if stats["states"]:
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            optimizer.step()
        totals = [np.array([r.soc for r in rolls]) for _, rolls, _ in groups]  # (lifelong: minus the goals)
        spread = round(float(np.mean([t.std() / max(abs(t.mean()), 1) for t in totals])), 4)
        if lifelong:
            score = {"throughput": round(float(-np.mean([t.mean() for t in totals])) / cfg.max_steps, 4),
                     "throughput_spread": spread}
        else:
            socs = [t.mean() / inst.lower_bound_soc() for t, (inst, _, _) in zip(totals, groups)]
            score = {"soc_over_lb": round(float(np.mean(socs)), 4), "soc_spread": spread}
        row = {"update": update + 1, **score, "states": stats["states"],
               "pg_loss": round(stats.get("pg_loss", 0.0), 5), "anchor_kl": round(stats.get("anchor_kl", 0.0), 5),
               "rollout_s": round(t_roll, 1), "step_s": round(time.perf_counter() - t0 - t_roll, 1)}
        _append_csv(out / "log.csv", row)
        if progress:
            print(" ".join(f"{k}={v}" for k, v in row.items()), flush=True)
        if (update + 1) % cfg.save_every == 0:
            _save(out, policy, optimizer, update + 1, cfg)
    else:
        update = cfg.updates
    _save(out, policy, optimizer, update, cfg)
    return out / "last"


def _trim_log(path: Path, updates: int) -> None:
    """Keep the header and the lines of the first ``updates`` updates of ``log.csv`` (atomically)."""
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    kept = lines[:1] + [line for line in lines[1:] if int(line.split(",", 1)[0]) <= updates]
    atomic_write_text(path, "".join(kept))


def add_arguments(ap) -> None:
    """Arguments of ``railgun finetune-group``: the `GroupConfig` fields' and ``--device``."""
    add_settings_arguments(ap, GroupConfig)
    ap.add_argument("--device", default="cpu", help="torch device of the U-Net")


def main(args) -> int:
    """``railgun finetune-group``."""
    cfg = from_arguments(GroupConfig, args)
    last = train_group(cfg, device=args.device)
    print(f"weights: {last}")
    return 0
