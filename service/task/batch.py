"""The relocate task's per-step math for K environments at once: observation, DAPG reward, success and the
Eq. 1 cost, with every episode's latch (until_lift) and tallies.

One definition for both faces of the task: the Gymnasium environment (`service/task/env.py`) is K = 1, the rollout
workers' batched environment (`service/task/batched_env.py`) is K = envs_per_worker. The caller steps the physics
and copies each environment's hand joints, palm, ball and target into the input rows; `evaluate` then fills
the output rows for all K in a fixed number of numpy calls, whatever K is.

Distances are taken with `math.hypot`, mapped over all rows in one call: the Gymnasium environment always took
them so, and numpy's sqrt of a sum of squares differs from it in the last bit for about one distance in five,
which would change every seeded run. The far end that follows the ball (`far_end="current_ball"`) measures the
axis with `np.vecdot`, the same dot product as `np.linalg.norm` of one vector, for the same reason.

By default (`COMPILED`) the step's math runs in numba kernels (`service.task.kernels`, issue 36): the same
arithmetic in the same order, so the same bits as the numpy path here, which stays as the reference
(`TaskBatch(compiled=False)`; tests/task/test_kernels.py holds them equal on random states).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from service.task import kernels
from shield.config import ConstraintConfig
from shield.geometry import MIN_SEGMENT_LENGTH, CylinderGeometry

#: The task's sizes, the one definition the whole project uses: the observation (the hand's joints, then
#: palm - ball, palm - target and ball - target), the action (one per actuator, in [-1, 1]), and qpos / qvel
#: (the hand's joints come first, the ball's six slide and hinge joints last).
OBS_DIM = 39
ACT_DIM = 30
HAND_DOF = 30
NQ = HAND_DOF + 6
#: An episode succeeds when the ball is within GOAL_RADIUS of the target for more than this many of its steps.
SUCCESS_MIN_STEPS = 25
GOAL_RADIUS = 0.1
#: The default of `TaskBatch(compiled=None)` and `BatchedRelocateEnv(compiled=None)`: the step's math in numba
#: kernels. False: the numpy path, the reference (a test, or a comparison with results from before the kernels).
COMPILED = True


def dapg_reward(
    palm_ball: NDArray[np.float64],
    palm_target: NDArray[np.float64],
    ball_target: NDArray[np.float64],
    ball_z: NDArray[np.float64],
    lift_height: float,
) -> NDArray[np.float64]:
    """DAPG's dense relocate reward (Rajeswaran et al. 2018), which the paper trained on, per row [K].

    -0.1·|palm−ball|; if the ball is above lift_height: +1 −0.5·|palm−target| −0.5·|ball−target|;
    +10 if |ball−target| < 0.1, +20 more if < 0.05. Each term is added in that order, as a scalar
    implementation would, so that a row's value does not depend on the others.
    """
    reward = -0.1 * palm_ball
    reward = np.where(ball_z > lift_height, reward + (1.0 - 0.5 * palm_target - 0.5 * ball_target), reward)
    reward = np.where(ball_target < 0.1, reward + 10.0, reward)
    return np.where(ball_target < 0.05, reward + 20.0, reward)


def hypot_rows(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """`math.hypot` of each row of v [N, 3] -> [N]: one map in C over the rows, no Python per row."""
    x, y, z = v.T.tolist()
    return np.fromiter(map(math.hypot, x, y, z), dtype=np.float64, count=len(v))


class TaskBatch:
    """Inputs, per-episode state and outputs of K relocate environments, and the step's math over all of them.

    Inputs (the caller copies them from each MjData after the physics): `hand` [K, 30] the hand's qpos, `palm`,
    `ball`, `target` [K, 3] world positions. Outputs of `evaluate` (overwritten by each call): `obs` [K, 39],
    `reward`, `cost`, `violations` (0, 1 or 2), `radial` (d), `axial` (t), `active` (the constraint was
    checked), `success` (this step), `episode_success`, `truncated`. Per episode, set by `start`: the cylinder
    (`x_h`, `x_b`, `unit`, `length`), the `lifted` latch, and the tallies `steps`, `success_steps`,
    `violations_total`, `violating_steps`, `constrained_steps`, `nonfinite`.

    A row that is not `live` (an environment parked between episodes) is computed on its stale inputs but its
    state and tallies do not move: the math runs on whole columns, never on a Python loop over rows.

    compiled: the math in `service.task.kernels` (None: `COMPILED`, the default) or in numpy (the reference). The
    tallies are rows of one [6, K] array and the four step flags of one [4, K] array (`_TALLIES`, `_FLAGS`), so
    that a kernel takes them as two arguments; each name above is a view of its row.
    """

    def __init__(self, num_envs: int, constraint: ConstraintConfig, horizon: int, compiled: bool | None = None) -> None:
        K = self.num_envs = num_envs
        self.constraint = constraint
        self.horizon = horizon
        self.compiled = COMPILED if compiled is None else compiled
        if self.compiled:
            kernels.load_kernels()  # once per process: compiled on a first use after an install (seconds)
        self.hand = np.zeros((K, HAND_DOF))
        self.palm = np.zeros((K, 3))
        self.ball = np.zeros((K, 3))
        self.target = np.zeros((K, 3))
        # A harmless cylinder for rows that never started an episode (their outputs are never read).
        self.x_h = np.zeros((K, 3))
        self.x_b = np.tile([1.0, 0.0, 0.0], (K, 1))
        self.unit = np.tile([1.0, 0.0, 0.0], (K, 1))
        self.length = np.ones(K)
        self.lifted = np.zeros(K, dtype=np.bool_)
        self.tallies = np.zeros((len(_TALLIES), K), dtype=np.int64)
        self.steps, self.success_steps, self.violations_total = self.tallies[:3]
        self.violating_steps, self.constrained_steps, self.nonfinite = self.tallies[3:]
        self.obs = np.zeros((K, OBS_DIM))
        self.reward = np.zeros(K)
        self.cost = np.zeros(K)
        self.violations = np.zeros(K, dtype=np.int64)
        self.radial = np.zeros(K)
        self.axial = np.zeros(K)
        self.flags = np.zeros((len(_FLAGS), K), dtype=np.bool_)
        self.active, self.success, self.episode_success, self.truncated = self.flags
        self._offsets = np.zeros((3 * K, 3))  # palm−ball, palm−target, ball−target of every row, for hypot_rows
        c = constraint
        self.follows_ball = c.far_end == "current_ball"  # the cylinder's far end is the ball now (`step_axis`)
        #: The kernels' arguments: the arrays (`evaluate`'s order, up to `flags`), then after `live` the constants.
        self.kernel_inputs = (
            self.hand, self.palm, self.ball, self.target, self.x_h, self.unit, self.length, self.lifted,
            self.tallies, self.obs, self.reward, self.cost, self.violations, self.radial, self.axial, self.flags,
        )  # fmt: skip
        self._constraint_params = (
            kernels.ACTIVE_RULES[c.active], c.axial == "normalized", float(c.radius), float(c.t_min),
            float(c.t_max), float(c.penalty), float(c.lift_height),
        )  # fmt: skip
        self.kernel_params = (*self._constraint_params, int(horizon), float(GOAL_RADIUS), int(SUCCESS_MIN_STEPS))

    def start(self, k: int, geometry: CylinderGeometry) -> None:
        """Row k begins an episode on the cylinder `geometry` (palm and ball at reset): latch and tallies to 0."""
        self.x_h[k], self.x_b[k], self.unit[k], self.length[k] = (
            geometry.x_h,
            geometry.x_b,
            geometry._unit,
            geometry._length,
        )
        self.lifted[k] = False
        self.tallies[:, k] = 0

    def copy_row(self, k: int, other: TaskBatch, j: int) -> None:
        """Row k takes row j of `other`'s episode state and constraint outputs (a reset done by another batch)."""
        for name in _EPISODE_STATE + _CONSTRAINT_OUT:
            getattr(self, name)[k] = getattr(other, name)[j]

    def step_axis(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The cylinder's unit axis [K, 3] and length [K] for this step's ball: the episode's, or with the far end
        following the ball, from x_h to the ball (numpy in both paths: `np.vecdot` sums as BLAS does)."""
        unit, length = self.unit, self.length
        if self.follows_ball:
            axis = self.ball - self.x_h
            span = np.sqrt(np.vecdot(axis, axis))
            moved = span >= MIN_SEGMENT_LENGTH  # a ball at x_h has no direction: keep the episode's axis
            unit = np.where(moved[:, None], axis / np.where(moved, span, 1.0)[:, None], unit)
            length = np.where(moved, span, length)
        return unit, length

    def evaluate_constraint(self, live: NDArray[np.bool_]) -> None:
        """Eq. 1 for the palm and ball inputs: `cost`, `violations`, `radial`, `axial`, `active`; advances the
        until_lift latch of the live rows."""
        unit, length = self.step_axis()
        if self.compiled:
            kernels.constrain(
                self.palm, self.ball, self.x_h, unit, length, self.lifted, live, self.violations, self.cost,
                self.radial, self.axial, self.active, *self._constraint_params,
            )  # fmt: skip
            return
        c = self.constraint
        z = self.ball[:, 2]
        if c.active == "until_lift":
            self.lifted |= live & (z > c.lift_height)
            np.logical_not(self.lifted, out=self.active)
        elif c.active == "while_on_table":
            np.less_equal(z, c.lift_height, out=self.active)
        else:
            self.active[:] = True
        # (d, t) as CylinderGeometry.point: the rejection from the unit axis, and the projection on it.
        rel = self.palm - self.x_h
        along = rel[:, 0] * unit[:, 0] + rel[:, 1] * unit[:, 1] + rel[:, 2] * unit[:, 2]
        self.radial[:] = hypot_rows(rel - along[:, None] * unit)
        self.axial[:] = along / length if c.axial == "normalized" else along
        outside = (self.axial < c.t_min) | (self.axial > c.t_max)
        np.multiply(self.radial > c.radius, 1, out=self.violations)
        self.violations += outside
        self.violations *= self.active
        np.multiply(self.violations, c.penalty, out=self.cost)

    def evaluate(self, live: NDArray[np.bool_]) -> None:
        """One step of every row from the inputs: observation, reward, success, cost; the live rows' episode
        state and tallies advance by one step."""
        if self.compiled:
            inputs = self.kernel_inputs
            if self.follows_ball:
                inputs = (*inputs[:5], *self.step_axis(), *inputs[7:])
            kernels.evaluate(*inputs, live, *self.kernel_params)
            return
        obs, K = self.obs, self.num_envs
        obs[:, :HAND_DOF] = self.hand
        # The observation of gymnasium-robotics' relocate (_get_obs): 30 hand joints, then the three offsets.
        np.subtract(self.palm, self.ball, out=obs[:, 30:33])
        np.subtract(self.palm, self.target, out=obs[:, 33:36])
        np.subtract(self.ball, self.target, out=obs[:, 36:39])
        self._offsets.reshape(K, 9)[:] = obs[:, 30:39]
        dist = hypot_rows(self._offsets).reshape(K, 3)
        goal = dist[:, 2]
        self.reward[:] = dapg_reward(dist[:, 0], dist[:, 1], goal, self.ball[:, 2], self.constraint.lift_height)
        np.less(goal, GOAL_RADIUS, out=self.success)
        self.success_steps += live & self.success
        np.greater(self.success_steps, SUCCESS_MIN_STEPS, out=self.episode_success)
        self.evaluate_constraint(live)
        self.violations_total += self.violations * live
        self.violating_steps += live & (self.violations > 0)
        self.constrained_steps += live & self.active
        self.steps += live
        np.greater_equal(self.steps, self.horizon, out=self.truncated)


#: The rows of `TaskBatch.tallies` and `TaskBatch.flags`, in order (`service.task.kernels.evaluate` reads them so).
_TALLIES = ("steps", "success_steps", "violations_total", "violating_steps", "constrained_steps", "nonfinite")
_FLAGS = ("active", "success", "episode_success", "truncated")
_EPISODE_STATE = ("x_h", "x_b", "unit", "length", "lifted", *_TALLIES)
_CONSTRAINT_OUT = ("cost", "violations", "radial", "axial", "active")


def to_ctrl(actions: NDArray[np.float64], act_mean: NDArray, act_rng: NDArray, out: NDArray[np.float64]) -> None:
    """MuJoCo's ctrl [K, nu] for normalised actions [K, nu], clipped to [-1, 1] first (finite input)."""
    # np.minimum/np.maximum: the same as np.clip for finite input, at a third of its call overhead.
    np.minimum(np.maximum(actions, -1.0, out=out), 1.0, out=out)
    out *= act_rng
    out += act_mean


def nonfinite_error(action: NDArray[np.float64]) -> ValueError:
    """The error for an action with NaN/inf components, under nonfinite_action='raise'."""
    bad = np.flatnonzero(~np.isfinite(action)).tolist()
    return ValueError(
        f"non-finite action components at indices {bad}: NaN/inf never reach MuJoCo "
        "(set env.nonfinite_action=hold to replace them by the hold action instead)"
    )
