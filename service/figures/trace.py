"""One evaluation episode with the shield off and on, from the same reset (`service.training.trace`), drawn:
eval_trace.png."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # files only: works on a headless box
import matplotlib.pyplot as plt
import numpy as np

from shield.projection import ShieldStatus

if TYPE_CHECKING:
    from service.training.trace import Trace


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
