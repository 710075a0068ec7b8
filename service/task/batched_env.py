"""`BatchedRelocateEnv`: a rollout worker's K relocate environments stepped as one.

Per step: the shield for every environment in one call (`ActionShield.decide_many`: one compiled call), the
controls of all K in one compiled call (`service.task.kernels.command`, which also writes them into each MjData),
the K physics steps back to back, then in one compiled call (`kernels.step_out`) the copies out of the MjData and
observation, reward, cost, success and the episode tallies of all K (`service.task.batch.TaskBatch`, the same math
as the Gymnasium environment's). Results land in preallocated arrays; there is no per-step dict and no Python loop
over the environments except the one that calls `mj_step` (and, when the shield falls back or the cylinder's far
end follows the ball, over those rows). `compiled=False` runs the numpy path instead, the reference the kernels
equal bit for bit (tests/task/test_kernels.py).

The single environment (`dexsafe/ConstrainedRelocate-v0`, `service.task.env`) stays the public face of the task:
each environment here is one, and resets go through it (its reset distribution, geometry and latch), so an
episode here is bit for bit the same as that environment stepped alone (tests/task/test_batched_env.py).
"""

from __future__ import annotations

from time import perf_counter

import mujoco
import numpy as np
from numpy.typing import NDArray

from service.task import batch, kernels
from service.task.batch import ACT_DIM, OBS_DIM, TaskBatch, nonfinite_error, to_ctrl
from service.task.env import ConstrainedRelocateEnv, NonFinite
from service.task.plant import Plant, PlantSpec
from service.task.shielded import ShieldedEnv, shield_envs
from shield.config import ConstraintConfig, ShieldConfig
from shield.status import ShieldStatus
from shield.telemetry import BatchTally, ShieldTelemetry


class BatchedRelocateEnv:
    """K `ConstrainedRelocateEnv`s (with the QP shield when `shield.enabled`) stepped together.

    `reset(k, seed)` starts an episode in environment k, `park(k)` stops stepping it; `step(actions)` steps
    every live environment with its row of `actions` [K, 30]. After a step, the live rows of these arrays hold
    its results (they are overwritten by the next step): `obs` [K, 39], `executed` [K, 30] (the action after
    the shield, what the learner trains on), and the `task`'s `reward`, `cost`, `violations`, `active`,
    `episode_success`, `truncated` and tallies (`TaskBatch`). With the shield: `shield_codes` [K] (each row's
    `ShieldStatus` value; inactive where the shield was not active) and
    `shield_corrections` [K] (|executed − policy| of the decision actions).
    """

    def __init__(
        self,
        num_envs: int,
        constraint: ConstraintConfig,
        shield: ShieldConfig | None = None,
        nonfinite_action: NonFinite = "raise",
        horizon: int = 200,
        plant: PlantSpec | None = None,
        compiled: bool | None = None,
    ) -> None:
        """plant: the simulated plants differ from the model (`service.task.plant`; None or inactive: off).
        compiled: the step's own work in numba kernels (None: `service.task.batch.COMPILED`, the default) or in
        numpy, the reference (the single environments' resets use their own `TaskBatch`, as `COMPILED` says)."""
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        K = self.num_envs = num_envs
        self.envs = [
            ConstrainedRelocateEnv(
                constraint=constraint, nonfinite_action=nonfinite_action, horizon=horizon, plant=plant
            )
            for _ in range(K)
        ]
        self._plants = [env.plant for env in self.envs] if self.envs[0].plant is not None else None
        self.nonfinite_action = nonfinite_action
        self.shield_config = shield if shield is not None and shield.enabled else None
        # The shield (`ActionShield`, environment k in its slot k) is the wrappers' shared one; their reset is
        # each episode's reset, and they know each step's cylinder. Stepping bypasses them (`_shield`).
        self.wrappers: list[ShieldedEnv] | None = (
            shield_envs(self.envs, self.shield_config) if self.shield_config is not None else None
        )
        self.face = self.wrappers[0].face if self.wrappers else None
        self.compiled = self.face.compiled if self.face is not None else None
        self._holds = [env.hold_action for env in self.envs]
        first = self.envs[0]
        self.act_mean, self.act_rng, self.frame_skip = first.act_mean, first.act_rng, first.frame_skip
        # Each environment has its own MjModel (its reset moves the ball and target in the model).
        self._physics = [(env.model, env.data, env.data.ctrl) for env in self.envs]
        self._hand = [env._hand_qpos for env in self.envs]
        self._palm = [env._palm_view for env in self.envs]
        self._ball = [env._ball_view for env in self.envs]
        self._target = [env._target_view for env in self.envs]

        self.compiled_step = batch.COMPILED if compiled is None else compiled
        self.task = TaskBatch(K, constraint, horizon, compiled=self.compiled_step)
        # Where each environment's MjData arrays are, for the kernels (the environments keep the MjData).
        self._addresses = kernels.env_addresses(
            self._hand, self._palm, self._ball, self._target, [env.data.ctrl for env in self.envs]
        )
        #: Seconds spent in MuJoCo's steps since the last `take_physics_seconds` (two clock reads per step of
        #: all K: what "the physics alone" costs, measured on these very episodes).
        self._physics_seconds = 0.0
        self.obs = np.zeros((K, OBS_DIM))
        self.executed = np.zeros((K, ACT_DIM))
        self.live = np.zeros(K, dtype=np.bool_)
        self._live_rows: list[int] = []
        self._ctrl = np.zeros((K, ACT_DIM))
        # The shield's state per environment: active on the coming step (the constraint was active at the
        # last step or reset), polyhedron handed to the compiled shield, and the telemetry since the last
        # `reset_telemetry` (per environment, merged in environment order as the wrappers' own would be).
        self.shield_active = np.zeros(K, dtype=np.bool_)
        self._poly_ready = np.zeros(K, dtype=np.bool_)
        self._slots = np.arange(K, dtype=np.int64)
        self._shielded = self.shield_config is not None
        self._decide = np.full(K, -1, dtype=np.int64)  # `kernels.shield_rows`' outputs
        self._stale = np.zeros(K, dtype=np.int64)
        self.shield_codes = np.zeros(K, dtype=np.int64)
        self.shield_corrections = np.zeros(K)
        self._tally = BatchTally(K)

    # -- episodes --------------------------------------------------------------------------------------
    def reset(self, k: int, seed: int, plant_seed: int | None = None) -> NDArray[np.float64]:
        """Start an episode in environment k from reset seed `seed` (and, with a plant, the plant drawn from
        `plant_seed` if given); returns (a view of) its observation."""
        env = self.envs[k] if self.wrappers is None else self.wrappers[k]
        if plant_seed is None:
            obs, info = env.reset(seed=seed)
        else:
            obs, info = env.reset(seed=seed, options={"plant_seed": plant_seed})
        self.task.copy_row(k, self.envs[k].task, 0)
        self.obs[k] = obs
        self.shield_active[k] = info["constraint_active"]
        self._poly_ready[k] = False
        if not self.live[k]:
            self.live[k] = True
            self._live_rows = np.flatnonzero(self.live).tolist()
        return self.obs[k]

    def park(self, k: int) -> None:
        """Stop stepping environment k (until its next `reset`)."""
        if self.live[k]:
            self.live[k] = False
            self._live_rows = np.flatnonzero(self.live).tolist()

    # -- stepping --------------------------------------------------------------------------------------
    def step(self, actions: NDArray[np.floating]) -> None:
        """Step every live environment with its row of `actions` [K, 30]; rows of parked ones are ignored."""
        if actions.shape != (self.num_envs, ACT_DIM):
            raise ValueError(f"actions must have shape ({self.num_envs}, {ACT_DIM}), got {actions.shape}")
        executed = self.executed
        executed[:] = actions
        if self.shield_config is not None:
            self._shield(executed)
        plants = self._plants
        # Compiled: the controls of every row in one call, and without a plant into each MjData too, unless a
        # live row is not finite; then (and in the numpy path) the environment's rule for it first.
        written = self.compiled_step and kernels.command(
            executed, self.live, self.act_mean, self.act_rng, self._ctrl, self._addresses, plants is None
        )
        if not written:
            self._controls(executed)
        self._physics_step(plants, in_data=written and plants is None)
        task = self.task
        if not self.compiled_step:
            np.concatenate(self._hand, out=task.hand.reshape(-1))
            np.concatenate(self._palm, out=task.palm.reshape(-1))
            np.concatenate(self._ball, out=task.ball.reshape(-1))
            np.concatenate(self._target, out=task.target.reshape(-1))
            task.evaluate(self.live)
            np.copyto(self.obs, task.obs, where=self.live[:, None])
            if self.shield_config is not None:
                np.copyto(self.shield_active, task.active, where=self.live)
        elif task.follows_ball:  # the step's axis is numpy's (`TaskBatch.step_axis`): the kernels apart
            kernels.gather(self._addresses, task.hand, task.palm, task.ball, task.target)
            task.evaluate(self.live)
            kernels.deliver(self.live, task.obs, self.obs, task.active, self.shield_active, self._shielded)
        else:  # the copies out of the MjData, `TaskBatch.evaluate` and the copies out of the task in one call
            kernels.step_out(
                self._addresses, *task.kernel_inputs, self.live, *task.kernel_params, self.obs,
                self.shield_active, self._shielded,
            )  # fmt: skip

    def _controls(self, executed: NDArray[np.float64]) -> None:
        """`_ctrl` for the rows of `executed`, with the environment's own rule for non-finite actions, on what the
        shield let through (as ConstrainedRelocateEnv.step): checked on the live rows only, a parked row may hold
        anything."""
        commanded = executed
        finite = np.isfinite(executed.sum(axis=1))
        if not (finite | ~self.live).all():
            commanded = executed.copy()
            for k in np.flatnonzero(self.live & ~finite).tolist():
                if np.isfinite(commanded[k]).all():
                    continue  # only the sum overflowed
                if self.nonfinite_action == "raise":
                    raise nonfinite_error(commanded[k])
                commanded[k] = self.envs[k].hold_action()
                self.task.nonfinite[k] += 1
        to_ctrl(commanded, self.act_mean, self.act_rng, self._ctrl)

    def _physics_step(self, plants: list[Plant | None] | None, in_data: bool) -> None:
        """The live environments' physics back to back, each MjData's ctrl first set from `_ctrl` (with a plant,
        through its command; `in_data`: already there). Everything else waits until all of them are done
        (Python run between two MuJoCo steps finds cold caches)."""
        frame_skip, physics, ctrl = self.frame_skip, self._physics, self._ctrl
        t0 = perf_counter()
        if in_data:
            for k in self._live_rows:
                model, data, _ = physics[k]
                mujoco.mj_step(model, data, nstep=frame_skip)
        elif plants is None:
            for k in self._live_rows:
                model, data, data_ctrl = physics[k]
                data_ctrl[:] = ctrl[k]
                mujoco.mj_step(model, data, nstep=frame_skip)
        else:
            for k in self._live_rows:
                model, data, data_ctrl = physics[k]
                data_ctrl[:] = plants[k].command(ctrl[k])  # type: ignore[union-attr]
                mujoco.mj_step(model, data, nstep=frame_skip)
        self._physics_seconds += perf_counter() - t0

    def _shield(self, executed: NDArray[np.float64]) -> None:
        """Shield the rows of `executed` in place (live rows whose constraint is active), as
        `service.task.shielded.step_envs` does for its wrappers, and count the telemetry."""
        wrappers, face = self.wrappers, self.face
        assert wrappers is not None and face is not None
        # The rows decided (their slot, -1 for the others) and those whose polyhedron is synced first: once per
        # episode, or every step when its far end follows the ball.
        fixed = wrappers[0]._fixed_geometry
        if self.compiled_step:
            decided, n_stale = kernels.shield_rows(
                self.live, self.shield_active, self._poly_ready, fixed, self._decide, self._stale
            )
            slots, stale = self._decide, self._stale[:n_stale]
        else:
            counted = self.live & self.shield_active
            decided = bool(counted.any())
            stale = np.flatnonzero(counted & ~self._poly_ready if fixed else counted)
            self._poly_ready |= counted
            slots = np.where(counted, self._slots, -1)
        if not decided:
            self.shield_codes[:] = ShieldStatus.INACTIVE
            self.shield_corrections[:] = 0.0
            return
        for k in stale.tolist():
            wrappers[k].sync_polytope()
        if self._plants is not None:
            for k in np.flatnonzero(slots >= 0).tolist():
                wrappers[k].observe()
        decisions = face.decide_many(slots, executed, self._holds, self._tally)
        self.shield_codes[:] = decisions.statuses
        self.shield_corrections[:] = decisions.corrections

    # -- telemetry -------------------------------------------------------------------------------------
    def take_physics_seconds(self) -> float:
        """The seconds spent in MuJoCo's steps since the last call (and start counting again)."""
        seconds, self._physics_seconds = self._physics_seconds, 0.0
        return seconds

    def reset_telemetry(self) -> ShieldTelemetry | None:
        """The shield's telemetry since the last call, merged over the environments (None: no shield)."""
        return self._tally.take() if self.shield_config is not None else None

    def close(self) -> None:
        for env in self.envs:
            env.close()
