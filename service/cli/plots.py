"""Figures people would rather look at than read: training curves like the paper's Fig. 3, eval bars (Fig. 4),
and one episode with the shield off and on (`plot_shield_trace`)."""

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
import numpy as np
from matplotlib.figure import Figure

from service.training.runs import METRICS_FILE
from shield.projection import ShieldStatus

if TYPE_CHECKING:
    from service.training.trace import Trace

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
    ax_s.set_ylabel("training success rate (%)")
    ax_v.set_ylabel("violations per episode")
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


_STATUS_COLOURS = {
    ShieldStatus.PROJECTED.label: "tab:blue",
    ShieldStatus.RECOVERING.label: "tab:orange",
    ShieldStatus.FALLBACK.label: "tab:red",
}


def plot_shield_trace(
    off: Trace,
    on: Trace,
    radius: float,
    t_bounds: tuple[float, float],
    out: Path,
    *,
    sides: int | None = None,
    margin: float = 0.0,
    title: str = "",
) -> Path:
    """One episode from the same reset with the shield off and on (`service.training.trace`): the palm's distance from
    the cylinder's axis against the radius (and, given `sides`, the shield's polyhedron: the N-gon's inscribed
    radius (r − margin)·cos(π/N)), its axial coordinate against the bounds, and the shield's correction per
    step coloured by status. Violating steps are marked; steps after the constraint switched off are drawn
    faint."""
    fig, (ax_d, ax_t, ax_c) = plt.subplots(
        3, 1, figsize=(8, 7), sharex=True, gridspec_kw={"height_ratios": [3, 1.4, 1.4]}
    )
    for trace, name, colour in ((off, "shield off", "0.45"), (on, "shield on", "tab:blue")):
        steps = np.arange(1, len(trace.radial) + 1)
        checked = np.where(trace.active, 1.0, np.nan)
        label = f"{name}: {int(trace.violations.sum())} violations"
        bad = trace.violations > 0
        for ax, values in ((ax_d, 1e3 * trace.radial), (ax_t, trace.axial)):
            ax.plot(steps, values, color=colour, alpha=0.3, lw=1)  # the whole episode, faint
            ax.plot(steps, values * checked, color=colour, lw=1.8, label=label if ax is ax_d else None)
            ax.plot(steps[bad], values[bad], "o", color="tab:red", ms=2.5)
    ax_d.axhline(1e3 * radius, color="tab:red", ls="--", lw=1, label=f"radius r = {1e3 * radius:g} mm")
    if sides is not None:
        inner = 1e3 * (radius - margin) * math.cos(math.pi / sides)
        ax_d.axhline(inner, color="tab:green", ls=":", lw=1, label=f"shield's {sides}-gon ({inner:.1f} mm)")
    ax_d.plot([], [], "o", color="tab:red", ms=2.5, label="violating step (below the radius line: t out of its bounds)")
    ax_d.plot([], [], color="0.45", alpha=0.3, lw=1, label="faint: constraint off (after the lift)")
    ax_d.set_ylabel("palm to axis (mm)")
    ax_d.legend(fontsize=7, loc="upper left")
    for bound in t_bounds:
        ax_t.axhline(bound, color="tab:red", ls="--", lw=1)
    ax_t.set_ylabel("axial t")
    steps = np.arange(1, len(on.correction) + 1)
    for status, colour in _STATUS_COLOURS.items():
        pick = np.array([s == status for s in on.status], dtype=bool)
        if pick.any():
            ax_c.bar(steps[pick], on.correction[pick], width=1.0, color=colour, label=f"{status} ({pick.sum()})")
    ax_c.set_ylabel("correction |Δa|")
    ax_c.set_xlabel("step")
    if ax_c.get_legend_handles_labels()[0]:
        ax_c.legend(fontsize=7, loc="upper right")
    for ax in (ax_d, ax_t, ax_c):
        ax.grid(alpha=0.3)
    if title:
        ax_d.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
