"""One run's figures: its training curves (RUN_DIR/curves.png, like the paper's Fig. 3) and its evaluation
(eval.png)."""

from __future__ import annotations

import csv
import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # files only: works on a headless box
import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from service.training.runs import METRICS_FILE

if TYPE_CHECKING:
    from service.training.evaluate import EvalReport

log = logging.getLogger(__name__)


_INTERVENTION = "shield/intervention_rate"  # interventions / constrained steps, per iteration (metrics.csv)


def _read(path: Path, columns: Sequence[str]) -> list[dict[str, str]]:
    """The rows of a CSV file that must have `columns`; ValueError naming the file otherwise."""
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
    except (csv.Error, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a CSV file ({e})") from None
    missing = [c for c in columns if c not in (reader.fieldnames or [])]
    if rows and missing:
        raise ValueError(f"{path}: no column {', '.join(missing)} (is it the right kind of file?)")
    return rows


_RUN_COLUMNS = ("samples", "rollout/success_rate", "rollout/violations_per_episode")
_PAPER_COLUMNS = ("num_samples", "success_rate", "average_cost")


def run_title(run_dir: Path) -> str:
    """The run's name and the settings that tell runs apart, from its config.yaml (just the name without one)."""
    from service.training.runs import CONFIG_FILE, read_config

    if not (Path(run_dir) / CONFIG_FILE).is_file():
        return Path(run_dir).name
    try:
        c = read_config(Path(run_dir))
    except ValueError:
        return Path(run_dir).name
    return (
        f"{Path(run_dir).name}: {c.learner.algorithm}, r = {c.constraint.radius:g} m, cost limit "
        f"{c.learner.cost_limit:g}, shield {'on' if c.shield.enabled else 'off'}, "
        f"{c.rollout.episodes_per_iteration} episodes per iteration, seed {c.seed}"
    )


def plot_training_curves(
    run_dir: Path, others: Sequence[Path] = (), paper_logs: Sequence[Path] = (), out: Path | None = None
) -> Path:
    """`training_figure` as a PNG: `out`, by default RUN_DIR/curves.png."""
    fig = training_figure(run_dir, others, paper_logs)
    out = out or Path(run_dir) / "curves.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def draw_training_curves(run_dir: Path) -> Path | None:
    """RUN_DIR/curves.png after a training run, or None (with a warning) if it cannot be drawn: a figure must
    never cost a finished run."""
    if not (Path(run_dir) / METRICS_FILE).is_file():
        return None
    try:
        return plot_training_curves(run_dir)
    except Exception as e:
        log.warning("could not draw training curves: %s", e)
        return None


def training_figure(run_dir: Path, others: Sequence[Path] = (), paper_logs: Sequence[Path] = ()) -> Figure:
    """Success rate and violations per episode against samples, for this run and any others, and, when any of
    them ran with the shield, a third panel: the share of constrained steps the shield changed (does the policy
    learn to need it less?).

    `paper_logs` are the authors' log.csv files (columns success_rate, average_cost, num_samples); their
    violations per episode are average_cost / c, with c read from the file name (`c-001` = 0.01).
    """
    runs = [(Path(d).name, _read(Path(d) / METRICS_FILE, _RUN_COLUMNS)) for d in (run_dir, *others)]
    shielded = any(r.get(_INTERVENTION) for _, rows in runs for r in rows)
    fig, axes = plt.subplots(3 if shielded else 2, 1, figsize=(7, 8.5 if shielded else 6), sharex=True)
    ax_s, ax_v = axes[0], axes[1]
    for name, rows in runs:
        if not rows:
            continue
        x = [int(r["samples"]) for r in rows]
        ax_s.plot(x, [float(r["rollout/success_rate"]) for r in rows], label=name)
        ax_v.plot(x, [float(r["rollout/violations_per_episode"]) for r in rows], label=name)
        if shielded:  # the colour cycle stays aligned: a run without the shield draws an empty line
            rate = [100 * float(r[_INTERVENTION]) if r.get(_INTERVENTION) else float("nan") for r in rows]
            axes[2].plot(x, rate, label=name)
    for log_path in paper_logs:
        rows = _read(Path(log_path), _PAPER_COLUMNS)
        c = _penalty_from_name(Path(log_path).name)
        x, total = [], 0
        for r in rows:
            total += int(float(r["num_samples"]))
            x.append(total)
        name = f"paper: {Path(log_path).stem}"
        ax_s.plot(x, [float(r["success_rate"]) for r in rows], "--", alpha=0.7, label=name)
        ax_v.plot(x, [float(r["average_cost"]) / c for r in rows], "--", alpha=0.7, label=name)
    for per_episode, text in cost_limit_lines([Path(d) for d in (run_dir, *others)]):
        ax_v.axhline(per_episode, color="tab:red", ls=":", lw=1.2, label=text)
    ax_s.set_ylabel("training success rate (%)")
    ax_v.set_ylabel("violations per episode")
    if ax_v.get_legend_handles_labels()[0]:
        ax_v.legend(fontsize=7)
    # Fixed ranges: a flat 0 % must not be stretched into ±0.04 % by autoscaling.
    ax_s.set_ylim(0, 100)
    ax_v.set_ylim(bottom=0)
    if shielded:
        axes[2].set_ylabel("shield intervenes on\n% of constrained steps")
        axes[2].set_ylim(0, 100)
    axes[-1].set_xlabel("environment steps")
    title = run_title(Path(run_dir))
    if others:
        title += f"\nand {len(others)} other run{'s' if len(others) > 1 else ''}"
    fig.suptitle(title, fontsize=8)
    ax_s.legend(fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def cost_limit_lines(run_dirs: Sequence[Path]) -> list[tuple[float, str]]:
    """The cost limits of the runs that have a config.yaml, in violations per episode (J_C <= cl is cl / c
    violations per episode): one (height, label) per distinct limit, named by its runs where they differ."""
    from service.training.runs import CONFIG_FILE, read_config

    limits: dict[tuple[float, float], list[str]] = {}
    for d in run_dirs:
        if not (d / CONFIG_FILE).is_file():
            continue
        try:
            c = read_config(d)
        except ValueError:
            continue
        if c.constraint.penalty > 0:
            limits.setdefault((c.learner.cost_limit, c.constraint.penalty), []).append(d.name)
    lines = []
    for (limit, penalty), names in limits.items():
        whose = "" if len(limits) == 1 else f" ({', '.join(names)})"
        per_episode = limit / penalty
        lines.append((per_episode, f"cost limit{whose}: J_C ≤ {limit:g}, {per_episode:g} violations per episode"))
    return lines


def _penalty_from_name(name: str) -> float:
    for part in name.split("_"):
        if part.startswith("c-") and part[2:].isdigit():
            digits = part[2:]
            return float(f"{digits[0]}.{digits[1:]}") if digits.startswith("0") else float(digits)
    return 0.01


def plot_eval(report: EvalReport, out: Path, title: str) -> Path:
    """`eval_figure` as a PNG (`eval.png`)."""
    fig = eval_figure(report, title)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def eval_figure(report: EvalReport, title: str) -> Figure:
    """The evaluation's success rate and violations per episode, each with its 95 % interval (success: Wilson;
    violations: mean ± 1.96 standard errors), over its episodes with the policy's mean action."""
    lo, hi = report.success_ci
    fig, (ax_s, ax_v) = plt.subplots(1, 2, figsize=(7, 3.8), layout="constrained")
    # An eval.json from before wilson_ci95 held its rate (500 of 500 gave a high end of 100 - 1e-14) still draws.
    whiskers = [[max(0.0, report.success_rate - lo)], [max(0.0, hi - report.success_rate)]]
    ax_s.bar([0], [report.success_rate], yerr=whiskers, capsize=6, color="tab:green", alpha=0.8, width=0.5)
    ax_s.set_ylim(0, 100)
    ax_s.set_ylabel("success (% of episodes)")
    ax_s.set_title(f"success {report.success_rate:.1f} % [{lo:.1f}–{hi:.1f}]", fontsize=9)
    mean, half = report.violations_per_episode, report.violations_ci
    ax_v.bar([0], [mean], yerr=[half] if math.isfinite(half) else None, capsize=6, color="tab:blue", alpha=0.8,
             width=0.5)  # fmt: skip
    ax_v.set_ylim(bottom=0)
    ax_v.set_ylabel("violations per episode (Eq. 1)")
    ax_v.set_title(f"violations per episode {mean:.2f} ± {half:.2f}", fontsize=9)
    for ax in (ax_s, ax_v):
        ax.set_xticks([])
        ax.set_xlim(-0.8, 0.8)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"{title}\n{report.episodes} evaluation episodes, the policy's mean action", fontsize=8)
    fig.supxlabel("whiskers: 95 % intervals (success: Wilson; violations: mean ± 1.96 standard errors)", fontsize=7)
    return fig
