"""The face every algorithm shows the learner."""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from learner.cpo import CpoCase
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
    cost-surrogate changes per episode (cost units, see `learner.learner`)."""

    kl: float
    improvement: float
    cost_change: float
    cost_predicted: float


class Algorithm(Protocol):
    """What differs between TRPO, TRPO-RP and CPO."""

    name: str
    #: fits the cost value network and steers the step with the cost surrogate's gradient b
    uses_cost: bool

    def rewards(self, rewards: NDArray[np.float64], costs: NDArray[np.float64]) -> NDArray[np.float64]:
        """The per-step reward[T] the algorithm maximises, from the task's reward[T] and cost[T]."""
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
