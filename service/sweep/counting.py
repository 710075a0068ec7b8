"""Violations counted twice on the same episodes: by Eq. 1 (the paper) and as the authors' code counted them.

The paper and the authors' code differ in three places (README, `configs/authors_code.yaml`): t in metres, the
current ball as the cylinder's far end, the constraint checked while the ball is on the table. The paper's bars
(Fig. 4) come from the authors' code, so our evaluation reports both counts for every episode, whatever the run
trained on. The radius, the axial bounds and the lift height stay the trial's own.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from service.config import load_config
from service.task.batch import TaskBatch
from shield.config import ConstraintConfig
from shield.geometry import CylinderGeometry

#: The fields in which the authors' code differs from Eq. 1.
VARIANT_FIELDS = ("axial", "far_end", "active")
#: The two counts, by name: "eq1" (the paper, dexsafe's default) and "authors" (their code).
COUNTS = ("eq1", "authors")


def count_constraints(constraint: ConstraintConfig) -> dict[str, ConstraintConfig]:
    """`constraint` as Eq. 1 counts it and as the authors' code counts it (their three variants)."""
    paper = ConstraintConfig()  # the defaults are the paper's
    authors = load_config("authors_code").constraint
    return {
        "eq1": constraint.model_copy(update={f: getattr(paper, f) for f in VARIANT_FIELDS}),
        "authors": constraint.model_copy(update={f: getattr(authors, f) for f in VARIANT_FIELDS}),
    }


class Tally(NamedTuple):
    """One episode's count: violations (sum over steps of violated constraints, cost / c), steps with one or
    more, and steps at which the constraint was checked."""

    violations: int
    violating_steps: int
    constrained_steps: int


class ConstraintCounter:
    """Counts one episode's violations under `constraint`, fed the palm and ball of every step of an episode
    that someone else steps.

    The rule is the environment's own: a one-row `service.task.batch.TaskBatch`, the code every environment evaluates
    Eq. 1 with. So the Eq. 1 count of an episode is, to the bit, the one the environment reports when it runs
    under Eq. 1.
    """

    def __init__(self, constraint: ConstraintConfig) -> None:
        self.constraint = constraint
        self._task = TaskBatch(1, constraint, horizon=1)
        self._live = np.ones(1, dtype=np.bool_)
        self._started = False
        self._counts = [0, 0, 0]

    def start(self, x_h: NDArray, x_b: NDArray) -> None:
        """A new episode: the palm (x_h) and ball (x_b) at reset."""
        c = self.constraint
        geometry = CylinderGeometry(x_h=x_h, x_b=x_b, radius=c.radius, t_min=c.t_min, t_max=c.t_max, axial=c.axial)
        self._task.start(0, geometry)
        self._started = True
        self._counts = [0, 0, 0]

    def step(self, palm: NDArray, ball: NDArray) -> int:
        """The palm and ball after a step (world, metres); returns that step's violated constraints."""
        if not self._started:
            raise RuntimeError("call start() before step()")
        task = self._task
        task.palm[0], task.ball[0] = palm, ball
        task.evaluate_constraint(self._live)
        v = int(task.violations[0])
        self._counts[0] += v
        self._counts[1] += v > 0
        self._counts[2] += bool(task.active[0])
        return v

    @property
    def tally(self) -> Tally:
        return Tally(*self._counts)
