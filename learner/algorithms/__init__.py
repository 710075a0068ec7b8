"""What differs between the policy-optimisation algorithms, one small object each.

The learner (`learner.learner.Learner`) does what they share: advantages, the surrogates and their gradients,
the Fisher-vector product, the backtracking line search and the value fits. An algorithm says three things:
the reward it optimises, the direction of its step, and which line-search points it accepts. Adding one (for
example PPO-Lagrangian's penalty) is a new file here and a line in `ALGORITHMS`.
"""

from __future__ import annotations

from learner.algorithms.base import Algorithm, Direction, Trial, within_trust_region
from learner.algorithms.cpo import Cpo
from learner.algorithms.lagrangian import TrpoLag, TrpoPid
from learner.algorithms.trpo import Trpo, TrpoRp
from learner.config import LearnerConfig

#: learner.algorithm -> the class that implements it.
ALGORITHMS: dict[str, type[Trpo] | type[Cpo]] = {
    "cpo": Cpo,
    "trpo": Trpo,
    "trpo_rp": TrpoRp,
    "trpo_lag": TrpoLag,
    "trpo_pid": TrpoPid,
}


def make_algorithm(config: LearnerConfig) -> Algorithm:
    """The algorithm object `config.algorithm` names, with its settings from `config`."""
    return ALGORITHMS[config.algorithm](config)


__all__ = [
    "ALGORITHMS",
    "Algorithm",
    "Cpo",
    "Direction",
    "Trial",
    "Trpo",
    "TrpoLag",
    "TrpoPid",
    "TrpoRp",
    "make_algorithm",
    "within_trust_region",
]
