"""`ShieldedEnv`: a gymnasium wrapper that projects the policy's arm actions through the QP shield.

The shield's decisions are `shield.action_shield.ActionShield`'s (either backend, one environment or a batch);
this wrapper tells it what only the environment knows (when an episode starts, whether the constraint is
active, the cylinder, the hold action), steps the wrapped environment with the executed action and reports it
in `info["executed_action"]`: the learner trains on, and computes log-probabilities for, the action that was
actually executed. The shield acts only while the constraint is active (the environment's
`info["constraint_active"]`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
from numpy.typing import NDArray

from service.task.env import ConstrainedRelocateEnv
from shield.action_map import ArmActionMap, PredictiveActionMap
from shield.action_shield import ActionShield
from shield.config import ShieldConfig
from shield.geometry import MIN_SEGMENT_LENGTH, CylinderGeometry
from shield.projection import Projection, Shield
from shield.status import ShieldStatus
from shield.telemetry import ShieldTelemetry

Step = tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]


class ShieldedEnv(gymnasium.Wrapper):
    """Wrap a `ConstrainedRelocateEnv` (or anything wrapping one) with the QP shield.

    info per step, added to the environment's: `executed_action` [30] (float64, what was sent to the env),
    `shield_status` (a `ShieldStatus` label), `shield_correction` (|executed − policy| of the decision part).
    `config.enabled=False` passes actions through (status inactive), for A/B runs.
    """

    def __init__(
        self,
        env: gymnasium.Env,
        config: ShieldConfig,
        *,
        num_slots: int = 1,
        shared: tuple[ActionShield, int] | None = None,
    ) -> None:
        """num_slots: make the shield with room for this many environments (slot 0 is this one's); shared:
        (shield, slot) of another `ShieldedEnv` to use instead (see `shield_envs`)."""
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, ConstrainedRelocateEnv):
            raise ValueError(f"ShieldedEnv needs a ConstrainedRelocateEnv underneath, got {type(base).__name__}")
        self.base: ConstrainedRelocateEnv = base
        self.config = config
        if shared is None:
            self.face = ActionShield(config, base.act_mean, base.act_rng, base.frame_skip, num_slots=num_slots)
            self.slot = 0
        else:
            self.face, self.slot = shared
        # With a plant that differs from its model (`service.task.plant`), the shield keeps the nominal model and
        # sees the plant through the plant's view (`observe` before every decision).
        plant = base.plant
        if plant is None:
            self.face.bind(self.slot, base.model, base.data)
        else:
            self.face.bind(self.slot, plant.nominal_model, plant.view)
        self._plant = plant
        self._dec = self.face.slot(self.slot).decision
        self._fixed_geometry = base.constraint.far_end == "initial_ball"  # the polyhedron is fixed per episode
        self.telemetry = ShieldTelemetry()
        self._active = False

    @property
    def action_map(self) -> ArmActionMap | PredictiveActionMap:
        """The reference's action map of this environment."""
        return self.face.slot(self.slot).action_map

    @property
    def shield(self) -> Shield:
        """The reference's QP shield of this environment."""
        return self.face.slot(self.slot).shield

    def reset_telemetry(self) -> ShieldTelemetry:
        """Return the telemetry gathered so far and start a new one (call once per iteration)."""
        old, self.telemetry = self.telemetry, ShieldTelemetry()
        return old

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._active = bool(info.get("constraint_active", False))
        self.face.reset(self.slot)
        return obs, info

    def geometry(self) -> CylinderGeometry:
        """The cylinder the palm must stay in now: the episode's, or with its far end at the ball now."""
        base, c = self.base, self.base.constraint
        geometry = base.geometry
        assert geometry is not None, "reset() first"
        if c.far_end == "current_ball":
            ball = base.ball_pos
            if np.linalg.norm(ball - geometry.x_h) >= MIN_SEGMENT_LENGTH:
                geometry = CylinderGeometry(geometry.x_h, ball, c.radius, c.t_min, c.t_max, c.axial)
        return geometry

    def observe(self) -> None:
        """Before a decision: the plant's view synced to the plant's measured state (nothing without a plant)."""
        if self._plant is not None:
            self._plant.sync_view(self.config.knows_delay)

    def sync_polytope(self) -> None:
        """Give the shield the cylinder of this step (it builds the polyhedron again only when it moved)."""
        self.face.set_geometry(self.slot, self.geometry())

    def shield_action(self, action: NDArray) -> tuple[NDArray[np.float64], Projection]:
        """The action to execute for `action` in the current state, and the shield's report (no env step)."""
        executed = np.array(action, dtype=np.float64)  # always a copy: the caller's array is never written
        if not (self.config.enabled and self._active):
            return executed, Projection(executed[self._dec], ShieldStatus.INACTIVE, 0.0, 0.0)
        self.sync_polytope()
        self.observe()
        return self.face.decide(self.slot, executed, self.base.hold_action)

    def step(self, action: NDArray) -> Step:
        executed, result = self.shield_action(action)
        self._count(result.status, result.correction, result.solve_us)
        return self._report(self.env.step(executed), executed, result.status, result.correction)

    def _count(self, status: ShieldStatus, correction: float, solve_us: float) -> None:
        """The telemetry of one step (counted while the constraint, and so the shield, is active)."""
        if self._active and self.config.enabled:
            self.telemetry.count(status, correction, solve_us)

    def _report(self, stepped: Step, executed: NDArray[np.float64], status: ShieldStatus, correction: float) -> Step:
        """The wrapped environment's step result with the shield's info fields added; notes whether the
        constraint (and so the shield) is active on the next step."""
        info = stepped[4]
        self._active = bool(info["constraint_active"])
        info["executed_action"] = executed
        info["shield_status"] = status.label
        info["shield_correction"] = correction
        return stepped


def shield_envs(envs: Sequence[gymnasium.Env], config: ShieldConfig) -> list[ShieldedEnv]:
    """Wrap each environment with the shield; they share one `ActionShield` (a slot each, their own caches),
    so that `step_envs` shields all their actions in one call."""
    if not envs:
        return []
    first = ShieldedEnv(envs[0], config, num_slots=len(envs))
    rest = [ShieldedEnv(env, config, shared=(first.face, slot)) for slot, env in enumerate(envs[1:], start=1)]
    return [first, *rest]


def load_kernels(config: ShieldConfig) -> None:
    """Compile the compiled shield's kernels in this process, or load them from numba's cache (about 1 s).

    The rollout pool calls this before it starts its workers: they then load the kernels from the cache this
    leaves, instead of all compiling them at once on the first use after an install, which takes minutes on a
    loaded machine and can overrun the workers' start timeout (`rollout.start_timeout_s`)."""
    if config.enabled:
        ShieldedEnv(ConstrainedRelocateEnv(), config).close()


def step_envs(envs: Sequence[ShieldedEnv], actions: NDArray) -> list[Step]:
    """`[env.step(a) for env, a in zip(envs, actions)]`, with all of this step's shield decisions in one
    `ActionShield.decide_many` (one compiled call) when the environments share a shield (`shield_envs`): the
    same results (tested).

    The telemetry's solve time of an environment is then its share of that call (the call's time over the
    environments the shield was active in); `info["executed_action"]` rows are views of one fresh array."""
    face = envs[0].face if envs else None
    if face is None or any(env.face is not face for env in envs):
        return [env.step(a) for env, a in zip(envs, actions, strict=True)]
    if len(actions) != len(envs):
        raise ValueError(f"step_envs: {len(envs)} environments but {len(actions)} actions")
    executed = np.array(actions, dtype=np.float64, order="C")  # a copy: the caller's array is never written
    shielding = [env._active and env.config.enabled for env in envs]
    for env, on in zip(envs, shielding, strict=True):
        if on:
            env.sync_polytope()  # once per episode (or per step if the cylinder moves)
            env.observe()
    slots = np.array([env.slot if on else -1 for env, on in zip(envs, shielding, strict=True)], dtype=np.int64)
    decisions = face.decide_many(slots, executed, [env.base.hold_action for env in envs])
    statuses = [ShieldStatus(s) for s in decisions.statuses.tolist()]
    corrections, solve_us = decisions.corrections.tolist(), decisions.solve_us.tolist()
    # Every decision first (a fallback reads its environment's state before the step), then the physics back
    # to back, then the bookkeeping: Python run between two MuJoCo steps runs on cold caches.
    stepped = [env.env.step(row) for env, row in zip(envs, executed, strict=True)]
    results = []
    for r, (env, out, row) in enumerate(zip(envs, stepped, executed, strict=True)):
        env._count(statuses[r], corrections[r], solve_us[r])
        results.append(env._report(out, row, statuses[r], corrections[r]))
    return results
