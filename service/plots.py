"""Figures people would rather look at than read: training curves like the paper's Fig. 3, eval bars (Fig. 4)."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: works on a headless box
import matplotlib.pyplot as plt

from service.runs import METRICS_FILE


def _read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def plot_training_curves(
    run_dir: Path, others: Sequence[Path] = (), paper_logs: Sequence[Path] = (), out: Path | None = None
) -> Path:
    """Success rate and violations per episode against samples, for this run and any others.

    `paper_logs` are the authors' log.csv files (columns success_rate, average_cost, num_samples); their
    violations per episode are average_cost / c, with c read from the file name (`c-001` = 0.01).
    """
    fig, (ax_s, ax_v) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for d in (run_dir, *others):
        rows = _read(Path(d) / METRICS_FILE)
        if not rows:
            continue
        x = [int(r["samples"]) for r in rows]
        ax_s.plot(x, [float(r["rollout/success_rate"]) for r in rows], label=Path(d).name)
        ax_v.plot(x, [float(r["rollout/violations_per_episode"]) for r in rows], label=Path(d).name)
    for log_path in paper_logs:
        rows = _read(Path(log_path))
        c = _penalty_from_name(Path(log_path).name)
        x, total = [], 0
        for r in rows:
            total += int(float(r["num_samples"]))
            x.append(total)
        name = f"paper: {Path(log_path).stem}"
        ax_s.plot(x, [float(r["success_rate"]) for r in rows], "--", alpha=0.7, label=name)
        ax_v.plot(x, [float(r["average_cost"]) / c for r in rows], "--", alpha=0.7, label=name)
    ax_s.set_ylabel("training success rate (%)")
    ax_v.set_ylabel("violations per episode")
    ax_v.set_xlabel("environment steps")
    ax_s.legend(fontsize=7)
    ax_s.grid(alpha=0.3)
    ax_v.grid(alpha=0.3)
    fig.tight_layout()
    out = out or Path(run_dir) / "curves.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _penalty_from_name(name: str) -> float:
    for part in name.split("_"):
        if part.startswith("c-") and part[2:].isdigit():
            digits = part[2:]
            return float(f"{digits[0]}.{digits[1:]}") if digits.startswith("0") else float(digits)
    return 0.01


def plot_eval_bars(
    labels: Sequence[str],
    means: Sequence[float],
    cis: Sequence[float],
    out: Path,
    ylabel: str = "violations per episode",
) -> Path:
    """Bars with 95 % intervals, as the paper's Fig. 4 (violations over 500 roll-outs after training)."""
    fig, ax = plt.subplots(figsize=(max(3.0, 1.2 * len(labels) + 1), 3.5))
    ax.bar(range(len(labels)), means, yerr=cis, capsize=4, color="tab:blue", alpha=0.8)
    ax.set_xticks(range(len(labels)), labels, rotation=20, ha="right")
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
