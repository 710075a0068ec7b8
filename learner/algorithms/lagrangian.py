"""TRPO on the Lagrangian: the reward advantage minus lam times the cost advantage, lam >= 0 set from J_C.

Both advantages are whitened before they are combined, so lam weighs the two on one scale, and the combination
is divided by 1 + lam (as OmniSafe's and Stooke et al.'s Lagrangian learners do) so that the step's objective
stays of order one however large lam grows: lam -> infinity is a pure cost-descent step. The trust region and
the line search are TRPO's. The multiplier's rules are `learner.lagrangian`; its state lives in
`LearnerState.multiplier`, so a resume continues it exactly.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from learner.algorithms.base import Direction, Trial, surrogates_plausible
from learner.algorithms.trpo import Trpo
from learner.lagrangian import MultiplierState, gradient_ascent, pid


def lagrangian_advantages(
    reward_adv: NDArray[np.float64], cost_adv: NDArray[np.float64], lam: float
) -> NDArray[np.float64]:
    """(A_R - lam A_C) / (1 + lam) per step [T], from whitened reward advantages and centred cost advantages
    (whitened here; a batch without a single cost gives zeros)."""
    std = float(cost_adv.std())
    whitened = cost_adv / std if std > 0 else np.zeros_like(cost_adv)
    return (reward_adv - lam * whitened) / (1.0 + lam)


class TrpoLag(Trpo):
    """TRPO-Lagrangian: lam <- max(0, lam + lr (J_C - cl)) once per batch, capped at lambda_max."""

    name = "trpo_lag"
    uses_cost = True

    def observe(self, state: MultiplierState, j_c: float, target: float) -> MultiplierState:
        cfg = self.config
        return gradient_ascent(state, j_c, target, cfg.lagrangian_lr, cfg.lambda_max)

    def advantages(
        self, reward_adv: NDArray[np.float64], cost_adv: NDArray[np.float64], state: MultiplierState
    ) -> NDArray[np.float64]:
        return lagrangian_advantages(reward_adv, cost_adv, state.lam)

    def accept(self, trial: Trial, c: float, direction: Direction) -> bool:
        """TRPO's test, and both surrogates plausible (`surrogates_plausible`)."""
        return super().accept(trial, c, direction) and surrogates_plausible(trial, self.config.line_search_max_ratio)


class TrpoPid(TrpoLag):
    """TRPO with the PID Lagrangian (Stooke, Achiam and Abbeel 2020): TRPO-Lagrangian with another multiplier rule."""

    name = "trpo_pid"

    def observe(self, state: MultiplierState, j_c: float, target: float) -> MultiplierState:
        cfg = self.config
        return pid(state, j_c, target, cfg.pid_kp, cfg.pid_ki, cfg.pid_kd, cfg.pid_smoothing, cfg.lambda_max)
