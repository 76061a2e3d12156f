"""Loss and accuracy curves of a training run from its ``log.csv`` (one row per epoch, written by `train.train`).

    railgun plot-log runs/small            # writes runs/small/log.png
    railgun train ... --plot               # redraws OUT/log.png after every epoch
"""

from __future__ import annotations

import csv
import os
from pathlib import Path


def read_log(path: str | Path) -> dict[str, list[float]]:
    """The columns of a training ``log.csv`` as float lists (empty cells become NaN)."""
    path = Path(path)
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no epochs logged yet")
    missing = {"epoch", "train_loss", "val_loss", "train_acc", "val_acc"} - set(rows[0])
    if missing:
        raise ValueError(f"{path}: not a railgun training log (no column {', '.join(sorted(missing))})")
    return {key: [float(r[key]) if r.get(key) not in (None, "") else float("nan") for r in rows] for key in rows[0]}


def plot_log(log_csv: str | Path, png: str | Path | None = None) -> Path:
    """Draw loss (train, validation) and accuracy (train, validation, rollout CSR when logged) against the
    epoch into ``png`` (default: ``log.png`` beside the CSV); written under a temporary name, then renamed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log_csv = Path(log_csv)
    png = log_csv.with_name("log.png") if png is None else Path(png)
    cols = read_log(log_csv)
    epochs = cols["epoch"]
    fig, (ax_loss, ax_acc) = plt.subplots(1, 2, figsize=(10, 4))
    ax_loss.plot(epochs, cols["train_loss"], "o-", label="train")
    ax_loss.plot(epochs, cols["val_loss"], "s-", label="validation")
    ax_loss.set(xlabel="epoch", ylabel="cross-entropy on agent cells", title="loss")
    ax_acc.plot(epochs, cols["train_acc"], "o-", label="train (augmented)")
    ax_acc.plot(epochs, cols["val_acc"], "s-", label="validation")
    if "rollout_CSR" in cols:
        ax_acc.plot(epochs, cols["rollout_CSR"], "^--", label="rollout CSR (shielded)")
    if "rollout_CSR_unshielded" in cols:
        ax_acc.plot(epochs, cols["rollout_CSR_unshielded"], "v:", label="rollout CSR (unshielded)")
    ax_acc.set(xlabel="epoch", ylabel="fraction", title="accuracy on agent cells", ylim=(0.0, 1.02))
    for ax in (ax_loss, ax_acc):
        ax.grid(alpha=0.3)
        ax.legend()
        ax.xaxis.get_major_locator().set_params(integer=True)
    fig.suptitle(f"{log_csv.parent.name}: {len(epochs)} epoch(s), step {int(cols['step'][-1]) if 'step' in cols else '?'}")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    tmp = png.with_name(f".{png.name}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(png)
    return png


def add_arguments(ap) -> None:
    """Arguments of ``railgun plot-log``."""
    ap.add_argument("log", type=Path, help="a training run folder (OUT of `railgun train`) or its log.csv")
    ap.add_argument("--out", type=Path, default=None, help="PNG to write (default: log.png beside log.csv)")


def main(args) -> int:
    """``railgun plot-log``."""
    log = args.log / "log.csv" if args.log.is_dir() else args.log
    if not log.exists():
        raise SystemExit(f"railgun plot-log: {log} does not exist")
    try:
        print(plot_log(log, args.out))
    except ValueError as exc:
        raise SystemExit(f"railgun plot-log: {exc}") from exc
    return 0
