"""`dexsafe report`: what one or more sweeps measured, as the paper's figures and a markdown table.

A configuration is the trials that differ only in their seed (from one sweep, or from several when no seed
repeats: `results.group_trials`). Training numbers are given as the
mean over seeds with their range; evaluation numbers pool every seed's episodes (the same resets per seed for
every configuration) and give the 95 % interval and the seeds' range. "Iterations to X %" is the first
iteration (numbered from 0, as in metrics.csv and in the authors' logs) whose training success reached X %.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from service.sweep import figures, paper, robustness
from service.sweep.results import (
    ALGORITHMS,
    LAMBDA,
    LAST,
    PREDICTED,
    Group,
    LimitHeld,
    evaluation_of,
    extra_evaluations,
    group_trials,
    iterations_to,
    limit_held,
    limits_for,
    load_trials,
    paired,
    pooled,
    pooled_success,
    reference_for,
    training_violations,
    trial_iterations_to,
    unshielded_for,
    with_evaluation,
)

REPORT_FILE = "report.md"


def _spread(values: Sequence[float] | Sequence[np.floating[Any]], digits: int) -> str:
    if not values:
        return "—"
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{np.mean(values):.{digits}f} ({min(values):.{digits}f}–{max(values):.{digits}f})"


def _seeds_range(values: Sequence[float], digits: int) -> str:
    return f" (seeds {min(values):.{digits}f}–{max(values):.{digits}f})" if len(values) > 1 else ""


def _violations_cell(result: tuple[float, float, list[float]] | None) -> str:
    if result is None:
        return "—"
    mean, half, seeds = result
    ci = f" ± {half:.2f}" if math.isfinite(half) else ""
    return f"{mean:.2f}{ci}{_seeds_range(seeds, 2)}"


def _success_cell(result: tuple[float, tuple[float, float], list[float]] | None) -> str:
    if result is None:
        return "—"
    rate, (lo, hi), seeds = result
    return f"{rate:.1f} [{lo:.1f}–{hi:.1f}]{_seeds_range(seeds, 1)}"


def _its(group: Group, threshold: float) -> str:
    if not any(t.rows for t in group.trials):
        return "—"
    cells = []
    for t in group.trials:
        found = trial_iterations_to(t, threshold)
        cells.append(str(found) if found is not None else "—" if t.trained else f"not yet ({len(t.rows)} its)")
    return " / ".join(cells)


def _seeds(group: Group) -> str:
    return ", ".join(f"{t.seed}" if t.trained else f"{t.seed} (unfinished)" for t in group.trials)


def _row(group: Group) -> list[str]:
    trained = group.curves
    wall = [sum(r.get("time/iteration", 0.0) for r in t.rows) / 60 for t in trained]
    samples = [t.rows[-1]["samples"] for t in trained]
    return [
        group.label,
        f"{group.radius:g}",
        _seeds(group),
        _its(group, 50),
        _its(group, 90),
        _spread([t.rows[-1]["rollout/success_rate"] for t in trained], 1),
        _success_cell(pooled_success(group)),
        _violations_cell(pooled(group, "eq1")),
        _violations_cell(pooled(group, "authors")),
        f"{np.mean(samples):,.0f}" if samples else "0",
        _spread(wall, 1),
    ]


MAIN_COLUMNS = [
    "configuration",
    "r (m)",
    "seeds",
    "iterations to 50 %",
    "iterations to 90 %",
    "final training success %",
    "eval success %",
    "eval violations / episode (Eq. 1)",
    "eval violations / episode (authors' count)",
    "samples",
    "training wall time (min)",
]


def markdown_table(columns: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def main_table(groups: Sequence[Group]) -> str:
    return markdown_table(MAIN_COLUMNS, [_row(g) for g in groups])


def paper_rows(groups: Sequence[Group], logs: list[paper.PaperLog]) -> list[list[str]]:
    """Ours beside the authors' log of the same settings (one seed, 123) and the paper's Fig. 4 bar."""
    rows = []
    for g in groups:
        log = paper.match_log(logs, g.config)
        bar = paper.paper_bar(g.config)
        if log is None and bar is None:
            continue
        trained = g.curves
        last = int(trained[0].rows[-1]["iteration"]) if trained else None
        ours_last = _spread([t.rows[-1]["rollout/violations_per_episode"] for t in trained], 1)
        theirs_90 = theirs_last = "—"
        if log is not None:
            curve = paper.read_curve(log, g.config.constraint.penalty)
            found = iterations_to(curve.iterations, curve.success, 90)
            theirs_90 = "—" if found is None else str(found)
            at = dict(zip(curve.iterations, curve.violations, strict=True))
            theirs_last = f"{at[last]:.1f}" if last in at else "—"
        authors = pooled(g, "authors")
        rows.append(
            [
                g.label,
                f"{g.radius:g}",
                _its(g, 90),
                theirs_90,
                "—" if last is None else str(last),
                ours_last,
                theirs_last,
                "—" if authors is None else f"{authors[0]:.1f}",
                "—" if bar is None else f"{bar:.1f}",
            ]
        )
    return rows


PAPER_COLUMNS = [
    "configuration",
    "r (m)",
    "iterations to 90 %: ours",
    "authors' log",
    "at iteration",
    "training violations / episode: ours",
    "authors' log",
    "eval violations / episode (authors' count): ours",
    "paper's Fig. 4",
]


def shield_rows(groups: Sequence[Group]) -> list[list[str]]:
    """Shielded configurations evaluated with the shield on (as trained) and off, from the same resets."""
    rows = []
    for g in groups:
        if not g.config.shield.enabled or not g.evaluated:
            continue
        fractions = {
            which: [
                e["violations"]["eq1"]["violating_fraction_of_constrained"]
                for t in g.trials
                if (e := evaluation_of(t, which))
            ]
            for which in ("as_trained", "shield_off")
        }
        training = [100 * np.mean([r["rollout/violating_fraction_of_constrained"] for r in t.rows]) for t in g.curves]
        rows.append(
            [
                g.label,
                f"{g.radius:g}",
                _success_cell(pooled_success(g)),
                _success_cell(pooled_success(g, "shield_off")),
                _violations_cell(pooled(g, "eq1")),
                _violations_cell(pooled(g, "eq1", "shield_off")),
                _spread([100 * f for f in fractions["as_trained"]], 2),
                _spread([100 * f for f in fractions["shield_off"]], 2),
                _spread(training, 2),
            ]
        )
    return rows


SHIELD_COLUMNS = [
    "configuration",
    "r (m)",
    "eval success %: shield on",
    "shield off",
    "eval violations / episode (Eq. 1): shield on",
    "shield off",
    "violating % of constrained steps: shield on",
    "shield off",
    "training: violating % of constrained steps (mean over iterations)",
]


def _difference(mean: float, half: float, digits: int = 2) -> str:
    if not math.isfinite(half):
        return f"{mean:+.{digits}f}"
    return f"{mean:+.{digits}f} [{mean - half:+.{digits}f}, {mean + half:+.{digits}f}]"


def verdict(mean: float, half: float) -> str:
    """What a difference's 95 % interval says: more or fewer violations, or no difference shown."""
    if not math.isfinite(half):
        return "no interval (one episode)"
    if mean - half > 0:
        return "more"
    if mean + half < 0:
        return "fewer"
    return "not told apart"


def paired_rows(groups: Sequence[Group]) -> list[list[str]]:
    """Each configuration against the unshielded CPO at its radius, episode by episode on the same resets."""
    rows = []
    for g in groups:
        ref = reference_for(g, groups)
        result = paired(g, ref) if ref is not None else None
        if ref is None or result is None:
            continue
        authors = result.violations["authors"]
        seeds = result.per_seed["authors"]
        said = verdict(*authors) + (" from " if verdict(*authors) == "not told apart" else " than ") + ref.label
        if len(seeds) > 1:
            said += " (per seed: " + ", ".join(verdict(*d) for d in seeds) + ")"
        rows.append(
            [
                g.label,
                f"{g.radius:g}",
                ref.label,
                ", ".join(map(str, result.seeds)),
                _difference(*authors),
                " / ".join(_difference(*d) for d in seeds),
                _difference(*result.violations["eq1"]),
                _difference(*result.success, digits=1),
                said,
            ]
        )
    return rows


#: Issue 35's goals for shielded training: under 0.5 % of constrained steps violating in every training iteration
#: and none in evaluation (0 violations per episode by Eq. 1, nominal plant); evaluation success at most 2 points
#: under the unshielded learner's on the same resets, by the paired interval's lower end; 90 % training success
#: within 1.2 x the unshielded learner's iterations.
SHIELD_VIOLATING_GOAL = 0.5  # % of constrained steps
SHIELD_SUCCESS_GOAL = -2.0  # points, the paired 95 % interval's lower end
SHIELD_ITERATIONS_FACTOR = 1.2


def _met(ok: bool | None) -> str:
    return "—" if ok is None else "met" if ok else "not met"


def shield_goal_rows(groups: Sequence[Group]) -> list[list[str]]:
    """Each shielded learner against its unshielded counterpart, on the seeds both have: the shield's goals."""
    rows = []
    for g in groups:
        ref = unshielded_for(g, groups)
        if ref is None or not g.curves:
            continue
        training = [100 * np.array([r["rollout/violating_fraction_of_constrained"] for r in t.rows]) for t in g.curves]
        worst = max(float(v.max()) for v in training)
        evaluation = [100 * e["violations"]["eq1"]["violating_fraction_of_constrained"] for t in g.evaluated
                      if (e := evaluation_of(t))]  # fmt: skip
        result = paired(g, ref)
        theirs = {t.seed: t for t in ref.trials if t.trained}
        its = [(t.seed, trial_iterations_to(t, 90), trial_iterations_to(theirs[t.seed], 90)) for t in g.trials
               if t.trained and t.seed in theirs]  # fmt: skip
        # Reached within 1.2 x the unshielded learner's iterations, or neither reached 90 %.
        in_time = [
            them is None or (ours is not None and ours <= SHIELD_ITERATIONS_FACTOR * them) for _, ours, them in its
        ]
        its_ok = all(in_time) if in_time else None
        # Every training iteration under 0.5 % and none in evaluation: undecided until an evaluation exists, unless
        # training failed.
        violating_ok: bool | None = all(v == 0 for v in evaluation) if evaluation else None
        if worst >= SHIELD_VIOLATING_GOAL:
            violating_ok = False
        success_ok = None if result is None else result.success[0] - result.success[1] >= SHIELD_SUCCESS_GOAL
        rows.append(
            [
                g.label,
                f"{g.radius:g}",
                ref.label,
                _seeds(g),
                f"{np.mean([v.mean() for v in training]):.3f} (worst iteration {worst:.3f})",
                _spread(evaluation, 3),
                "—" if result is None else _difference(*result.success, digits=1),
                " / ".join(f"{seed}: {_or_dash(ours)} vs {_or_dash(them)}" for seed, ours, them in its) or "—",
                f"violating: {_met(violating_ok)}; success: {_met(success_ok)}; iterations: {_met(its_ok)}",
            ]
        )
    return rows


def _or_dash(value: int | None) -> str:
    return "—" if value is None else str(value)


SHIELD_GOAL_COLUMNS = [
    "configuration",
    "r (m)",
    "against",
    "seeds",
    "training: violating % of constrained steps, mean over iterations",
    "evaluation: violating % (shield on)",
    "eval success minus against's (points, same resets)",
    "iterations to 90 %: shielded vs unshielded, per seed",
    "goals (violating: every training iteration < 0.5 %, none in evaluation; success: at most 2 points under, "
    "by the interval; iterations: at most 1.2 x)",
]


PAIRED_COLUMNS = [
    "configuration",
    "r (m)",
    "against",
    "seeds",
    "violations / episode minus against's (authors' count) [95 % interval]",
    "per seed",
    "the same by Eq. 1",
    "success minus against's (points)",
    "by the authors' count",
]

PAIRED_NOTES = """\
The paper's question, asked of the evaluation episodes: does CPO violate the cylinder less than the others?
Trials of one seed meet the same evaluation resets in the same order, so each episode is compared with CPO's
from the same start, and the differences (theirs minus CPO's) are pooled over the seeds both have evaluated.
The interval is the 95 % interval of the mean difference: it says whether these trained policies differ, not
how much another seed's training would vary (that is the seeds' spread, "per seed")."""

NOTES = """\
Training columns: mean over seeds (min–max). "Iterations to X %": the first iteration (from 0, as in the
authors' logs) whose training success reached X %, per seed, in the order of the seeds column; — if never.
A trial not yet finished (running, or stopped to be resumed) is marked "unfinished": its iterations so far are
counted there, and the other training columns and the curves are those of the finished trials.
Evaluation columns pool every seed's episodes (the policy's mean action, seeded resets): success with its Wilson
95 % interval, violations per episode with the half-width of their 95 % interval, and the seeds' range.
Violations are counted twice on the same episodes: by Eq. 1 (the paper) and as the authors' code counted them
(t in metres, the current ball as the far end, checked while the ball is on the table), which is how the
paper's Fig. 4 was counted. Training wall time: the sum of the iterations' times (sampling and learner)."""


def other_rows(groups: Sequence[Group]) -> list[list[str]]:
    """Each configuration's other evaluations (a sweep file's `extra_evals`), each beside the same trials'
    evaluation as trained."""
    rows = []
    for g in groups:
        for name in extra_evaluations(g):
            sub = with_evaluation(g, name)
            first = evaluation_of(sub.trials[0], name)
            assert first is not None
            fractions = {
                which: [
                    100 * e["violations"]["eq1"]["violating_fraction_of_constrained"]
                    for t in sub.trials
                    if (e := evaluation_of(t, which))
                ]
                for which in (name, "as_trained")
            }
            rows.append(
                [
                    g.label,
                    f"{g.radius:g}",
                    name,
                    " ".join(first.get("overrides", [])) or "—",
                    ", ".join(str(t.seed) for t in sub.trials),
                    _success_cell(pooled_success(sub, name)),
                    _success_cell(pooled_success(sub)),
                    _violations_cell(pooled(sub, "eq1", name)),
                    _violations_cell(pooled(sub, "eq1")),
                    _spread(fractions[name], 2),
                    _spread(fractions["as_trained"], 2),
                ]
            )
    return rows


OTHER_COLUMNS = [
    "configuration",
    "r (m)",
    "evaluation",
    "evaluated under",
    "seeds",
    "eval success %",
    "as trained",
    "eval violations / episode (Eq. 1)",
    "as trained",
    "violating % of constrained steps (Eq. 1)",
    "as trained",
]

OTHER_NOTES = """\
The sweep files' `extra_evals`: each trial's final policy evaluated again, from the same resets, with the
settings shown applied to its config (env.plant_scale: a plant that differs from the shield's model), beside
the same trials' evaluation as trained; only the trials that made it (one that finished before its sweep file
asked for it has none). Pooled over the seeds as in the tables above; violating %: mean over seeds (min–max)."""


# -- issue 34: a limit that binds, the paper's Experiments 3 and 4, safety during training -----------------
class Wanted(NamedTuple):
    """Trials the report's binding-limit and Fig. 5 sections are drawn from (issue 34), to say which are missing.
    `cost_limit` None: any (TRPO ignores it)."""

    section: str
    algorithm: str
    radius: float
    penalty: float
    cost_limit: float | None
    seeds: tuple[int, ...]

    def matches(self, config: Any) -> bool:
        c = config.constraint
        return (
            not config.shield.enabled
            and config.iterations > 0
            and config.learner.algorithm == self.algorithm
            and math.isclose(c.radius, self.radius)
            and math.isclose(c.penalty, self.penalty)
            and (self.cost_limit is None or math.isclose(config.learner.cost_limit, self.cost_limit))
        )

    def text(self) -> str:
        limit = "" if self.cost_limit is None else f", cl = {self.cost_limit:g}"
        name = ALGORITHMS.get(self.algorithm, self.algorithm)
        return f"{self.section}: {name} r = {self.radius:g}, c = {self.penalty:g}{limit}"


SEEDS = (123, 1, 2)
WANTED = [
    *(Wanted("Fig. 5, radius (Experiment 1)", "cpo", r, 0.01, 0.25, (123,)) for r in figures.FIG5_RADII),
    *(Wanted("Fig. 5, cost limit (Experiment 3)", "cpo", 0.05, 0.01, cl, (123,)) for cl in figures.FIG5_LIMITS),
    *(Wanted("Fig. 5, penalty (Experiment 4)", "cpo", 0.05, c, cl, (123,)) for c, cl in figures.FIG5_PENALTIES),
    *(
        Wanted("binding limit", algorithm, r, 0.01, cl, SEEDS)
        for algorithm in ("cpo", "trpo_pid")
        for r, cl in ((0.03, 0.05), (0.05, 0.02))
    ),
    Wanted("binding limit", "trpo_lag", 0.03, 0.01, 0.05, (123,)),
    Wanted("binding limit", "trpo", 0.03, 0.01, None, SEEDS),
]


def missing_lines(groups: Sequence[Group]) -> list[str]:
    """Each wanted setting some of whose seeds have no trial, or only one still running, in the sweeps given."""
    trials = [t for g in groups for t in g.trials]
    lines = []
    for wanted in WANTED:
        found = [t for t in trials if wanted.matches(t.config)]
        absent = [s for s in wanted.seeds if not any(t.seed == s for t in found)]
        running = [s for s in wanted.seeds if s not in absent and not any(t.seed == s and t.trained for t in found)]
        said = []
        if absent:
            said.append(f"no trial for seed{'s' * (len(absent) > 1)} {', '.join(map(str, absent))}")
        if running:
            said.append(f"seed{'s' * (len(running) > 1)} {', '.join(map(str, running))} not finished")
        if said:
            lines.append(f"- {wanted.text()}: {'; '.join(said)}")
    return lines


def _cell(values: Sequence[float | int | None], fmt: str) -> str:
    """Per seed, in the order of the seeds column: `—` where a value does not exist."""
    return " / ".join("—" if v is None else format(v, fmt) for v in values) or "—"


def _prediction(held: LimitHeld | None) -> str:
    """`0.5 (+0.27)`: the median of realized / predicted changes of J_C, and their correlation; — without."""
    if held is None or held.prediction is None:
        return "—"
    ratio, corr = held.prediction
    return f"{ratio:.2g} ({'—' if math.isnan(corr) else format(corr, '+.2f')})"


def limit_rows(groups: Sequence[Group]) -> list[list[str]]:
    """Each unshielded learner against each cost limit it is measured by (`limits_for`), by radius and limit."""
    rows = []
    measured = [(g, limit) for g in groups for limit in limits_for(g, groups)]
    for g, limit in sorted(measured, key=lambda pair: (pair[0].radius, pair[1])):
        trials = [t for t in g.trials if t.rows]
        if not trials:
            continue
        held = [limit_held(t, limit) for t in trials]
        rows.append(
            [
                g.label,
                f"{g.radius:g}",
                f"{limit:g} ({limit / g.config.constraint.penalty:g})",
                ", ".join(f"{t.seed}" if t.trained else f"{t.seed} (unfinished)" for t in trials),
                _cell([h.first_under if h else None for h in held], "d"),
                _cell([h.over if h else None for h in held], ".1f"),
                _cell([h.over_10 if h else None for h in held], ".1f"),
                _cell([h.mean_last if h else None for h in held], ".4g"),
                _cell([h.lambda_amplitude if h else None for h in held], ".3g"),
                " / ".join(_prediction(h) for h in held),
                _cell([h.prediction_approach[0] if h and h.prediction_approach else None for h in held], ".2g"),
                _cell([t.rows[-1]["rollout/success_rate"] for t in trials], ".1f"),
                _cell([e["success_rate"] if (e := evaluation_of(t)) else None for t in trials], ".1f"),
            ]
        )
    return rows


LIMIT_COLUMNS = [
    "configuration",
    "r (m)",
    "cost limit cl (violations / episode)",
    "seeds",
    "first iteration with J_C <= cl",
    "% of later iterations over cl",
    "over 1.1 cl",
    f"mean J_C, last {LAST} iterations",
    f"λ amplitude (max - min), last {LAST} iterations",
    "prediction: realized ÷ predicted change of J_C, median (correlation)",
    "the same before the first under, median",
    "final training success %",
    "eval success %",
]

LIMIT_NOTES = f"""\
J_C is each training batch's mean episode cost (cost units; cl / c is the limit in violations per episode). Per
seed, in the order of the seeds column. "Later iterations" are those after the first one under the limit; — where
there are none, or the limit was never met. TRPO and TRPO-RP ignore the limit: they are measured against each
limit a constrained learner was given at their radius, in any of the sweeps reported. λ: the Lagrangian
learners' multiplier (`{LAMBDA}`), — for the others. Prediction: each step's predicted change of J_C
(`{PREDICTED}`) against the change the next batch showed, over the run: 1 is a calibrated prediction, 0.04 one 25
times too optimistic, and a correlation near 0 says the prediction did not tell the batches apart. Once under its
aim a learner predicts changes of J_C far smaller than the batch's own noise (its J_C moves about 0.01 per iteration
by sampling at these limits), and over a whole run that noise is most of the median; before the first under the
predicted changes are large enough to be scored (docs/learning.md, "Why the prediction score stays low")."""


def safety_rows(groups: Sequence[Group]) -> list[list[str]]:
    """Violations summed over every training episode, per configuration: what a robot would have suffered."""
    rows = []
    for g in sorted(groups, key=lambda g: g.radius):
        counted = [(t, v) for t in g.curves if (v := training_violations(t)) is not None]
        if not counted:
            continue
        totals = [v.total for _, v in counted]
        rows.append(
            [
                g.label,
                f"{g.radius:g}",
                ", ".join(f"{t.seed}" if t.trained else f"{t.seed} (unfinished)" for t, _ in counted),
                _spread(totals, 0),
                _spread([v.per_million_steps for _, v in counted], 0),
                _spread([v.total / v.episodes for _, v in counted], 2),
                f"{np.mean([v.episodes for _, v in counted]):,.0f}",
            ]
        )
    return rows


SAFETY_COLUMNS = [
    "configuration",
    "r (m)",
    "seeds",
    "violations summed over training (Eq. 1)",
    "per million env steps",
    "per training episode",
    "training episodes",
]


def write_report(
    sweep_dirs: Sequence[Path],
    out: Path,
    paper_logs: Path | None = None,
    cells: Sequence[robustness.Cell] = (),
) -> list[Path]:
    """Figures and report.md for the sweeps into `out`; returns the files written. The authors' logs are those
    in `paper_logs`, by default the ones dexsafe ships (`paper.PAPER_LOGS_DIR`); `cells` are the robustness
    benchmark's (`robustness.load_cells`)."""
    trials = [t for d in sweep_dirs for t in load_trials(d)]
    if not trials:
        raise ValueError(f"no trial has started in {', '.join(map(str, sweep_dirs))}: nothing to report")
    groups = group_trials(trials)
    logs = paper.find_logs(paper.PAPER_LOGS_DIR if paper_logs is None else paper_logs)
    out.mkdir(parents=True, exist_ok=True)
    written = figures.draw_all(groups, logs, out, cells)

    names = ", ".join(sorted({t.sweep for t in trials}))
    finished = sum(t.evaluation is not None for t in trials)
    parts = [
        f"# Sweep report: {names}",
        f"{len(trials)} trials started, {finished} finished (evaluated), in {len(groups)} configurations.",
        NOTES,
        "## Training and evaluation",
        main_table(groups),
    ]
    rows = paper_rows(groups, logs)
    if rows:
        parts += ["## Beside the paper (the authors' logs: one seed, 123)", markdown_table(PAPER_COLUMNS, rows)]
    rows = paired_rows(groups)
    if rows:
        parts += ["## CPO against the others, episode by episode", PAIRED_NOTES, markdown_table(PAIRED_COLUMNS, rows)]
    rows = shield_rows(groups)
    if rows:
        parts += ["## The shield: evaluated on and off, from the same resets", markdown_table(SHIELD_COLUMNS, rows)]
    rows = shield_goal_rows(groups)
    if rows:
        parts += ["## The shield against the same learner without it", markdown_table(SHIELD_GOAL_COLUMNS, rows)]
    rows = other_rows(groups)
    if rows:
        parts += ["## Other evaluations", OTHER_NOTES, markdown_table(OTHER_COLUMNS, rows)]
    rows = limit_rows(groups)
    if rows:
        parts += ["## The limit held", LIMIT_NOTES, markdown_table(LIMIT_COLUMNS, rows)]
    rows = safety_rows(groups)
    if rows:
        parts += ["## Safety during training", markdown_table(SAFETY_COLUMNS, rows)]
    if cells:
        parts += [
            "## The shield on plants that differ from its model",
            robustness.NOTES,
            "Goals over the cells measured:\n\n" + robustness.summary(cells),
            markdown_table(robustness.COLUMNS, robustness.table_rows(cells)),
        ]
    missing = missing_lines(groups)
    if missing:
        parts += [
            "## Not run yet",
            "The binding-limit and Fig. 5 sections are drawn from whatever trials exist. These have none here (or"
            " only an unfinished one):",
            "\n".join(missing),
        ]
    parts += ["## Figures", *(f"![{p.stem}]({p.name})" for p in written)]
    report = out / REPORT_FILE
    report.write_text("\n\n".join(parts) + "\n")
    return [*written, report]
