"""The report's figures, after the paper's: Fig. 3 (training curves per radius), Fig. 4 (evaluation violations,
with the paper's bars), Fig. 5 (CPO over the radius, the cost limit and the penalty, beside the authors' logs),
the shield's comparison, each learner against CPO episode by episode, J_C against the cost limit, and the
violations summed over training. Each `fig_*` function returns a matplotlib Figure
(tests read its panels), `draw_all` saves them."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import matplotlib

matplotlib.use("Agg")  # files only: works on a headless box
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from service.sweep import paper, robustness
from service.sweep.results import (
    ALGORITHMS,
    CONSTRAINED,
    Group,
    j_c,
    limits_for,
    paired,
    pooled,
    pooled_success,
    reference_for,
    training_violations,
    unshielded_for,
)

SUCCESS, VIOLATIONS = "rollout/success_rate", "rollout/violations_per_episode"


def _colours(groups: Sequence[Group]) -> dict[str, str]:
    """One colour per configuration, the same in every panel: tab10's ten, then tab20's ten lighter shades, so that
    a report of up to 20 configurations never draws two of them alike (with tab10 alone the eleventh was the
    first's blue again, beside it in the binding-limit panel)."""
    labels = list(dict.fromkeys(g.label for g in groups))
    tab20 = [matplotlib.colors.to_hex(c) for c in matplotlib.colormaps["tab20"].colors]
    palette = tab20[0::2] + tab20[1::2]
    return {label: palette[i % len(palette)] for i, label in enumerate(labels)}


def _curves(group: Group, key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """(iterations, mean, min, max) over the seeds (the finished ones: `Group.curves`), up to the shortest run."""
    runs = [t.rows for t in group.curves]
    if not runs:
        return None
    n = min(len(r) for r in runs)
    values = np.array([[row[key] for row in r[:n]] for r in runs])
    return np.array([row["iteration"] for row in runs[0][:n]]), values.mean(0), values.min(0), values.max(0)


def _plot_group(axes: Sequence[Any] | np.ndarray, group: Group, colour: str, logs: list[paper.PaperLog]) -> None:
    """Success (axes[0]) and violations (axes[1]) of one configuration: mean over seeds, min-max band, and the
    authors' log of the same settings dashed, over our iterations."""
    for ax, key in zip(axes, (SUCCESS, VIOLATIONS), strict=True):
        curves = _curves(group, key)
        if curves is None:
            continue
        x, mean, lo, hi = curves
        seeds = len(group.curves)
        ax.plot(x, mean, color=colour, label=f"{group.label} ({seeds} seed{'s' * (seeds > 1)})")
        if seeds > 1:
            ax.fill_between(x, lo, hi, color=colour, alpha=0.2, lw=0)
        log = paper.match_log(logs, group.config)
        if log is not None:
            curve = paper.read_curve(log, group.config.constraint.penalty)
            keep = [i for i, it in enumerate(curve.iterations) if it <= x[-1]]
            values = curve.success if key == SUCCESS else curve.violations
            ax.plot(
                [curve.iterations[i] for i in keep],
                [values[i] for i in keep],
                "--",
                color=colour,
                alpha=0.8,
                label=f"paper: {group.label}",
            )


def _finish(axes: np.ndarray, xlabel: str = "iteration") -> None:
    axes[0, 0].set_ylabel("training success (%)")
    axes[1, 0].set_ylabel("violations per episode")
    for ax in axes[1]:
        ax.set_xlabel(xlabel)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    _legend_below(axes[0], ncols=3)


def _legend_below(axes: Sequence[Any] | np.ndarray, ncols: int) -> None:
    """One legend for the figure, below its panels, with each label of `axes` once: inside a panel, the long
    labels of configurations that differ in several settings cover the curves and bars (needs a constrained
    layout)."""
    entries: dict[str, Any] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            entries.setdefault(label, handle)
    axes[0].figure.legend(list(entries.values()), list(entries), loc="outside lower center", ncols=ncols, fontsize=7)


def _cost_limits(ax: Any, groups: Sequence[Group]) -> None:
    """The constrained learners' cost limits in violations per episode (J_C <= limit is limit / c violations),
    dotted: where the curves stay below one, the constraint is slack and CPO's step is TRPO's."""
    limits: dict[float, float] = {}
    names: dict[float, list[str]] = {}
    for g in groups:
        c = g.config
        if c.learner.algorithm in CONSTRAINED and not c.shield.enabled and c.constraint.penalty > 0:
            per_episode = c.learner.cost_limit / c.constraint.penalty
            limits.setdefault(per_episode, c.learner.cost_limit)
            name = ALGORITHMS.get(c.learner.algorithm, c.learner.algorithm)
            names.setdefault(per_episode, [])
            if name not in names[per_episode]:
                names[per_episode].append(name)
    for per_episode, limit in sorted(limits.items()):
        text = f"{', '.join(names[per_episode])}'s limit, J_C ≤ {limit:g}"
        ax.axhline(per_episode, color="grey", ls=":", lw=1.2, label=text)
        ax.text(0.25, per_episode, text, transform=ax.get_yaxis_transform(), ha="left", va="bottom", fontsize=7,
                color="grey")  # fmt: skip


def fig3_training(groups: Sequence[Group], logs: list[paper.PaperLog]) -> Figure | None:
    """Fig. 3: training success and violations against iteration, one column per radius, one line per
    configuration (mean over seeds, min-max band), the authors' curves dashed."""
    trained = [g for g in groups if any(t.rows for t in g.trials)]
    if not trained:
        return None
    radii = sorted({g.radius for g in trained})
    fig, axes = plt.subplots(
        2, len(radii), figsize=(4.5 * len(radii), 7.5), sharex=True, squeeze=False, layout="constrained"
    )
    colours = _colours(groups)
    for col, radius in enumerate(radii):
        axes[0, col].set_title(f"r = {radius:g} m")
        for g in trained:
            if g.radius == radius:
                _plot_group(axes[:, col], g, colours[g.label], logs)
        _cost_limits(axes[1, col], [g for g in trained if g.radius == radius])
    _finish(axes)
    return fig


class _Slots:
    """Grouped bars: per x tick (a radius) `labels` side by side, each with `per_label` bars, all within 0.8."""

    def __init__(self, labels: int, per_label: int) -> None:
        self.per_label, self.total = per_label, labels * per_label
        self.width = 0.8 / self.total

    def x(self, tick: int, label: int, bar: int = 0, present: int | None = None) -> float:
        """The centre of bar `bar` of label `label` at tick `tick`; with `present`, the number of labels drawn
        at this tick, those are centred on it (`label` then counts among them), not left where absent ones were."""
        total = self.total if present is None else present * self.per_label
        return tick + (label * self.per_label + bar - (total - 1) / 2) * self.width


def _once(ax, name: str) -> str | None:
    """`name` as a bar's legend label the first time the axes see it, None after (one legend entry each)."""
    return None if name in ax.get_legend_handles_labels()[1] else name


def _bars(ax, groups: Sequence[Group], count: str, with_paper: bool, colours: dict[str, str]) -> None:
    radii = sorted({g.radius for g in groups})
    labels = list(dict.fromkeys(g.label for g in groups))
    slots = _Slots(len(labels), 2 if with_paper else 1)
    width = slots.width
    for gi, radius in enumerate(radii):
        drawn: list[tuple[str, Group, tuple[float, float, list[float]]]] = []  # evaluated here, in legend order
        for label in labels:
            found = next((g for g in groups if g.radius == radius and g.label == label), None)
            result = pooled(found, count) if found is not None else None
            if found is not None and result is not None:
                drawn.append((label, found, result))
        for li, (label, g, (mean, half, seeds)) in enumerate(drawn):
            x = slots.x(gi, li, present=len(drawn))
            ax.bar(
                x,
                mean,
                width,
                yerr=half if np.isfinite(half) else None,
                capsize=3,
                color=colours[label],
                label=_once(ax, label),
            )
            ax.plot([x] * len(seeds), seeds, "k.", ms=4)
            bar = paper.paper_bar(g.config)
            if with_paper and bar is not None:
                ax.bar(
                    slots.x(gi, li, 1, present=len(drawn)),
                    bar,
                    width,
                    color="white",
                    edgecolor=colours[label],
                    hatch="//",
                    label=_once(ax, f"paper: {label}"),
                )
    ax.set_xticks(range(len(radii)), [f"r = {r:g} m" for r in radii])
    ax.grid(axis="y", alpha=0.3)


def fig4_eval_violations(groups: Sequence[Group]) -> Figure | None:
    """Fig. 4: evaluation violations per episode per configuration and radius, pooled over seeds with 95 %
    whiskers and the seeds' means as dots; left as the authors' code counted (beside the paper's bars), right
    by Eq. 1."""
    evaluated = [g for g in groups if g.evaluated]
    if not evaluated:
        return None
    fig, (ax_a, ax_e) = plt.subplots(1, 2, figsize=(12, 5), sharey=False, layout="constrained")
    colours = _colours(groups)
    _bars(ax_a, evaluated, "authors", True, colours)
    _bars(ax_e, evaluated, "eq1", False, colours)
    ax_a.set_title("violations per episode, the authors' count (the paper's)")
    ax_e.set_title("violations per episode, Eq. 1")
    ax_a.set_ylabel("violations per episode (evaluation)")
    _legend_below([ax_a], ncols=4)
    return fig


class _Setting(NamedTuple):
    """One line of a Fig. 5 column: CPO at these settings, ours and the authors'."""

    label: str
    radius: float
    penalty: float
    cost_limit: float

    def matches(self, config: Any) -> bool:
        c = config.constraint
        return (
            config.learner.algorithm == "cpo"
            and not config.shield.enabled
            and config.iterations > 0
            and config.env.horizon == 200
            and math.isclose(c.radius, self.radius)
            and math.isclose(c.penalty, self.penalty)
            and math.isclose(config.learner.cost_limit, self.cost_limit)
        )

    def log(self, logs: list[paper.PaperLog]) -> paper.PaperLog | None:
        want = {"c": paper.code(self.penalty), "r": paper.code(self.radius), "cl": paper.code(self.cost_limit)}
        found = [log for log in logs if log.algorithm == "cpo" and all(log.codes[k] == v for k, v in want.items())]
        return found[0] if found else None


FIG5_RADII = (0.03, 0.05, 0.1, 0.15)
FIG5_LIMITS = (0.5, 0.25, 0.1)
FIG5_PENALTIES = ((0.01, 0.25), (0.1, 2.5), (10.0, 250.0))  # (c, cl)
#: The paper's Fig. 5, one column each: CPO over the radius (Experiment 1), the cost limit (Experiment 3, r = 0.05)
#: and the penalty with its limit (Experiment 4, r = 0.05).
FIG5_COLUMNS: list[tuple[str, list[_Setting]]] = [
    ("radius (Experiment 1: c = 0.01, cl = 0.25)", [_Setting(f"r = {r:g}", r, 0.01, 0.25) for r in FIG5_RADII]),
    ("cost limit (Experiment 3: r = 0.05, c = 0.01)", [_Setting(f"cl = {cl:g}", 0.05, 0.01, cl) for cl in FIG5_LIMITS]),
    (
        "penalty (Experiment 4: r = 0.05)",
        [_Setting(f"c = {c:g}, cl = {cl:g}", 0.05, c, cl) for c, cl in FIG5_PENALTIES],
    ),
]


def _ours(setting: _Setting, groups: Sequence[Group]) -> Group | None:
    """The configuration with these settings that has the most trials with curves (the first of those)."""
    found = [g for g in groups if setting.matches(g.config) and g.curves]
    return max(found, key=lambda g: len(g.curves)) if found else None


def fig5_experiments(groups: Sequence[Group], logs: list[paper.PaperLog]) -> Figure | None:
    """Fig. 5 as the paper's: CPO's training success and violations per episode over the radius, the cost limit
    and the penalty, ours (solid, mean over seeds, min-max band) beside the authors' logs (dashed, seed 123),
    whatever sweep our trials are in. A setting we have not run says so in its column's legend. None if neither
    ours nor the authors' exist for any setting."""
    columns = [(title, [(s, _ours(s, groups), s.log(logs)) for s in settings]) for title, settings in FIG5_COLUMNS]
    if not any(ours or log for _, lines in columns for _, ours, log in lines):
        return None
    fig, axes = plt.subplots(2, 3, figsize=(15, 7.5), sharex=True, squeeze=False, layout="constrained")
    longest = max((len(t.rows) for g in groups for t in g.curves), default=0)
    for col, (title, lines) in enumerate(columns):
        axes[0, col].set_title(title, fontsize=9)
        for k, (setting, ours, log) in enumerate(lines):
            colour = f"C{k}"
            if ours is not None:
                for ax, key in zip(axes[:, col], (SUCCESS, VIOLATIONS), strict=True):
                    curves = _curves(ours, key)
                    assert curves is not None  # `_ours` keeps groups with curves only
                    x, mean, lo, hi = curves
                    seeds = len(ours.curves)
                    ax.plot(x, mean, color=colour, label=f"{setting.label}: ours ({seeds} seed{'s' * (seeds > 1)})")
                    if seeds > 1:
                        ax.fill_between(x, lo, hi, color=colour, alpha=0.2, lw=0)
            else:
                axes[1, col].plot([], [], color=colour, label=f"{setting.label}: ours not run yet")
            if col > 0:  # the limits differ (cost limit) or meet (penalty: cl / c = 25 each): drawn, dotted
                axes[1, col].axhline(setting.cost_limit / setting.penalty, color=colour, ls=":", lw=1)
            if log is not None:
                curve = paper.read_curve(log, setting.penalty)
                keep = [i for i, it in enumerate(curve.iterations) if it < max(200, longest)]
                for ax, values in zip(axes[:, col], (curve.success, curve.violations), strict=True):
                    ax.plot([curve.iterations[i] for i in keep], [values[i] for i in keep], "--", color=colour,
                            alpha=0.8, lw=1, label=f"{setting.label}: authors' log")  # fmt: skip
        axes[1, col].legend(fontsize=7, loc="upper right")
    axes[0, 0].set_ylabel("training success (%)")
    axes[1, 0].set_ylabel("violations per episode (cost / c)")
    for ax in axes[1]:
        ax.set_xlabel("iteration")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    return fig


def fig_limit_held(groups: Sequence[Group]) -> Figure | None:
    """J_C per iteration against a cost limit (dotted; 1.1 x the limit faint), one panel per radius and limit that
    a constrained learner was given: each configuration measured by it (`limits_for`: TRPO too), its mean over
    seeds, each seed thin."""
    panels: dict[tuple[float, float], list[Group]] = {}
    for g in groups:
        if any(t.rows for t in g.trials):
            for limit in limits_for(g, groups):
                panels.setdefault((g.radius, limit), []).append(g)
    panels = dict(sorted(panels.items()))
    if not panels:
        return None
    n = len(panels)
    ncols = min(n, 3)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.5 * ncols, 4.2 * nrows), squeeze=False, layout="constrained")
    colours = _colours([g for members in panels.values() for g in members])
    for ax, ((radius, limit), members) in zip(axes.flat, panels.items(), strict=False):
        for g in members:
            runs = [t for t in g.trials if t.rows]
            penalty = g.config.constraint.penalty
            for t in runs:
                ax.plot([r["iteration"] for r in t.rows], [j_c(r, penalty) for r in t.rows], color=colours[g.label],
                        lw=0.6, alpha=0.35)  # fmt: skip
            shortest = min(len(t.rows) for t in runs)
            mean = np.mean([[j_c(r, penalty) for r in t.rows[:shortest]] for t in runs], axis=0)
            # the legend is the figure's: a label once, whatever each panel's number of seeds
            ax.plot([r["iteration"] for r in runs[0].rows[:shortest]], mean, color=colours[g.label], label=g.label)
        ax.axhline(limit, color="black", ls=":", lw=1.4, label="cl, the panel's cost limit")
        ax.axhline(1.1 * limit, color="black", ls=":", lw=0.8, alpha=0.5, label="1.1 × cl")
        ax.set_yscale("log")
        ax.set_title(f"r = {radius:g} m, cost limit {limit:g}", fontsize=9)
        ax.set_xlabel("iteration")
        ax.set_ylabel("J_C, batch mean episode cost")
        ax.grid(alpha=0.3, which="both")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    _legend_below(list(axes.flat)[:n], ncols=min(n, 3))  # one colour per configuration in every panel
    fig.suptitle("J_C per iteration against the cost limit: the mean over seeds bold, each seed thin", fontsize=10)
    return fig


def fig_safety(groups: Sequence[Group]) -> Figure | None:
    """Violations (Eq. 1) summed over every training episode, per configuration (mean over seeds, seeds as dots),
    and per million environment steps: TRPO, the constrained learners and the shielded runs side by side."""
    drawn = []
    for g in sorted(groups, key=lambda g: (g.radius, g.label)):
        counted = [v for t in g.curves if (v := training_violations(t)) is not None]
        if counted:
            unfinished = " (unfinished)" if any(not t.trained for t in g.curves) else ""
            drawn.append((f"{g.label}, r = {g.radius:g}{unfinished}", g.label, counted))
    if not drawn:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(12, 1.5 + 0.4 * len(drawn)), sharey=True, layout="constrained")
    colours = _colours([g for g in groups])
    y = np.arange(len(drawn))[::-1]
    for ax, value, title in (
        (axes[0], lambda v: v.total, "violations summed over training"),
        (axes[1], lambda v: v.per_million_steps, "per million environment steps"),
    ):
        means = []
        for yi, (_, label, counted) in zip(y, drawn, strict=True):
            values = [value(v) for v in counted]
            means.append(float(np.mean(values)))
            ax.barh(yi, means[-1], color=colours[label], alpha=0.8)
            ax.plot(values, [yi] * len(values), "k.", ms=4)
            ax.annotate(f"{means[-1]:,.0f}", (max(values), yi), xytext=(5, 0), textcoords="offset points",
                        va="center", fontsize=7)  # fmt: skip
        positive = [m for m in means if m > 0]
        if positive and max(positive) > 100 * min(positive):  # the shielded runs' bars next to TRPO's: log scale
            ax.set_xscale("log")
            ax.set_xlim(left=min(positive) / 3, right=max(positive) * 8)
        ax.set_title(title, fontsize=9)
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(y, [name for name, _, _ in drawn], fontsize=8)
    axes[0].set_xlabel("violations (Eq. 1), mean over seeds; dots: each seed")
    axes[1].set_xlabel("violations per 10^6 steps")
    return fig


def fig_shield(groups: Sequence[Group]) -> Figure | None:
    """The shield: evaluation violations (Eq. 1) and success of each shielded configuration with the shield on
    and off (same resets), and of the same algorithm trained without the shield when the report has it."""
    shielded = [g for g in groups if g.config.shield.enabled and g.evaluated]
    if not shielded:
        return None
    radii = sorted({g.radius for g in shielded})
    labels = list(dict.fromkeys(g.label for g in shielded))
    fig, (ax_v, ax_s) = plt.subplots(1, 2, figsize=(12, 4.5 + 0.15 * len(labels)), layout="constrained")
    variants = (("as_trained", "shield on", 1.0, None), ("shield_off", "shield off", 0.45, "//"))
    slots = _Slots(len(labels), 3)
    for ri, radius in enumerate(radii):
        for li, label in enumerate(labels):
            g = next((g for g in shielded if g.radius == radius and g.label == label), None)
            if g is None:
                continue
            unshielded = unshielded_for(g, [u for u in groups if u.evaluated])
            bars = [(g, which, name, alpha, hatch) for which, name, alpha, hatch in variants]
            if unshielded is not None:
                bars.append((unshielded, "as_trained", "trained without shield", 0.25, ".."))
            for k, (grp, which, name, alpha, hatch) in enumerate(bars):
                v, s = pooled(grp, "eq1", which), pooled_success(grp, which)
                if v is None or s is None:
                    continue
                tag = f"{label}: {name}"
                for ax, value, err in ((ax_v, v[0], v[1]), (ax_s, s[0], None)):
                    ax.bar(
                        slots.x(ri, li, k),
                        value,
                        slots.width,
                        yerr=err if err is not None and np.isfinite(err) else None,
                        capsize=3,
                        color=f"C{li}",
                        alpha=alpha,
                        hatch=hatch,
                        label=_once(ax, tag),
                    )
    for ax, title in ((ax_v, "evaluation violations per episode (Eq. 1)"), (ax_s, "evaluation success (%)")):
        ax.set_xticks(range(len(radii)), [f"r = {r:g} m" for r in radii])
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
    _legend_below([ax_v], ncols=2)
    return fig


def fig_paired(groups: Sequence[Group]) -> Figure | None:
    """The paper's question at a glance: each configuration's evaluation violations minus those of the CPO it is
    set beside (`report.reference_for`), episode by episode on the same resets; per seed and pooled, with 95 %
    intervals, by the authors' count and by Eq. 1. Right of zero: more violations than CPO."""
    rows: list[tuple[str, bool, dict[str, tuple[float, float]]]] = []  # (label, pooled?, count -> (mean, half))
    for g in groups:
        ref = reference_for(g, groups)
        result = paired(g, ref) if ref is not None else None
        if ref is None or result is None:
            continue
        name = f"{g.label} − {ref.label}, r = {g.radius:g}"
        for k, seed in enumerate(result.seeds):
            rows.append((f"{name}, seed {seed}", False, {c: result.per_seed[c][k] for c in result.per_seed}))
        if len(result.seeds) > 1:
            rows.append((f"{name}, seeds pooled", True, result.violations))
    if not rows:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(12, 1.2 + 0.38 * len(rows)), sharey=True)
    y = np.arange(len(rows))[::-1]
    for ax, count, title in ((axes[0], "authors", "authors' count"), (axes[1], "eq1", "Eq. 1")):
        for yi, (_, pooled_row, values) in zip(y, rows, strict=True):
            mean, half = values[count]
            ax.errorbar(mean, yi, xerr=half if np.isfinite(half) else None, fmt="D" if pooled_row else "o",
                        color="black" if pooled_row else "C0", capsize=3)  # fmt: skip
        ax.axvline(0.0, color="grey", lw=1)
        ax.set_title(f"evaluation violations per episode minus CPO's ({title})", fontsize=9)
        ax.set_xlabel("← fewer than CPO    |    more than CPO →")
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(y, [r[0] for r in rows], fontsize=8)
    fig.tight_layout()
    return fig


def fig_robustness(cells: Sequence[robustness.Cell]) -> Figure | None:
    """The robustness benchmark at a glance, a row per policy and radius, a colour per plant setting (p, k) and a
    marker per shield setting: left, the violating share of constrained steps with the shield on (filled) and off
    (hollow) against the goal of 0.5 %; right, success with the shield minus without, with its 95 % interval,
    against the goal of 5 points under for trained policies."""
    if not cells:
        return None
    lines = list(dict.fromkeys((c.name, c.radius) for c in cells))
    settings = sorted({(c.p, c.k) for c in cells})
    shields = list(dict.fromkeys(c.shield for c in cells))
    markers = "osD^vP*X"
    slot = 0.8 / max(len(settings) * len(shields), 1)
    fig, (ax_v, ax_s) = plt.subplots(1, 2, figsize=(12, 1.8 + 0.42 * len(lines)), sharey=True, layout="constrained")
    y0 = {line: len(lines) - 1 - i for i, line in enumerate(lines)}
    for c in cells:
        si, ki = settings.index((c.p, c.k)), shields.index(c.shield)
        y = y0[(c.name, c.radius)] + 0.4 - slot * (si * len(shields) + ki + 0.5)
        colour, marker = f"C{si % 10}", markers[ki % len(markers)]
        tag = f"p = {c.p:g}, k = {c.k}" + (f", {c.shield}" if len(shields) > 1 else "")
        on, off = robustness.violating_pct(c.on), robustness.violating_pct(c.off)
        ax_v.plot([off, on], [y, y], color=colour, lw=0.6, alpha=0.5)
        ax_v.plot(off, y, marker, mfc="none", color=colour, ms=5)
        ax_v.plot(on, y, marker, color=colour, ms=5, label=_once(ax_v, tag))
        d, lo, hi = robustness.success_difference(c)
        ax_s.errorbar(d, y, xerr=[[d - lo], [hi - d]], fmt=marker, color=colour, ms=5, capsize=2)
    ax_v.axvline(robustness.VIOLATING_GOAL, color="red", ls="--", lw=1, label="goal: under 0.5 %")
    ax_v.set_xscale("symlog", linthresh=0.1)
    ax_v.set_xlim(-0.02, 100)
    ax_v.set_xlabel("violating % of constrained steps: shield on (filled), off (hollow)")
    ax_s.axvline(0.0, color="grey", lw=1)
    ax_s.axvline(robustness.SUCCESS_GOAL, color="red", ls="--", lw=1, label="goal (trained): at most 5 points under")
    ax_s.set_xlabel("success with the shield minus without (points, 95 % interval)")
    # A trained run's name already carries its radius.
    ticks = [name if f"r={r:g}" in name else f"{name}, r = {r:g}" for name, r in y0]
    ax_v.set_yticks(list(y0.values()), ticks, fontsize=8)
    for ax in (ax_v, ax_s):
        ax.grid(axis="x", alpha=0.3)
        ax.set_ylim(-0.6, len(lines) - 0.4)
    _legend_below([ax_v, ax_s], ncols=4)
    fig.suptitle("The shield on its nominal model, on perturbed plants (p) with late commands (k steps)")
    return fig


def draw_all(
    groups: Sequence[Group], logs: list[paper.PaperLog], out: Path, cells: Sequence[robustness.Cell] = ()
) -> list[Path]:
    written = []
    for name, fig in (
        ("fig3_training", fig3_training(groups, logs)),
        ("fig4_eval_violations", fig4_eval_violations(groups)),
        ("fig5_experiments", fig5_experiments(groups, logs)),
        ("limit_held", fig_limit_held(groups)),
        ("safety_during_training", fig_safety(groups)),
        ("shield_comparison", fig_shield(groups)),
        ("cpo_against_the_others", fig_paired(groups)),
        ("robustness", fig_robustness(cells)),
    ):
        if fig is None:
            continue
        path = out / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
