"""Evaluation: the policy mean on seeded evaluation episodes, on the rollout service, with 95 % intervals."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from service.config import RunConfig
from service.rollout.pool import RolloutPool
from service.training.stats import mean_ci95, wilson_ci95


class EvalReport(NamedTuple):
    episodes: int
    success_rate: float  # %
    success_ci: tuple[float, float]  # % (Wilson)
    violations_per_episode: float
    violations_ci: float  # half-width of the 95 % interval
    violating_steps_per_episode: float
    violating_fraction_of_constrained: float
    cost_per_episode: float
    shield: dict[str, float] | None

    def summary(self) -> str:
        lo, hi = self.success_ci
        return (
            f"{self.episodes} episodes (mean action): success {self.success_rate:.1f} % "
            f"[95 % CI {lo:.1f}-{hi:.1f}], violations per episode {self.violations_per_episode:.2f} "
            f"± {self.violations_ci:.2f} (± is the 95 % CI's half-width), violating steps "
            f"{100 * self.violating_fraction_of_constrained:.2f} % of constrained steps"
        )


def evaluate_params(
    config: RunConfig,
    params: dict[str, np.ndarray],
    episodes: int,
    address: str | None = None,
    num_cpus: int | None = None,
    progress: bool = False,
) -> EvalReport:
    """Roll out the policy mean for `episodes` seeded evaluation episodes on the rollout service; with
    `progress`, a bar of finished episodes."""
    from tqdm import tqdm

    from service.rollout import cluster
    from service.rollout.runner import EVAL_STREAM

    cluster.connect(address, num_cpus=num_cpus)
    pool = RolloutPool(config)
    bar = tqdm(total=episodes, desc=f"eval {config.name}", unit="ep", disable=not progress, dynamic_ncols=True)
    try:
        result = pool.run_iteration(
            params, EVAL_STREAM, episodes, deterministic=True, on_progress=lambda done: bar.update(done - bar.n)
        )
    finally:
        bar.close()
        pool.shutdown()
    recs = result.records
    viol = np.array([r.violations for r in recs], dtype=np.float64)
    mean_v, ci_v = mean_ci95(viol)
    n_success = sum(r.success for r in recs)
    lo, hi = wilson_ci95(n_success, len(recs))
    constrained = sum(r.constrained_steps for r in recs)
    return EvalReport(
        episodes=len(recs),
        success_rate=100.0 * n_success / len(recs),
        success_ci=(100 * lo, 100 * hi),
        violations_per_episode=mean_v,
        violations_ci=ci_v,
        violating_steps_per_episode=float(np.mean([r.violating_steps for r in recs])),
        violating_fraction_of_constrained=sum(r.violating_steps for r in recs) / constrained if constrained else 0.0,
        cost_per_episode=float(np.mean([r.cost for r in recs])),
        shield=result.shield.metrics() if result.shield is not None else None,
    )
