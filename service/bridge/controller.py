"""One control step on the robot side: model synchronised to the measured state, policy, shield, servo targets.

No Zenoh here: the bridge (`bridge.py`) feeds it states and publishes what it returns. The shield is
`service.task.shielded.ShieldedEnv` on the bridge's own copy of the model, the same code as in training and in
`dexsafe eval`; the bridge only sets its state instead of stepping it.

Told the robot's latency (`control_delay` k > 0 with `shield.knows_delay`), the bridge's environment carries a
`service.task.plant.Plant` of the nominal model (p = 0) and delay k, used only for what training's told shield
does with it: the commands the bridge sent queue in its delay line, the model runs forward with the one the robot
is applying now (sent k steps before the last), and the shield decides on the nominal model stepped from the
measured state through the k commands still on their way. It assumes that every command it sends is applied:
a hold it sends, or a command the robot misses, is not in its queue.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from learner.networks import NumpyPolicy
from service.bridge.hand import HandModel, HandState
from service.task.env import ConstrainedRelocateEnv
from service.task.plant import PlantSpec
from service.task.shielded import ShieldedEnv
from shield.config import ConstraintConfig, ShieldConfig
from shield.projection import ShieldStatus
from shield.telemetry import ShieldTelemetry


class _ExternallyDrivenShield(ShieldedEnv):
    """A `ShieldedEnv` whose environment is never stepped: whether the constraint is active comes from the
    synchronised state (in training it comes from the previous step's info)."""

    def set_constraint_active(self, active: bool) -> None:
        self._active = active


class Decision(NamedTuple):
    action: NDArray[np.float64]  # [30] the executed normalised action, in [-1, 1]
    targets: NDArray[np.float64]  # [30] joint position targets for the command (actuator order)
    status: str  # a ShieldStatus label
    correction: float  # |executed - policy| of the shield's decision joints
    constraint_active: bool


class Controller:
    """Owns the bridge's model, shield and per-period shield telemetry (used under the bridge's lock)."""

    def __init__(self, constraint: ConstraintConfig, shield: ShieldConfig, control_delay: int = 0) -> None:
        told = shield.enabled and shield.knows_delay and control_delay > 0
        self.env = ConstrainedRelocateEnv(constraint=constraint, plant=PlantSpec(0.0, control_delay) if told else None)
        self.plant = self.env.plant  # None unless the shield is told a delay
        self.shield_config = shield
        self.shielded = _ExternallyDrivenShield(self.env, shield)
        self.hand = HandModel(self.env)
        self.telemetry = ShieldTelemetry()
        self.tasks = 0
        self._ctrl = self.env.data.ctrl.copy()  # what the robot is executing: the last command sent (or k before)

    def start_task(self, state: HandState) -> None:
        """A new goal: the cylinder runs from the palm now to the ball now (Eq. 1's x_h and x_b)."""
        self.shielded.reset(options={"initial_state_dict": self.hand.initial_state(state)})
        self._ctrl = self.env.data.ctrl.copy()  # zero after a reset, as in the simulation
        self.tasks += 1

    def step(self, policy: NumpyPolicy, state: HandState) -> Decision | None:
        """The command for `state`, or None if the policy's output is not finite (the caller holds)."""
        hand, env = self.hand, self.env
        # The shield's prediction starts from the accelerations under the command being executed (qacc, and
        # data.ctrl as the previous action), so the model runs forward with that command applied.
        env.data.ctrl[:] = self._ctrl
        hand.sync(state, dynamics=self.shield_config.enabled)  # without the shield, kinematics are enough
        active = bool(env.evaluate_constraint(env.palm_pos, state.ball_pos)["constraint_active"])
        self.shielded.set_constraint_active(active)
        mean = policy.mean(hand.observation(state))
        executed, result = self.shielded.shield_action(mean)
        if not math.isfinite(float(executed.sum())):
            return None
        if active and self.shield_config.enabled:
            self.telemetry.count(result.status.label, result.correction, result.solve_us)
        ctrl = env.act_mean + np.clip(executed, -1.0, 1.0) * env.act_rng
        # The control the robot applies next: this command, or, with a told delay, the one sent k steps before.
        self._ctrl = ctrl if self.plant is None else self.plant.command(ctrl)
        return Decision(executed, hand.servo.targets(ctrl), result.status.label, result.correction, active)

    def reset_telemetry(self) -> ShieldTelemetry:
        old, self.telemetry = self.telemetry, ShieldTelemetry()
        return old


INACTIVE = ShieldStatus.INACTIVE.label
