"""CSR and SoC against the time budget for ``lacam`` and ``railgun-lacam`` (LaCAM guided by the U-Net).

Each instance is planned once per algorithm with the largest budget; the planner's anytime trace
(``Solution.info["anytime"]``: time, SoC and makespan of the first solution and of every improvement) gives the plan
each smaller budget would have returned. At a budget an instance counts as solved when a plan was found by then and
fits the episode (makespan <= max_episode_steps, as POGEMA scores it). Every final plan is checked with
`validate_solution`. Sets: the POGEMA dev MAPF sets (``../shared/pogema/mapf``) and generated dense 32x32 mazes.

Prints per set and agent count: CSR, mean SoC / lower bound on the instances both algorithms solved, median time to
first solution and first-solution SoC / lower bound, and the guide's share of railgun-lacam's time to its first
solution with the time per guided node; writes ``runs.jsonl`` (resumable), ``summary.md`` and ``frontier.png``
(CSR, and SoC / lower bound on the instances each algorithm solved, against time) into ``--out``. Run from the repository root:

    nice -n 10 .venv/bin/python benchmarks/guided_search.py --per-cell 4 --guide-share 0.5 \
        --algos lacam,lacam-aside,railgun-lacam --out /tmp/guided        # a subset (100 instances, ~18 min)
    nice -n 10 .venv/bin/python benchmarks/guided_search.py --per-cell 0 --guide-share 0.5 \
        --algos lacam,lacam-aside,railgun-lacam --out runs/guided        # every dev instance (~3.5 h)

``--guide-share`` should match railgun-lacam's default (`railgun_policy.guide.RAILGUN_LACAM_OPTIONS`); without it
railgun-lacam runs uncapped (``guide_share=None``), once with the largest budget. ``railgun-lacam-free`` is
railgun-lacam, uncapped, on a clock that leaves out the guide's time (`LaCAM.plan`'s ``clock``): what the same
guide would give if a pass cost nothing (an upper bound for a fast accelerator), to tell whether the guide's
advice helps at a budget from whether it is affordable there. Results: docs/guided_search.md.

The U-Net runs on one CPU thread unless ``--device cuda``, in bf16 as in ``railgun eval`` (``--precision``);
pass ``--weights`` for another checkpoint.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from railgun_env import load_pogema_instances, make_instance  # noqa: E402
from railgun_env.files import atomic_write  # noqa: E402
from railgun_policy.planners import SolutionError, validate_solution  # noqa: E402
from railgun_policy.planners.lacam import LaCAM  # noqa: E402

POGEMA_SETS = ("01-random", "02-mazes", "03-warehouse", "04-movingai")
DENSE_SET = "dense-maze32"
ALGOS = ("lacam", "lacam-aside", "railgun-lacam", "railgun-lacam-free")


class GuideTimeLeftOut:
    """A guide wrapper whose `clock` is `time.perf_counter` less the seconds spent in the guide so far."""

    def __init__(self, guide) -> None:
        self.guide, self.spent = guide, 0.0

    def preferences(self, configs, goal_cells=None):
        t0 = time.perf_counter()
        try:
            return self.guide.preferences(configs, goal_cells)
        finally:
            self.spent += time.perf_counter() - t0

    def clock(self) -> float:
        return time.perf_counter() - self.spent


def pick(instances, per_cell: int):
    """The first ``per_cell`` instances of each agent count (all with 0)."""
    seen: dict[int, int] = defaultdict(int)
    out = []
    for inst in instances:
        if per_cell <= 0 or seen[inst.num_agents] < per_cell:
            seen[inst.num_agents] += 1
            out.append(inst)
    return out


def load_instances(pogema: Path, sets: list[str], dense: list[int], per_cell: int) -> list:
    out = []
    for s in sets:
        if s == DENSE_SET:
            for n in dense:
                for seed in range(max(per_cell, 1)):
                    inst = make_instance("maze", num_agents=n, seed=seed, height=32, width=32, max_episode_steps=256)
                    inst.set_name, inst.name, inst.seed = DENSE_SET, f"maze32-{seed}", seed
                    out.append(inst)
        else:
            out += [inst for inst in pick(load_pogema_instances(pogema / "mapf" / f"{s}.jsonl"), per_cell)]
    return out


def key(rec: dict) -> tuple:
    per_budget = rec.get("guide_share") is not None
    return rec["algo"], rec["set"], rec["map_name"], rec["num_agents"], rec["seed"], rec["budget"] if per_budget else None


def run_one(inst, algo: str, budget: float, seed: int, policy, guide_share: float | None = None) -> dict:
    t0 = time.perf_counter()
    if algo in ("lacam", "lacam-aside"):
        sol = LaCAM(aside=algo == "lacam-aside").plan(inst, time_limit=budget, seed=seed)
    elif algo == "railgun-lacam-free":
        from railgun_policy.guide import GUIDE_DEFAULTS, RAILGUN_LACAM_OPTIONS, PolicyGuide

        guide = GuideTimeLeftOut(PolicyGuide(policy, inst, **GUIDE_DEFAULTS))
        sol = LaCAM(**{**RAILGUN_LACAM_OPTIONS, "guide_share": None}).plan(
            inst, time_limit=budget, seed=seed, guide=guide, algo=algo, clock=guide.clock)
    else:
        from railgun_policy.guide import railgun_lacam

        sol = railgun_lacam(policy, inst, time_limit=budget, seed=seed, guide_share=guide_share)
    wall = time.perf_counter() - t0
    rec = {"algo": algo, "set": inst.set_name, "map_name": inst.map_name, "num_agents": inst.num_agents,
           "seed": int(inst.seed), "budget": budget, "guide_share": guide_share, "status": sol.status, "runtime": sol.runtime, "wall": wall,
           "lower_bound": inst.lower_bound_soc(), "max_episode_steps": inst.max_episode_steps or 1024,
           "time_to_first_solution": sol.time_to_first_solution, "first_soc": sol.first_soc,
           "soc": sol.soc if sol.solved else None, "nodes": sol.nodes,
           "anytime": [list(x) for x in sol.info.get("anytime", [])],
           "guide": {k: sol.info[k] for k in ("guide_calls", "guide_time", "fallback_nodes") if k in sol.info},
           "first_solution_guide": sol.info.get("first_solution_guide")}
    if sol.solved:
        try:
            validate_solution(inst, sol.paths)
            rec["valid"] = True
        except SolutionError as err:
            rec["valid"], rec["error"] = False, str(err)
    return rec


def at_budget(cell: dict, algo: str, b: float) -> tuple[bool, int | None]:
    """(solved within the episode by ``b`` seconds, its SoC): from the run with time limit ``b`` when there is one
    (``--guide-share`` runs, whose guide cap depends on the limit), else from the longest run's anytime trace."""
    rec = cell.get((algo, b), cell[algo])
    best = None
    for t, soc, makespan in rec["anytime"]:
        if t <= b and makespan <= rec["max_episode_steps"]:
            best = soc
    return best is not None, best


def fmt(x, nd=2):
    return "-" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{x:.{nd}f}"


def summarise(recs: list[dict], budgets: list[float], algos: list[str]) -> tuple[str, dict]:
    by = defaultdict(dict)  # (set, n) -> {(map, seed): {algo: rec, (algo, budget): rec of a run with that budget}}
    for r in recs:
        cell = by[(r["set"], r["num_agents"])].setdefault((r["map_name"], r["seed"]), {})
        if r.get("guide_share") is not None:
            cell[(r["algo"], r["budget"])] = r
        if r["algo"] not in cell or r["budget"] > cell[r["algo"]]["budget"]:  # the longest run
            cell[r["algo"]] = r
    lines = []
    curves: dict = defaultdict(lambda: defaultdict(list))  # set -> algo -> [(budget, CSR, mean ratio on own solved)]
    own = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))  # set -> budget -> algo -> (solved, ratio)
    head = "| set | agents | inst | " + " | ".join(f"CSR {b}s" for b in budgets) + " | " + \
        " | ".join(f"SoC/LB {b}s (all solved)" for b in budgets) + \
        " | first sol. s | first SoC/LB | guide share / ms per node |"
    lines.append("Columns per algorithm: " + " / ".join(algos) + "\n")
    lines += [head, "|" + "---|" * (head.count("|") - 1)]
    set_ratio = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))  # set -> budget -> algo -> ratios (both)
    invalid = 0
    for (s, n) in sorted(by):
        cells = [c for c in by[(s, n)].values() if all(a in c for a in algos)]
        if not cells:
            continue
        invalid += sum(1 for c in cells for k, r in c.items() if r.get("valid") is False)
        row = [s, str(n), str(len(cells))]
        csr, soc = [], []
        for b in budgets:
            solved = {a: [at_budget(c, a, b) for c in cells] for a in algos}
            csr.append(" / ".join(fmt(np.mean([x[0] for x in solved[a]])) for a in algos))
            both = [i for i in range(len(cells)) if all(solved[a][i][0] for a in algos)]
            ratios = {a: [solved[a][i][1] / cells[i][a]["lower_bound"] for i in both] for a in algos}
            for a in algos:
                set_ratio[s][b][a] += ratios[a]
                own[s][b][a] += [(ok, (soc or 0) / c[a]["lower_bound"]) for (ok, soc), c in zip(solved[a], cells)]
            soc.append(" / ".join(fmt(np.mean(ratios[a]) if both else None) for a in algos) + f" ({len(both)})")
        tf = {a: [c[a]["time_to_first_solution"] for c in cells if c[a]["time_to_first_solution"] is not None] for a in algos}
        fs = {a: [c[a]["first_soc"] / c[a]["lower_bound"] for c in cells if c[a]["first_soc"]] for a in algos}
        share, per_node = [], []
        for c in cells:  # up to the first solution (over the whole run when none was found)
            if "railgun-lacam" not in c:
                continue
            r = c["railgun-lacam"]
            g, t = (r["first_solution_guide"], r["time_to_first_solution"]) if r.get("first_solution_guide") else (
                r["guide"], r["runtime"])
            if g and t:
                share.append(g["guide_time"] / t)
                per_node.append(1000 * g["guide_time"] / max(g["guide_calls"], 1))
        row += csr + soc + [" / ".join(fmt(np.median(tf[a]) if tf[a] else None, 3) for a in algos),
                            " / ".join(fmt(np.median(fs[a]) if fs[a] else None) for a in algos),
                            f"{fmt(np.mean(share) if share else None)} / {fmt(np.mean(per_node) if per_node else None, 1)}"]
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    lines.append("Per set, mean SoC / lower bound on the instances all solved at that budget (" + " / ".join(algos) + "):")
    for s in set_ratio:
        parts = []
        for b in budgets:
            r = set_ratio[s][b]
            parts.append(f"{b}s: " + " / ".join(fmt(np.mean(r[a]) if r[a] else None, 3) for a in algos)
                         + f" ({len(r[algos[0]])})")
            for a in algos:
                o = own[s][b][a]
                ratios_own = [x for ok, x in o if ok]
                curves[s][a].append((b, np.mean([ok for ok, _ in o]), np.mean(ratios_own) if ratios_own else np.nan))
        lines.append(f"- {s}: " + "; ".join(parts))
    lines.append(f"\nInvalid plans: {invalid}")
    return "\n".join(lines), curves


def plot(curves: dict, path: Path, algos: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sets = sorted(curves)
    fig, axes = plt.subplots(2, len(sets), figsize=(3.2 * len(sets), 5.6), squeeze=False, sharex=True)
    for j, s in enumerate(sets):
        for a, style in zip(algos, ("o-", "s--", "^:", "d-.")):
            pts = curves[s][a]
            axes[0][j].plot([p[0] for p in pts], [p[1] for p in pts], style, label=a)
            axes[1][j].plot([p[0] for p in pts], [p[2] for p in pts], style, label=a)
        axes[0][j].set_title(s, fontsize=9)
        axes[0][j].set_ylim(-0.05, 1.05)
        for ax in (axes[0][j], axes[1][j]):
            ax.set_xscale("log")
            ax.set_xticks([p[0] for p in curves[s][algos[0]]], [f"{p[0]:g}" for p in curves[s][algos[0]]])
            ax.minorticks_off()
            ax.grid(alpha=0.3)
        axes[1][j].set_xlabel("time budget (s)")
    axes[0][0].set_ylabel("CSR")
    axes[1][0].set_ylabel("SoC / lower bound (solved)")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pogema", type=Path, default=ROOT.parent / "shared" / "pogema")
    ap.add_argument("--sets", default=",".join(POGEMA_SETS + (DENSE_SET,)))
    ap.add_argument("--dense", default="128,160,192", help="agent counts of the generated dense 32x32 mazes")
    ap.add_argument("--per-cell", type=int, default=4, help="instances per set and agent count (0: all)")
    ap.add_argument("--budgets", default="0.1,0.3,1,3")
    ap.add_argument("--algos", default="lacam,railgun-lacam",
                    help=f"from {','.join(ALGOS)}; lacam-aside is LaCAM with the step-aside rule, no guide")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--weights", default=None, help="policy checkpoint (default: the shipped weights)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--precision", default="bf16", choices=("bf16", "fp32"), help="U-Net arithmetic (as railgun eval)")
    ap.add_argument("--guide-share", type=float, default=None,
                    help="cap the guide's time at this share of the limit (railgun-lacam then runs once per budget)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--summarise-only", action="store_true")
    args = ap.parse_args(argv)
    budgets = [float(b) for b in args.budgets.split(",")]
    algos = [a for a in args.algos.split(",") if a]
    unknown = sorted(set(algos) - set(ALGOS))
    if unknown:
        raise SystemExit(f"unknown algorithms {unknown}; choose from {ALGOS}")
    args.out.mkdir(parents=True, exist_ok=True)
    runs = args.out / "runs.jsonl"
    recs = [json.loads(x) for x in runs.read_text().splitlines() if x.strip()] if runs.exists() else []
    done = {key(r) for r in recs}
    if not args.summarise_only:
        import torch

        from railgun_policy.policy import RailgunPolicy
        from railgun_policy.planners.warmup import warm_up

        if args.device == "cpu":
            torch.set_num_threads(1)
        policy = RailgunPolicy.from_pretrained(args.weights, device=args.device, precision=args.precision)
        warm_up()
        instances = load_instances(args.pogema, args.sets.split(","), [int(x) for x in args.dense.split(",")],
                                   args.per_cell)
        todo = []
        for inst in instances:
            for a in algos:
                share = args.guide_share if a == "railgun-lacam" else None
                for b in (budgets if share is not None else [max(budgets)]):
                    if key({"algo": a, "set": inst.set_name, "map_name": inst.map_name, "num_agents": inst.num_agents,
                            "seed": int(inst.seed), "budget": b, "guide_share": share}) not in done:
                        todo.append((inst, a, b, share))
        print(f"{len(instances)} instances, {len(todo)} runs to do", file=sys.stderr)
        with open(runs, "a") as f:
            for k, (inst, a, b, share) in enumerate(todo):
                if a.startswith("railgun-lacam"):
                    from railgun_policy.guide import PolicyGuide

                    PolicyGuide(policy, inst).preferences(  # the first pass at a map size is slower: not timed
                        (inst.starts[:, 0] * inst.grid.width + inst.starts[:, 1])[None])
                rec = run_one(inst, a, b, args.seed, policy, share)
                rec["precision"] = args.precision
                f.write(json.dumps(rec) + "\n")
                f.flush()
                recs.append(rec)
                print(f"[{k + 1}/{len(todo)}] {a} {inst.set_name} {inst.num_agents} {rec['status']} "
                      f"first {fmt(rec['time_to_first_solution'], 3)} s", file=sys.stderr)
    text, curves = summarise(recs, budgets, algos)
    (args.out / "summary.md").write_text(text + "\n")
    plot(curves, args.out / "frontier.png", algos)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
