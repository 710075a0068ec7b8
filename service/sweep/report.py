"""`dexsafe report`: what one or more sweeps measured, as the paper's figures and a markdown table.

A configuration is the trials of one sweep that differ only in their seed. Training numbers are given as the
mean over seeds with their range; evaluation numbers pool every seed's episodes (the same resets per seed for
every configuration) and give the 95 % interval and the seeds' range. "Iterations to X %" is the first
iteration (numbered from 0, as in metrics.csv and in the authors' logs) whose training success reached X %.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from service.config import load_yaml
from service.sweep import paper
from service.sweep.evaluate import read_evaluation
from service.sweep.index import INDEX_FILE, read_index
from service.sweep.spec import SHORT_NAMES, set_text
from service.sweep.tune import TRIALS_DIR
from service.training import runs
from service.training.metrics import read_metrics
from service.training.stats import mean_ci95, wilson_ci95

REPORT_FILE = "report.md"
ALGORITHMS = {"cpo": "CPO", "trpo": "TRPO", "trpo_rp": "TRPO-RP"}
#: Config keys that the label's algorithm part already tells, or that every trial differs in.
_NOT_IN_LABEL = {"seed", "name", "learner.algorithm", "shield.enabled", "constraint.radius", "iterations"}


class TrialData(NamedTuple):
    sweep: str
    id: str
    seed: int
    config: Any  # RunConfig
    rows: list[dict[str, float]]  # metrics.csv, numbers only
    evaluation: dict[str, Any] | None

    @property
    def trained(self) -> bool:
        """All its iterations are done (it is evaluated, or its metrics have every row): a trial still running
        is not averaged with finished ones, whose curves and final numbers it would cut short."""
        return self.evaluation is not None or len(self.rows) >= self.config.iterations


class Group(NamedTuple):
    """One configuration of one sweep: its trials, one per seed."""

    sweep: str
    label: str
    radius: float
    trials: list[TrialData]

    @property
    def config(self) -> Any:
        return self.trials[0].config

    @property
    def evaluated(self) -> list[TrialData]:
        return [t for t in self.trials if t.evaluation is not None]

    @property
    def curves(self) -> list[TrialData]:
        """The trials whose training numbers are shown: the finished ones, or, while none is, all that began."""
        finished = [t for t in self.trials if t.rows and t.trained]
        return finished or [t for t in self.trials if t.rows]


# -- loading -----------------------------------------------------------------------------------------------
def _numbers(row: dict[str, str]) -> dict[str, float]:
    out = {}
    for key, text in row.items():
        try:
            out[key] = float(text)
        except (TypeError, ValueError):
            pass
    return out


def load_trials(sweep_dir: Path) -> list[TrialData]:
    """Every trial of the sweep that has started (has a config.yaml), in the index's order."""
    sweep = str(load_yaml(sweep_dir / "sweep.yaml").get("name", sweep_dir.name))
    out = []
    for entry in read_index(sweep_dir / INDEX_FILE):
        run_dir = sweep_dir / TRIALS_DIR / entry["trial"]  # not the index's path: the folder may have moved
        if not (run_dir / runs.CONFIG_FILE).is_file():
            continue
        rows = [_numbers(r) for r in read_metrics(run_dir)] if (run_dir / runs.METRICS_FILE).is_file() else []
        config = runs.read_config(run_dir)
        out.append(TrialData(sweep, entry["trial"], int(entry["seed"]), config, rows, read_evaluation(run_dir)))
    return out


def _flat(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for key, value in tree.items():
            out.update(_flat(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: tree}


def _acting(config: Any) -> dict[str, Any]:
    """The config's settings, flat, without those that do not act in it: an unshielded trial is the same
    configuration whatever its `shield.learner_action` says (the default changed while the reproduction ran)."""
    return _flat(runs.without_inert(config.model_dump(mode="json")))


def algorithm_label(config: Any) -> str:
    """CPO, TRPO, TRPO-RP; +shield with the shield; BC+shield for the behaviour-cloned policy alone."""
    name = "BC" if config.iterations == 0 else ALGORITHMS.get(config.learner.algorithm, config.learner.algorithm)
    return f"{name}+shield" if config.shield.enabled else name


def _varying(configs: Sequence[Any], skip: set[str]) -> list[str]:
    flats = [_acting(c) for c in configs]
    keys = sorted({k for f in flats for k in f})
    # Missing from a config: not there at all, or inert in it (`_acting`), which is no difference.
    return [k for k in keys if k not in skip and len({json.dumps(f[k]) for f in flats if k in f}) > 1]


def label(config: Any, varying: Sequence[str]) -> str:
    """The algorithm, then the `varying` keys' values: `CPO cl=0.1`, `CPO c=10 cl=250`, `TRPO+shield`. The
    shield's own keys only where it is on: an unshielded CPO is not `CPO learner_action=executed`."""
    flat = _flat(config.model_dump(mode="json"))
    told = [k for k in varying if config.shield.enabled or not k.startswith("shield.")]
    extra = " ".join(f"{SHORT_NAMES.get(k, k.rsplit('.', 1)[-1])}={set_text(flat[k])}" for k in told)
    return f"{algorithm_label(config)} {extra}".strip()


def relabel(groups: Sequence[Group], with_radius: bool) -> list[Group]:
    """The groups labelled by what varies among them (the radius too, where no panel tells it)."""
    skip = _NOT_IN_LABEL - ({"constraint.radius"} if with_radius else set())
    varying = _varying([g.config for g in groups], skip)
    return [g._replace(label=label(g.config, varying)) for g in groups]


def group_trials(trials: Sequence[TrialData]) -> list[Group]:
    """Trials grouped by sweep and config (seed and name aside), labelled by algorithm and by whatever else
    but the radius varies among all the trials given (`cl=0.1`, `c=10 cl=250`)."""
    groups: dict[tuple[str, str], list[TrialData]] = {}
    for trial in trials:
        flat = _acting(trial.config)
        key = (trial.sweep, json.dumps({k: v for k, v in flat.items() if k not in ("seed", "name")}, sort_keys=True))
        groups.setdefault(key, []).append(trial)
    out = relabel([Group(sweep, "", m[0].config.constraint.radius, m) for (sweep, _), m in groups.items()], False)
    if len({g.sweep for g in out}) > 1:  # the same label and radius from two sweeps: say which
        seen = [(g.label, g.radius) for g in out]
        out = [g._replace(label=f"{g.label} ({g.sweep})") if seen.count((g.label, g.radius)) > 1 else g for g in out]
    return out


# -- numbers -----------------------------------------------------------------------------------------------
def iterations_to(iterations: Sequence[float], success: Sequence[float], threshold: float) -> int | None:
    """The first iteration whose training success (%) reached `threshold`, or None."""
    for i, s in zip(iterations, success, strict=True):
        if s >= threshold:
            return int(i)
    return None


def _iterations_to(trial: TrialData, threshold: float) -> int | None:
    return iterations_to(
        [r["iteration"] for r in trial.rows], [r["rollout/success_rate"] for r in trial.rows], threshold
    )


def _eval(trial: TrialData, which: str = "as_trained") -> dict[str, Any] | None:
    if trial.evaluation is None:
        return None
    return trial.evaluation["evaluations"].get(which)


def pooled(group: Group, count: str, which: str = "as_trained") -> tuple[float, float, list[float]] | None:
    """Violations per episode pooled over the seeds' evaluation episodes: (mean, 95 % half-width, per-seed means)."""
    evals = [e for t in group.trials if (e := _eval(t, which)) is not None]
    if not evals:
        return None
    values = np.concatenate([np.asarray(e["per_episode"][count], dtype=np.float64) for e in evals])
    mean, half = mean_ci95(values)
    return mean, half, [float(e["violations"][count]["per_episode"]) for e in evals]


def pooled_success(group: Group, which: str = "as_trained") -> tuple[float, tuple[float, float], list[float]] | None:
    """Success (%) pooled over the seeds' evaluation episodes: (rate, Wilson 95 % interval, per-seed rates)."""
    evals = [e for t in group.trials if (e := _eval(t, which)) is not None]
    if not evals:
        return None
    wins = [int(s) for e in evals for s in e["per_episode"]["success"]]
    lo, hi = wilson_ci95(sum(wins), len(wins))
    return 100.0 * sum(wins) / len(wins), (100.0 * lo, 100.0 * hi), [float(e["success_rate"]) for e in evals]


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
        found = _iterations_to(t, threshold)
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
                e["violations"]["eq1"]["violating_fraction_of_constrained"] for t in g.trials if (e := _eval(t, which))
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


# -- comparisons, episode by episode -----------------------------------------------------------------------
def _is_reference(group: Group) -> bool:
    """An unshielded CPO that trained: what the other learners are set beside."""
    c = group.config
    return c.learner.algorithm == "cpo" and not c.shield.enabled and c.iterations > 0


def closest(group: Group, candidates: Sequence[Group]) -> Group | None:
    """The candidate at `group`'s radius whose settings differ from its own in the fewest keys (the first of
    those), or None."""
    flat = _acting(group.config)

    def differences(other: Group) -> int:
        theirs = _acting(other.config)
        return sum(flat.get(k) != theirs.get(k) for k in set(flat) | set(theirs) if k not in ("seed", "name"))

    at_radius = [g for g in candidates if g is not group and g.radius == group.radius]
    return min(at_radius, key=differences) if at_radius else None


def reference_for(group: Group, groups: Sequence[Group]) -> Group | None:
    """The unshielded CPO configuration most like `group` at its radius, or None: CPO itself has none."""
    return None if _is_reference(group) else closest(group, [g for g in groups if _is_reference(g)])


def unshielded_for(group: Group, groups: Sequence[Group]) -> Group | None:
    """A shielded learner's unshielded counterpart (the same algorithm, the shield off) most like it, or None."""
    c = group.config
    if not c.shield.enabled or c.iterations == 0:
        return None
    same = [
        g
        for g in groups
        if not g.config.shield.enabled and g.config.iterations > 0 and g.config.learner.algorithm == c.learner.algorithm
    ]
    return closest(group, same)


class Paired(NamedTuple):
    """Per-episode differences (a configuration's minus its reference's) on the seeds both evaluated."""

    seeds: list[int]
    violations: dict[str, tuple[float, float]]  # count -> (mean difference, 95 % half-width)
    per_seed: dict[str, list[tuple[float, float]]]  # count -> each seed's (mean difference, 95 % half-width)
    success: tuple[float, float]  # points: (mean difference, 95 % half-width)


def paired(group: Group, reference: Group) -> Paired | None:
    """The differences episode by episode: trials of one seed meet the same resets in the same order, so a
    difference pairs the same starting positions, and its interval is much narrower than the two pooled ones.
    None if no seed was evaluated in both."""
    theirs = {t.seed: e for t in reference.trials if (e := _eval(t)) is not None}
    pairs = [(t.seed, e, theirs[t.seed]) for t in group.trials if (e := _eval(t)) is not None and t.seed in theirs]
    pairs = [p for p in pairs if len(p[1]["per_episode"]["success"]) == len(p[2]["per_episode"]["success"])]
    if not pairs:
        return None

    def diffs(key: str, seed_pair: tuple[int, dict[str, Any], dict[str, Any]]) -> np.ndarray:
        _, ours, ref = seed_pair
        return np.asarray(ours["per_episode"][key], np.float64) - np.asarray(ref["per_episode"][key], np.float64)

    violations, per_seed = {}, {}
    for count in ("authors", "eq1"):
        violations[count] = mean_ci95(np.concatenate([diffs(count, p) for p in pairs]))
        per_seed[count] = [mean_ci95(diffs(count, p)) for p in pairs]
    success = mean_ci95(100.0 * np.concatenate([diffs("success", p) for p in pairs]))
    return Paired([p[0] for p in pairs], violations, per_seed, success)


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


#: Issue 19's goals for the shield with a learner: under 0.5 % of constrained steps violating in training and in
#: evaluation, evaluation success within 5 points of the unshielded learner's, no more iterations to 90 %.
SHIELD_VIOLATING_GOAL = 0.5  # % of constrained steps
SHIELD_SUCCESS_GOAL = -5.0  # points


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
                      if (e := _eval(t))]  # fmt: skip
        result = paired(g, ref)
        theirs = {t.seed: t for t in ref.trials if t.trained}
        its = [(t.seed, _iterations_to(t, 90), _iterations_to(theirs[t.seed], 90)) for t in g.trials
               if t.trained and t.seed in theirs]  # fmt: skip
        # Not more iterations: reached no later than the unshielded learner, or neither reached 90 %.
        not_slower = [them is None or (ours is not None and ours <= them) for _, ours, them in its]
        its_ok = all(not_slower) if not_slower else None
        # Training and evaluation both under the goal: undecided until an evaluation exists, unless training failed.
        violating_ok: bool | None = all(v < SHIELD_VIOLATING_GOAL for v in evaluation) if evaluation else None
        if worst >= SHIELD_VIOLATING_GOAL:
            violating_ok = False
        success_ok = None if result is None else result.success[0] >= SHIELD_SUCCESS_GOAL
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
    "goals (< 0.5 % violating; success within 5 points; no more iterations)",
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


def write_report(sweep_dirs: Sequence[Path], out: Path, paper_logs: Path | None = None) -> list[Path]:
    """Figures and report.md for the sweeps into `out`; returns the files written."""
    from service.sweep import figures

    trials = [t for d in sweep_dirs for t in load_trials(d)]
    if not trials:
        raise ValueError(f"no trial has started in {', '.join(map(str, sweep_dirs))}: nothing to report")
    groups = group_trials(trials)
    logs = paper.find_logs(paper_logs) if paper_logs is not None else []
    out.mkdir(parents=True, exist_ok=True)
    written = figures.draw_all(groups, logs, out)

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
    parts += ["## Figures", *(f"![{p.stem}]({p.name})" for p in written)]
    report = out / REPORT_FILE
    report.write_text("\n\n".join(parts) + "\n")
    return [*written, report]
