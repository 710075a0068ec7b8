"""TRPO (Schulman et al. 2015), which ignores the cost, and TRPO on the cost-penalised reward r - k c."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from learner.algorithms.base import Direction, Trial, within_trust_region
from learner.config import LearnerConfig
from learner.lagrangian import MultiplierState
from learner.trust_region import MatVec, trpo_step


class Trpo:
    """Maximise the reward surrogate within the trust region (Eq. 2); the cost is measured, never used."""

    name = "trpo"
    uses_cost = False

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
        step = trpo_step(g, fvp, self.config.kl_delta, self.config.cg_iters)
        return Direction(step, None, float("nan"), float("nan"))

    def accept(self, trial: Trial, c: float, direction: Direction) -> bool:
        return within_trust_region(trial.kl, self.config.kl_delta) and trial.improvement > 0


class TrpoRp(Trpo):
    """TRPO on the penalised reward r - k c (the paper's TRPO-RP), k = `reward_penalty`."""

    name = "trpo_rp"

    def rewards(self, rewards: NDArray[np.float64], costs: NDArray[np.float64]) -> NDArray[np.float64]:
        return rewards - self.config.reward_penalty * costs
