"""CPO (Achiam et al. 2017): the trust-region step that also keeps the linearised cost within its limit.

The step itself (the dual of the QP and its cases) is `learner.cpo.cpo_step`; this is how the learner uses it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from learner.algorithms.base import Direction, Trial, surrogates_plausible, within_trust_region
from learner.config import LearnerConfig
from learner.cpo import CpoCase, cpo_step
from learner.lagrangian import MultiplierState
from learner.trust_region import MatVec


class Cpo:
    """Maximise the reward surrogate subject to the trust region and c + b^T x <= 0 (Eq. 3)."""

    name = "cpo"
    uses_cost = True

    def __init__(self, config: LearnerConfig) -> None:
        self.config = config

    def rewards(self, rewards: NDArray[np.float64], costs: NDArray[np.float64]) -> NDArray[np.float64]:
        return rewards

    def observe(self, state: MultiplierState, j_c: float, target: float) -> MultiplierState:
        return state  # no multiplier

    def advantages(
        self, reward_adv: NDArray[np.float64], cost_adv: NDArray[np.float64], state: MultiplierState
    ) -> NDArray[np.float64]:
        return reward_adv

    def direction(self, g: NDArray[np.float64], b: NDArray[np.float64], c: float, fvp: MatVec) -> Direction:
        solution = cpo_step(
            g, b, c, fvp, self.config.kl_delta, self.config.cg_iters, self.config.recovery_cost_fraction
        )
        step = solution.step
        if solution.case is CpoCase.INFEASIBLE_RECOVERY:
            # Nothing safe within delta: the recovery may be longer (recovery_kl_delta >= delta). The program is
            # homogeneous in sqrt(delta) (its cost bound is kappa sqrt(2 delta s)), so scaling the step solves it
            # for the longer trust region.
            step = step * np.sqrt(self._recovery_delta / self.config.kl_delta)
        return Direction(step, solution.case, solution.lam, solution.nu)

    @property
    def _recovery_delta(self) -> float:
        return self.config.recovery_kl_delta or self.config.kl_delta

    def accept(self, trial: Trial, c: float, direction: Direction) -> bool:
        """KL within the trust region (recovery_kl_delta for an infeasible recovery); both surrogates within
        `line_search_max_ratio` of their first-order changes; the reward surrogate improving whenever the policy
        is feasible (c <= 0); the cost surrogate within the linearised bound."""
        recovering = direction.case is CpoCase.INFEASIBLE_RECOVERY
        if not within_trust_region(trial.kl, self._recovery_delta if recovering else self.config.kl_delta):
            return False
        if not surrogates_plausible(trial, self.config.line_search_max_ratio):
            return False
        if c <= 0 and not trial.improvement > 0:
            return False
        if recovering:
            return trial.cost_change < 0  # no safe point in reach: any real decrease of cost is progress
        # Linearised constraint c + change <= 0, i.e. change <= -c; a shortened recovery step may not reach
        # it (then the bound is its own prediction); the tolerance absorbs second-order error.
        pred = trial.cost_predicted
        bound = max(-c, pred) + self.config.line_search_cost_tol * abs(pred)
        return trial.cost_change <= bound
