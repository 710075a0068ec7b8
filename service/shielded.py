"""`ShieldedEnv`: a gymnasium wrapper that projects the policy's translation action through the QP shield.

Per step: read this step's affine map (palm position commanded by the translation action, the policy's other
commands fixed) from the simulator state, the polyhedron inscribed in this episode's cylinder, project, step the
wrapped environment with the projected action and report it in `info["executed_action"]`: the learner trains on,
and computes log-probabilities for, the action that was actually executed.
The shield acts only while the constraint is active (the environment's `info["constraint_active"]`).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from numpy.typing import NDArray

from service.env import ConstrainedRelocateEnv
from shield.action_map import ArmActionMap
from shield.config import ShieldConfig
from shield.geometry import MIN_SEGMENT_LENGTH, CylinderGeometry
from shield.polytope import Polytope, inscribed_prism
from shield.projection import Projection, Shield, ShieldStatus
from shield.telemetry import ShieldTelemetry


class ShieldedEnv(gymnasium.Wrapper):
    """Wrap a `ConstrainedRelocateEnv` (or anything wrapping one) with the QP shield of `shield.projection`.

    info per step, added to the environment's: `executed_action` [30] (float64, what was sent to the env),
    `shield_status` (a `ShieldStatus` value string), `shield_correction` (|executed − policy| of the
    translation part). `config.enabled=False` passes actions through (status inactive), for A/B runs.
    """

    def __init__(self, env: gymnasium.Env, config: ShieldConfig) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, ConstrainedRelocateEnv):
            raise ValueError(
                f"ShieldedEnv needs a ConstrainedRelocateEnv underneath, got {type(base).__name__}"
            )
        self.base: ConstrainedRelocateEnv = base
        self.config = config
        self.shield = Shield(config)
        self.action_map = ArmActionMap(base.model, act_mean=base.act_mean, act_rng=base.act_rng)
        self.telemetry = ShieldTelemetry()
        self._active = False
        self._poly: Polytope | None = None
        self._poly_geometry: CylinderGeometry | None = None

    def reset_telemetry(self) -> ShieldTelemetry:
        """Return the telemetry gathered so far and start a new one (call once per iteration)."""
        old, self.telemetry = self.telemetry, ShieldTelemetry()
        return old

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._active = bool(info.get("constraint_active", False))
        self._poly = None
        return obs, info

    def _polytope(self) -> Polytope:
        base, c = self.base, self.base.constraint
        geometry = base.geometry
        assert geometry is not None, "reset() first"
        if c.far_end == "current_ball":
            ball = base.ball_pos
            if np.linalg.norm(ball - geometry.x_h) >= MIN_SEGMENT_LENGTH:
                geometry = CylinderGeometry(geometry.x_h, ball, c.radius, c.t_min, c.t_max, c.axial)
            return inscribed_prism(geometry, self.config.sides, self.config.margin)
        if self._poly is None or self._poly_geometry is not geometry:  # fixed for the episode: build once
            self._poly = inscribed_prism(geometry, self.config.sides, self.config.margin)
            self._poly_geometry = geometry
        return self._poly

    def shield_action(self, action: NDArray) -> tuple[NDArray[np.float64], Projection]:
        """The action to execute for `action` in the current state, and the shield's report (no env step)."""
        a = np.asarray(action, dtype=np.float64)
        if not self.config.enabled or not self._active:
            return a.copy(), Projection(a[:3].copy(), ShieldStatus.INACTIVE, 0.0, 0.0)
        base = self.base
        finite = bool(np.all(np.isfinite(a)))
        hold = base.hold_action()
        executed = a.copy() if finite else hold.copy()
        amap = self.action_map.at(base.data, executed, self.config.lead_time)
        result = self.shield.project(a[:3], amap, self._polytope(), base.palm_pos, hold[:3])
        executed[:3] = result.action
        return executed, result

    def step(self, action: NDArray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        executed, result = self.shield_action(action)
        if self.config.enabled and self._active:
            self.telemetry.record(result)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        self._active = bool(info.get("constraint_active", False))
        info["executed_action"] = executed
        info["shield_status"] = result.status.value
        info["shield_correction"] = result.correction
        return obs, reward, terminated, truncated, info
