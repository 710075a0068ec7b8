"""What a run writes per iteration: every metric key, declared once with its unit, and metrics.csv.

`METRICS` lists every key a row of metrics.csv (and TensorBoard) may carry, in the order a row carries them;
`MetricsLog.write` refuses a key that is not declared here, and a key that was not in the file's first row
(the CSV's columns are fixed by its header, so such a key would otherwise be dropped without a word).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from service.training.runs import METRICS_FILE, CheckpointError
from shield.status import ShieldStatus

if TYPE_CHECKING:  # the pool imports Ray, which reading or plotting metrics does not need
    from service.config import RunConfig
    from service.rollout.pool import IterationResult

_ROLLOUT = {
    "rollout/success_rate": "% of the iteration's episodes that succeeded (sampled actions)",
    "rollout/violations_per_episode": "violated constraints summed over an episode's steps (cost / c), mean",
    "rollout/violations_worst_episode": "violated constraints summed over the batch's worst episode: at a binding "
    "limit one runaway episode (a failed grasp that never lifts the ball, so Eq. 1 stays active for the whole "
    "episode) can hold over 200, more than the limit's share of the whole batch (docs/learning.md)",
    "rollout/violating_steps_per_episode": "steps with cost > 0 per episode, mean",
    "rollout/violating_fraction_of_constrained": "violating steps / steps at which the constraint was checked",
    "rollout/cost_per_episode": "Eq. 1 cost summed over an episode, mean (cost units)",
    "rollout/cost_limit": "the learner's cost limit per episode (cost units)",
    "rollout/return": "undiscounted DAPG return per episode, mean",
    "rollout/episodes": "episodes collected this iteration",
    "rollout/steps_per_s": "environment steps per second of sampling wall time",
    "rollout/worker_failures": "rollout workers lost and replaced during the iteration",
    "rollout/episodes_rerun": "episodes re-run because their worker was lost",
    "rollout/nonfinite_actions": "steps whose policy action was not finite",
    "cluster/nodes_alive": "Ray nodes alive at the end of the iteration",
    "cluster/nodes_used": "nodes whose workers ran episodes this iteration",
    "cluster/nodes_lost": "nodes found dead during the iteration",
    "cluster/episodes_busiest_node": "episodes run by the node that ran the most",
}
_SHIELD = {
    "shield/steps": "shielded environment steps",
    "shield/intervention_rate": "fraction of steps whose action the shield changed",
    "shield/correction_mean": "|executed - policy| of the decision actions per intervention, mean",
    "shield/correction_max": "|executed - policy| of the decision actions, max",
    "shield/solve_us_p50": "QP solve time, median (µs)",
    "shield/solve_us_p99": "QP solve time, 99th percentile (µs)",
    "shield/solve_us_max": "QP solve time, max (µs)",
    **{f"shield/status_{s.label}": f"steps with shield status {s.label!r}" for s in ShieldStatus},
}
_PLANT = {
    "plant/scale": "p: the simulated plant's parameters scaled by factors in [1 - p, 1 + p] (env.plant_scale)",
    "plant/delay": "k: control steps between a command and its application (env.plant_delay)",
    "plant/knows_delay": "1 if the shield is told the delay (shield.knows_delay), else 0",
}
_LEARNER = {
    "learner/iteration": "the learner's update count",
    "learner/kl": "mean KL divergence of the new policy from the old one",
    "learner/surrogate_expected": "expected improvement of the reward surrogate (per step)",
    "learner/surrogate_improvement": "actual improvement of the reward surrogate (per step)",
    "cpo/cost_surrogate_predicted": "predicted change of the episode cost (cost units per episode)",
    "cpo/cost_surrogate_actual": "actual change of the cost surrogate (cost units per episode)",
    "cpo/case": "CPO's step case (a name; 'none' for TRPO / TRPO-RP)",
    "cpo/achiam_case": "the same case numbered as in Achiam et al. 2017 (-1 for TRPO / TRPO-RP)",
    "cpo/cost_gradient_scale": "the share of the cost gradient that independent folds of the batch confirm "
    "(learner.cost_gradient_folds; NaN when off)",
    "cpo/prediction_calibration": "the factor the predicted change of J_C was calibrated by: the median realized / "
    "predicted over the previous learner.cost_prediction_window steps (1 when off or too few)",
    "cpo/lam": "CPO's dual variable lambda",
    "cpo/nu": "CPO's dual variable nu",
    "learner/line_search_steps": "backtracking steps of the line search",
    "learner/line_search_accepted": "1 if the line search accepted a step, else 0",
    "cpo/j_c": "J_C, the batch's mean episode cost (cost units per episode)",
    "cpo/j_c_change": "realized change of J_C: this batch's J_C minus the previous batch's (cost units per episode; "
    "compare with the previous row's cpo/cost_surrogate_predicted)",
    "cpo/j_c_se": "standard error of J_C: the batch's episode costs' standard deviation / sqrt(episodes) "
    "(cost units per episode)",
    "cpo/cost_target": "the J_C this step aims at: the limit less its margin (learner.cost_limit_margin, "
    "learner.cost_limit_margin_sigmas x cpo/j_c_se; cost units per episode)",
    "cpo/constraint_value": "c = J_C - the J_C aimed at, cpo/cost_target (cost units per episode)",
    "lagrangian/lambda": "trpo_lag, trpo_pid: the multiplier of this step's cost advantage",
    "lagrangian/p": "trpo_pid: the proportional term K_P (J_C - limit)",
    "lagrangian/i": "trpo_pid: the integral term (kept >= 0)",
    "lagrangian/d": "trpo_pid: the derivative term K_D max(0, rise of the smoothed J_C)",
    "learner/value_loss_before": "value network MSE on the batch before the fit",
    "learner/value_loss_after": "value network MSE on the batch after the fit",
    "learner/cost_value_loss_before": "cost value network MSE on the batch before the fit",
    "learner/cost_value_loss_after": "cost value network MSE on the batch after the fit",
    "learner/mean_episode_return": "mean episode return of the batch, as the learner saw it",
    "learner/mean_episode_cost": "mean episode cost of the batch, as the learner saw it",
    "learner/policy_std": "mean standard deviation of the policy's action noise",
    "time/policy_step": "wall time of the policy step (s)",
    "time/value_fit": "wall time of the value fit (s)",
    "time/cost_value_fit": "wall time of the cost value fit (s)",
    "time/total": "wall time of the learner update (s)",
}
_TIME = {
    "time/sampling": "wall time of the iteration's rollouts (s)",
    "time/physics": "wall time inside mj_step during the iteration's rollouts, summed over the workers (s): "
    "the physics alone of these episodes; time/physics / workers / time/sampling is the fraction of the physics "
    "limit reached",
    "time/learner": "wall time of the learner's part of the iteration (s)",
    "time/iteration": "time/sampling + time/learner (s)",
}

#: Every key a metrics row may carry, with its meaning and unit, in the order of a row.
METRICS: dict[str, str] = {
    "iteration": "iteration index, from 0",
    "samples": "environment steps trained on so far",
    **_ROLLOUT,
    **_SHIELD,
    **_PLANT,
    **_LEARNER,
    **_TIME,
}


class UnknownMetricError(LookupError):
    """A metrics row carried a key that `METRICS` does not declare, or that the file's columns lack."""


def rollout_metrics(result: IterationResult, config: RunConfig) -> dict[str, float]:
    """The paper's per-iteration numbers from one iteration's episodes (namespaced `rollout/`)."""
    recs = result.records
    n = len(recs)
    constrained = sum(r.constrained_steps for r in recs)
    violating = sum(r.violating_steps for r in recs)
    out = {
        "rollout/success_rate": 100.0 * sum(r.success for r in recs) / n,
        "rollout/violations_per_episode": sum(r.violations for r in recs) / n,
        "rollout/violations_worst_episode": max(r.violations for r in recs),
        "rollout/violating_steps_per_episode": violating / n,
        "rollout/violating_fraction_of_constrained": violating / constrained if constrained else 0.0,
        "rollout/cost_per_episode": sum(r.cost for r in recs) / n,
        "rollout/cost_limit": config.learner.cost_limit,
        "rollout/return": sum(r.ret for r in recs) / n,
        "rollout/episodes": n,
        "rollout/steps_per_s": result.steps / result.seconds if result.seconds > 0 else math.nan,
        "rollout/worker_failures": result.worker_failures,
        "rollout/episodes_rerun": result.episodes_rerun,
        "rollout/nonfinite_actions": sum(r.nonfinite_actions for r in recs),
        # Where the episodes ran (the per-node counts are in the run's log: node names vary from run to run).
        "cluster/nodes_alive": result.nodes_alive,
        "cluster/nodes_used": len(result.episodes_per_node),
        "cluster/nodes_lost": len(result.nodes_lost),
        "cluster/episodes_busiest_node": max(result.episodes_per_node.values(), default=0),
    }
    if result.shield is not None:
        out.update(result.shield.metrics())
    out.update(
        {
            "plant/scale": config.env.plant_scale,
            "plant/delay": config.env.plant_delay,
            "plant/knows_delay": float(config.shield.enabled and config.shield.knows_delay),
        }
    )
    return out


def nodes_line(result: IterationResult) -> str:
    """Which node ran how many of the iteration's episodes, and the nodes lost, for the log."""
    counts = ", ".join(f"{name} {k}" for name, k in sorted(result.episodes_per_node.items()))
    lost = f" | nodes lost: {', '.join(result.nodes_lost)}" if result.nodes_lost else ""
    return f"episodes per node: {counts} | {result.nodes_alive} nodes alive{lost}"


class MetricsLog:
    """metrics.csv plus TensorBoard events. Resuming after `completed` iterations keeps the rows of iterations
    0..completed-1 and drops what an interrupted run wrote after its last checkpoint, in both.

    The first row fixes the columns (a resumed run keeps the file's); `known` is the set of keys a row may
    carry at all (default: `METRICS`)."""

    def __init__(self, run_dir: Path, completed: int | None = None, known: Mapping[str, str] = METRICS) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.path = run_dir / METRICS_FILE
        self.known = known
        self.columns: list[str] | None = None
        if completed is not None and self.path.is_file():
            try:
                with self.path.open(newline="") as f:
                    rows = [r for r in csv.DictReader(f) if int(r["iteration"]) < completed]
            except (KeyError, ValueError, TypeError, csv.Error) as e:
                raise CheckpointError(
                    f"{self.path} is not a dexsafe metrics file ({type(e).__name__}: {e}); move it away to resume"
                ) from None
            if rows:
                self.columns = list(rows[0])
                self._rewrite(rows)
            else:
                self.path.unlink()
        elif self.path.exists():
            self.path.unlink()
        # purge_step: TensorBoard drops the events the interrupted run wrote after the checkpoint.
        self.tb = SummaryWriter(str(run_dir / "tb"), purge_step=completed)

    def _rewrite(self, rows: list[dict[str, Any]]) -> None:
        assert self.columns is not None
        tmp = self.path.with_name(self.path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.columns)
            w.writeheader()
            w.writerows(rows)
        tmp.replace(self.path)

    def write(self, row: Mapping[str, Any]) -> None:
        """Append one iteration's row; UnknownMetricError (nothing written) for a key not declared in `known`.
        A declared key that the file's columns lack (a run resumed by a newer dexsafe) becomes a new column."""
        row = dict(row)
        unknown = [k for k in row if k not in self.known]
        if unknown:
            raise UnknownMetricError(
                f"metric keys {unknown} are not declared: add them, with a description, to "
                "service.training.metrics.METRICS"
            )
        if self.columns is not None:
            late = [k for k in row if k not in self.columns]
            if late:
                # A run resumed by a newer dexsafe that records more: new columns, empty in the earlier rows.
                with self.path.open(newline="") as f:
                    rows = list(csv.DictReader(f))
                self.columns += late
                self._rewrite(rows)
        else:
            self.columns = list(row)
            with self.path.open("w", newline="") as f:
                csv.DictWriter(f, fieldnames=self.columns).writeheader()
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns).writerow(row)
        step = int(row["iteration"])
        for key, value in row.items():
            if key != "iteration" and isinstance(value, int | float) and math.isfinite(float(value)):
                self.tb.add_scalar(key, value, step)
        self.tb.flush()

    def close(self) -> None:
        self.tb.close()


def read_metrics(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / METRICS_FILE).open(newline="") as f:
        return list(csv.DictReader(f))
