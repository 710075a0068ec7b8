"""The face every algorithm shows the learner."""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from learner.cpo import CpoCase
from learner.lagrangian import MultiplierState
from learner.trust_region import MatVec


class Direction(NamedTuple):
    """The full step x[P] before the line search shortens it; CPO also says which case it met and its dual
    variables (NaN for the algorithms that have none)."""

    step: NDArray[np.float64]
    case: CpoCase | None
    lam: float
    nu: float


class Trial(NamedTuple):
    """One point of the line search, as changes from the old policy. Reward-surrogate changes are per step;
    cost-surrogate changes per episode (cost units, see `learner.learner`).

    cost_predicted is the step's predicted change of J_C (with `cost_gradient_folds`, the cost gradient shrunk
    to what other episodes of the batch confirm); expected and cost_linear are the batch's own first-order
    changes (g^T x and b^T x with the unshrunk b), which the surrogates should track on this batch."""

    kl: float
    improvement: float
    cost_change: float
    cost_predicted: float
    expected: float = float("nan")
    cost_linear: float = float("nan")


class Algorithm(Protocol):
    """What differs between TRPO, TRPO-RP, CPO and the Lagrangian TRPOs."""

    name: str
    #: fits the cost value network and steers the step with the cost surrogate's gradient b
    uses_cost: bool

    def rewards(self, rewards: NDArray[np.float64], costs: NDArray[np.float64]) -> NDArray[np.float64]:
        """The per-step reward[T] the algorithm maximises, from the task's reward[T] and cost[T]."""
        ...

    def observe(self, state: MultiplierState, j_c: float, target: float) -> MultiplierState:
        """The multiplier for this batch's step from its J_C and the J_C aimed at (`LearnerConfig.cost_target_at`;
        cost per episode); unchanged for the algorithms without one."""
        ...

    def advantages(
        self, reward_adv: NDArray[np.float64], cost_adv: NDArray[np.float64], state: MultiplierState
    ) -> NDArray[np.float64]:
        """The advantages[T] of the surrogate the step maximises, from the whitened reward advantages and the
        centred cost advantages (zeros unless `uses_cost`): the reward's, or the Lagrangian's."""
        ...

    def direction(self, g: NDArray[np.float64], b: NDArray[np.float64], c: float, fvp: MatVec) -> Direction:
        """The full step from the reward gradient g[P], the cost gradient b[P] (zeros unless `uses_cost`),
        c = J_C - cost limit (cost per episode) and the Fisher-vector product."""
        ...

    def accept(self, trial: Trial, c: float, direction: Direction) -> bool:
        """Whether the line search may stop at this point."""
        ...


def within_trust_region(kl: float, delta: float) -> bool:
    """The mean KL(old || new) of a trial step is finite and at most delta."""
    return bool(np.isfinite(kl) and kl <= delta)


def surrogates_plausible(trial: Trial, max_ratio: float) -> bool:
    """Neither surrogate moved more than max_ratio times its first-order change (0: no check).

    A step well inside the trust region on average can still put a few samples at importance ratios of 1e10
    when the policy's std is small; the surrogates then "improve" by orders of magnitude more than their
    gradients predict, and a test that only asks for improvement accepts the step (docs/learning.md)."""
    if max_ratio <= 0:
        return True
    pairs = ((trial.improvement, trial.expected), (trial.cost_change, trial.cost_linear))
    return all(np.isnan(lin) or abs(actual) <= max_ratio * max(abs(lin), 1e-12) for actual, lin in pairs)
