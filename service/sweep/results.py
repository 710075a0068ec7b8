"""A sweep's trials as numbers: loaded from the sweep directory, grouped into configurations (the trials that
differ only in their seed), labelled by what tells them apart, and the numbers the report's tables and figures
both use: pooled evaluation results, each learner's reference, and differences episode by episode.

Below both `report` (the tables, `dexsafe report`) and `figures` (its drawings), which import it; it imports
neither.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from service.config import load_config, load_yaml, preset_names
from service.sweep.evaluate import read_evaluation
from service.sweep.index import INDEX_FILE, read_index
from service.sweep.spec import EVALUATIONS, SHORT_NAMES, set_text
from service.sweep.tune import TRIALS_DIR
from service.training import runs
from service.training.metrics import read_metrics
from service.training.stats import mean_ci95, prediction_score, wilson_ci95

ALGORITHMS = {"cpo": "CPO", "trpo": "TRPO", "trpo_rp": "TRPO-RP", "trpo_lag": "TRPO-Lag", "trpo_pid": "TRPO-PID"}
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
    configuration whatever its shield settings say (`shield.learner_action`'s default changed while the
    reproduction ran, the shield's horizons and barrier with issue 35), and a learner that uses no cost is the
    same whatever its cost step's settings and its cost limit say (CPO's changed with issue 34)."""
    flat = _flat(runs.without_inert(config.model_dump(mode="json")))
    if not config.shield.enabled:
        flat = {k: v for k, v in flat.items() if not k.startswith("shield.") or k == "shield.enabled"}
    if config.learner.algorithm in ("trpo", "trpo_rp"):  # nor a limit, which they ignore (`binding_trpo` records one)
        flat = {k: v for k, v in flat.items() if k not in _COST_STEP and k != "learner.cost_limit"}
    return flat


#: Learner settings that act only in the learners that use the cost (cpo, trpo_lag, trpo_pid).
_COST_STEP = {
    f"learner.{k}"
    for k in (
        "cost_gae_lambda", "cost_limit_margin", "cost_gradient_folds", "cost_gradient_min_scale",
        "line_search_max_ratio", "recovery_kl_delta", "recovery_cost_fraction", "line_search_cost_tol",
        "cost_adv_whiten", "cost_limit_margin_sigmas", "cost_prediction_window", "cost_prediction_min_scale",
        "lambda_init", "lagrangian_lr", "pid_kp", "pid_ki", "pid_kd", "pid_smoothing", "lambda_max",
    )
}  # fmt: skip


def algorithm_label(config: Any) -> str:
    """CPO, TRPO, TRPO-RP; +shield with the shield; BC+shield for the behaviour-cloned policy alone."""
    name = "BC" if config.iterations == 0 else ALGORITHMS.get(config.learner.algorithm, config.learner.algorithm)
    return f"{name}+shield" if config.shield.enabled else name


def _varying(configs: Sequence[Any], skip: set[str]) -> list[str]:
    flats = [_acting(c) for c in configs]
    keys = sorted({k for f in flats for k in f})
    # Missing from a config: not there at all, or inert in it (`_acting`), which is no difference.
    return [k for k in keys if k not in skip and len({json.dumps(f[k]) for f in flats if k in f}) > 1]


#: Shorter names in labels only (trial ids keep `SHORT_NAMES`): the cost step's settings, as docs/learning.md
#: calls them.
_LABEL_NAMES = SHORT_NAMES | {
    "learner.cost_gradient_folds": "folds",
    "learner.cost_limit_margin": "margin",
    "learner.line_search_max_ratio": "guard",
    "learner.cost_gae_lambda": "cost_gae",
    "learner.recovery_kl_delta": "recovery_kl",
    "learner.recovery_cost_fraction": "recovery_cost",
    "learner.cost_prediction_window": "calibration",
}


def _cost_step(config: Any) -> dict[str, Any]:
    flat = _flat(config.learner.model_dump(mode="json"), "learner.")
    return {k: flat[k] for k in sorted(_COST_STEP) if k in flat}


@functools.cache
def _cost_step_presets() -> tuple[tuple[str, str, dict[str, Any]], ...]:
    """(name, algorithm, cost step) of every preset, shortest name first: `cpo` before `cpo_paper`, which shares
    its cost step."""
    return tuple(
        (name, (config := load_config(name)).learner.algorithm, _cost_step(config))
        for name in sorted(preset_names(), key=lambda n: (len(n), n))
    )


def cost_step_preset(config: Any, most: int = 2) -> tuple[str, list[str]] | None:
    """The preset whose cost step (`_COST_STEP`: CPO's margin, folds, guard, recovery; the multipliers') is nearest
    the config's, with the same algorithm, and the keys in which the config departs from it: `("cpo_margin", [])`
    for a run of that preset, `("cpo_honest", ["learner.cost_gae_lambda"])` for binding_honest's trials. None if
    every preset's departs in more than `most` keys (a probe's own settings). Ties go to the shorter name."""
    mine = _cost_step(config)
    best: tuple[str, list[str]] | None = None
    for name, algorithm, step in _cost_step_presets():
        if algorithm == config.learner.algorithm:
            differ = [k for k in mine if json.dumps(step.get(k)) != json.dumps(mine[k])]
            if len(differ) <= most and (best is None or len(differ) < len(best[1])):
                best = (name, differ)
    return best


def label(config: Any, varying: Sequence[str]) -> str:
    """The algorithm, then the `varying` keys' values: `CPO cl=0.1`, `CPO c=10 cl=250`, `TRPO+shield`. The
    shield's own keys only where it is on: an unshielded CPO is not `CPO learner_action=executed`. Where the
    cost step's settings vary, the nearest preset's name stands for them, with what departs from it (`CPO
    [cpo_margin] cl=0.05`, `CPO [cpo_honest] cost_gae=0.97 cl=0.05`, not six settings that overflow every legend);
    with no preset near, they are written out."""
    flat = _flat(config.model_dump(mode="json"))
    told = [k for k in varying if config.shield.enabled or not k.startswith("shield.")]
    name = algorithm_label(config)
    if any(k in _COST_STEP for k in told) and (nearest := cost_step_preset(config)) is not None:
        preset, departs = nearest
        name = f"{name} [{preset}]"
        told = sorted({k for k in told if k not in _COST_STEP} | set(departs))
    extra = " ".join(f"{_LABEL_NAMES.get(k, k.rsplit('.', 1)[-1])}={set_text(flat[k])}" for k in told)
    return f"{name} {extra}".strip()


def relabel(groups: Sequence[Group], with_radius: bool) -> list[Group]:
    """The groups labelled by what varies among those of their own learner (the radius too, where no panel
    tells it): `CPO cl=0.05` beside `CPO cl=0.25`, and `TRPO-PID` alone, not every key in which any two of the
    learners differ written beside each."""
    skip = _NOT_IN_LABEL - ({"constraint.radius"} if with_radius else set())
    families: dict[str, list[Any]] = {}
    for g in groups:
        families.setdefault(algorithm_label(g.config), []).append(g.config)
    varying = {name: _varying(configs, skip) for name, configs in families.items()}
    return [g._replace(label=label(g.config, varying[algorithm_label(g.config)])) for g in groups]


def group_trials(trials: Sequence[TrialData]) -> list[Group]:
    """Trials grouped by config (seed and name aside), labelled by algorithm and by whatever else but the radius
    varies among all the trials given (`cl=0.1`, `c=10 cl=250`). One config's trials from several sweeps are one
    group when their seeds differ (TRPO at r = 0.03: seed 123 from the reproduction, seeds 1 and 2 from
    `binding_trpo`; its `sweep` then names both, `repro_radii+binding_trpo`), and a group per sweep when a seed
    repeats: the same seed twice is no second sample."""
    configs: dict[str, dict[str, list[TrialData]]] = {}
    for trial in trials:
        flat = _acting(trial.config)
        key = json.dumps({k: v for k, v in flat.items() if k not in ("seed", "name")}, sort_keys=True)
        configs.setdefault(key, {}).setdefault(trial.sweep, []).append(trial)
    groups: list[tuple[str, list[TrialData]]] = []
    for by_sweep in configs.values():
        members = [t for m in by_sweep.values() for t in m]
        if len({t.seed for t in members}) == len(members):
            groups.append(("+".join(by_sweep), members))
        else:
            groups.extend(by_sweep.items())
    out = relabel([Group(sweep, "", m[0].config.constraint.radius, m) for sweep, m in groups], False)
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


def trial_iterations_to(trial: TrialData, threshold: float) -> int | None:
    return iterations_to(
        [r["iteration"] for r in trial.rows], [r["rollout/success_rate"] for r in trial.rows], threshold
    )


def evaluation_of(trial: TrialData, which: str = "as_trained") -> dict[str, Any] | None:
    if trial.evaluation is None:
        return None
    return trial.evaluation["evaluations"].get(which)


def pooled(group: Group, count: str, which: str = "as_trained") -> tuple[float, float, list[float]] | None:
    """Violations per episode pooled over the seeds' evaluation episodes: (mean, 95 % half-width, per-seed means)."""
    evals = [e for t in group.trials if (e := evaluation_of(t, which)) is not None]
    if not evals:
        return None
    values = np.concatenate([np.asarray(e["per_episode"][count], dtype=np.float64) for e in evals])
    mean, half = mean_ci95(values)
    return mean, half, [float(e["violations"][count]["per_episode"]) for e in evals]


def pooled_success(group: Group, which: str = "as_trained") -> tuple[float, tuple[float, float], list[float]] | None:
    """Success (%) pooled over the seeds' evaluation episodes: (rate, Wilson 95 % interval, per-seed rates)."""
    evals = [e for t in group.trials if (e := evaluation_of(t, which)) is not None]
    if not evals:
        return None
    wins = [int(s) for e in evals for s in e["per_episode"]["success"]]
    lo, hi = wilson_ci95(sum(wins), len(wins))
    return 100.0 * sum(wins) / len(wins), (100.0 * lo, 100.0 * hi), [float(e["success_rate"]) for e in evals]


def extra_evaluations(group: Group) -> list[str]:
    """The names of the evaluations besides as_trained and shield_off (a sweep file's `extra_evals`) that any of
    the group's trials made, in the order they were made."""
    names: dict[str, None] = {}
    for t in group.trials:
        if t.evaluation is not None:
            names.update((name, None) for name in t.evaluation["evaluations"] if name not in EVALUATIONS)
    return list(names)


def with_evaluation(group: Group, which: str) -> Group:
    """The group's trials that made the evaluation `which`: its numbers set beside theirs as trained are of the
    same seeds (trials that finished before the sweep file asked for it have none)."""
    return group._replace(trials=[t for t in group.trials if evaluation_of(t, which) is not None])


# -- comparisons, episode by episode -----------------------------------------------------------------------
def _is_reference(group: Group) -> bool:
    """An unshielded CPO that trained: what the other learners are set beside."""
    c = group.config
    return c.learner.algorithm == "cpo" and not c.shield.enabled and c.iterations > 0


def closest(group: Group, candidates: Sequence[Group]) -> Group | None:
    """The candidate at `group`'s radius whose settings differ from its own in the fewest keys (the first of
    those), or None. The cost limit counts even where it does not act: a sweep that records one for its TRPO
    (`binding_trpo`: cl = 0.05) says which CPO that TRPO is to be set beside."""

    def matching(config: Any) -> dict[str, Any]:
        return _acting(config) | {"learner.cost_limit": config.learner.cost_limit}

    flat = matching(group.config)

    def differences(other: Group) -> int:
        theirs = matching(other.config)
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
    theirs = {t.seed: e for t in reference.trials if (e := evaluation_of(t)) is not None}
    pairs = [
        (t.seed, e, theirs[t.seed]) for t in group.trials if (e := evaluation_of(t)) is not None and t.seed in theirs
    ]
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


# -- limits and safety during training -------------------------------------------------------------------
#: The learners that are given a cost limit to hold; TRPO and TRPO-RP are set beside them at their radius.
CONSTRAINED = ("cpo", "trpo_lag", "trpo_pid")
J_C, LAMBDA, PREDICTED = "cpo/j_c", "lagrangian/lambda", "cpo/cost_surrogate_predicted"
LAST = 50  # iterations at the end of a run over which its mean J_C and its multiplier's amplitude are taken


def j_c(row: dict[str, float], penalty: float) -> float:
    """J_C, the batch's mean episode cost (cost units), which every learner logs; where a row lacks it, the same
    number from `rollout/cost_per_episode` or from violations per episode x c."""
    for key in (J_C, "rollout/cost_per_episode"):
        if key in row:
            return row[key]
    return row["rollout/violations_per_episode"] * penalty


class LimitHeld(NamedTuple):
    """How one trial's J_C kept to a cost limit, iteration by iteration of its training batches."""

    limit: float  # cost units per episode
    first_under: int | None  # the first iteration with J_C <= limit
    over: float | None  # % of the iterations after `first_under` with J_C > limit (None: none after it)
    over_10: float | None  # the same, J_C > 1.1 x limit
    mean_last: float  # mean J_C over the last LAST iterations (all, if fewer)
    lambda_amplitude: float | None  # max - min of the Lagrangian multiplier over the last LAST iterations
    # how the learner's predicted changes of J_C foretold the next batches': (median of realized / predicted,
    # their correlation), over the run (`service.training.stats.prediction_score`); None without predictions
    prediction: tuple[float, float] | None
    # the same over the approach, the steps before `first_under` (the whole run if never under): once a learner sits
    # at its aim it predicts changes far smaller than a batch's noise, and the run's median is mostly that noise
    prediction_approach: tuple[float, float] | None


def limit_held(trial: TrialData, limit: float) -> LimitHeld | None:
    """`LimitHeld` for a trial with metrics, else None."""
    rows = trial.rows
    if not rows:
        return None
    penalty = trial.config.constraint.penalty
    costs = [j_c(r, penalty) for r in rows]
    first = next((k for k, c in enumerate(costs) if c <= limit), None)
    later = costs[first + 1 :] if first is not None else []
    over = 100.0 * sum(c > limit for c in later) / len(later) if later else None
    over_10 = 100.0 * sum(c > 1.1 * limit for c in later) / len(later) if later else None
    tail = rows[-LAST:]
    lambdas = [r[LAMBDA] for r in tail if np.isfinite(r.get(LAMBDA, np.nan))]  # CPO's rows: the column, empty
    predicted = np.array([r.get(PREDICTED, np.nan) for r in rows])
    ratio, corr, scored = prediction_score(predicted, np.array(costs))
    end = len(rows) if first is None else first + 1  # steps 0 .. first - 1, each scored by the batch after it
    a_ratio, a_corr, a_scored = prediction_score(predicted[:end], np.array(costs[:end]))
    return LimitHeld(
        limit,
        None if first is None else int(rows[first]["iteration"]),
        over,
        over_10,
        float(np.mean([j_c(r, penalty) for r in tail])),
        float(max(lambdas) - min(lambdas)) if lambdas else None,
        (ratio, corr) if scored else None,
        (a_ratio, a_corr) if a_scored else None,
    )


def limits_for(group: Group, groups: Sequence[Group]) -> list[float]:
    """The cost limits a configuration is measured against: a constrained learner's own; for TRPO and TRPO-RP
    (which ignore theirs), each limit of an unshielded constrained learner at its radius, from any sweep given, so
    that the reference runs of a binding limit may sit in a sweep of their own. None for shielded or untrained
    configurations."""
    c = group.config
    if c.shield.enabled or c.iterations == 0:
        return []
    if c.learner.algorithm in CONSTRAINED:
        return [float(c.learner.cost_limit)]
    return sorted(
        {
            float(g.config.learner.cost_limit)
            for g in groups
            if g.radius == group.radius
            and g.config.learner.algorithm in CONSTRAINED
            and not g.config.shield.enabled
            and g.config.iterations > 0
        }
    )


class TrainingViolations(NamedTuple):
    """Violations (Eq. 1) summed over every episode of a trial's training batches."""

    total: float
    steps: float  # environment steps trained on
    episodes: float

    @property
    def per_million_steps(self) -> float:
        return 1e6 * self.total / self.steps if self.steps else math.nan


def training_violations(trial: TrialData) -> TrainingViolations | None:
    """Sum over iterations of violations per episode x the iteration's episodes (`rollout/episodes`; older runs:
    the config's episodes per iteration)."""
    if not trial.rows:
        return None
    per_iteration = trial.config.rollout.episodes_per_iteration
    episodes = [r.get("rollout/episodes", per_iteration) for r in trial.rows]
    total = sum(r["rollout/violations_per_episode"] * n for r, n in zip(trial.rows, episodes, strict=True))
    return TrainingViolations(float(total), float(trial.rows[-1]["samples"]), float(sum(episodes)))
