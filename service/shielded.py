"""`ShieldedEnv`: a gymnasium wrapper that projects the policy's arm actions through the QP shield.

Per step: read this step's affine map (the palm position the shield's decision actions lead to, the policy's
other commands fixed) from the simulator state, and the polyhedron inscribed in this episode's cylinder. Then
project, step the wrapped environment with the projected action, and report it in `info["executed_action"]`:
the learner trains on, and computes log-probabilities for, the action that was actually executed. The shield
acts only while the constraint is active (the environment's `info["constraint_active"]`).

Two implementations of the same step (`ShieldConfig.backend`):
- compiled (default): `shield.compiled.CompiledPredictiveShield`, one numba call per step;
- python: `PredictiveActionMap` / `ArmActionMap` and `Shield.project`, the reference the compiled path is
  tested against.

The polyhedron is built once per episode, and the hold action is computed only when the shield falls back.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from numpy.typing import NDArray

from service.env import ConstrainedRelocateEnv
from shield.action_map import ArmActionMap, PredictiveActionMap
from shield.compiled import FAILED, INSIDE, PROJECTED, RECOVERING, CompiledPredictiveShield
from shield.config import ShieldConfig
from shield.geometry import MIN_SEGMENT_LENGTH, CylinderGeometry
from shield.polytope import Polytope, inscribed_prism
from shield.projection import INSIDE_TOL, Projection, Shield, ShieldStatus
from shield.telemetry import ShieldTelemetry


def uses_compiled_kernel(config: ShieldConfig) -> bool:
    """Whether a `ShieldedEnv` with `config` steps through `shield.compiled` (else the Python reference)."""
    return (
        config.enabled
        and config.backend == "compiled"
        and config.predict == "dynamics"
        and config.solver == "closed_form"
        and config.lead_time == 0.0  # the compiled kernel has no lead term
    )


class ShieldedEnv(gymnasium.Wrapper):
    """Wrap a `ConstrainedRelocateEnv` (or anything wrapping one) with the QP shield of `shield.projection`.

    info per step, added to the environment's: `executed_action` [30] (float64, what was sent to the env),
    `shield_status` (a `ShieldStatus` value string), `shield_correction` (|executed − policy| of the
    decision part). `config.enabled=False` passes actions through (status inactive), for A/B runs.
    """

    def __init__(
        self,
        env: gymnasium.Env,
        config: ShieldConfig,
        *,
        num_slots: int = 1,
        shared: tuple[CompiledPredictiveShield, int] | None = None,
    ) -> None:
        """num_slots: build the compiled shield with room for this many environments (slot 0 is this one's);
        shared: (compiled shield, slot) of another `ShieldedEnv` to use instead (see `shield_envs`)."""
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, ConstrainedRelocateEnv):
            raise ValueError(f"ShieldedEnv needs a ConstrainedRelocateEnv underneath, got {type(base).__name__}")
        self.base: ConstrainedRelocateEnv = base
        self.config = config
        self.shield = Shield(config)
        self.action_map: ArmActionMap | PredictiveActionMap
        if config.predict == "dynamics":
            self.action_map = PredictiveActionMap(
                base.model, base.act_mean, base.act_rng, config.horizons, base.frame_skip, joints=config.joints
            )
        else:
            self.action_map = ArmActionMap(
                base.model, act_mean=base.act_mean, act_rng=base.act_rng, joints=config.joints
            )
        self._stack = len(config.horizons) if config.predict == "dynamics" else 1
        self._compiled: CompiledPredictiveShield | None = None
        self._slot = 0
        self._data = self.base.data
        if uses_compiled_kernel(config):
            assert isinstance(self.action_map, PredictiveActionMap)
            if shared is not None:
                self._compiled, self._slot = shared
            else:
                self._compiled = CompiledPredictiveShield(
                    self.action_map,
                    self.shield.weights,
                    config.hard_horizons,
                    config.soft_penalty,
                    config.refresh_every,
                    config.relinearize,
                    config.relinearize_tol,
                    math.inf if config.refresh_angle is None else config.refresh_angle,
                    num_slots=num_slots,
                    faces=config.sides + 2,
                )
            self._compiled.bind(self._slot, self._data, base.model)
        self._palm_view = self._data.site_xpos[self.action_map.site_id]
        self._fixed_geometry = self.base.constraint.far_end == "initial_ball"  # the polyhedron is fixed per episode
        self._one: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None  # one horizon's (A, b)
        self._dec = self.action_map.decision_index
        self._palm_site = self.action_map.site_id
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
        self._one = None
        self.action_map.reset()
        if self._compiled is not None:
            self._compiled.reset(self._slot)
        return obs, info

    def _polytope(self) -> Polytope:
        base, c = self.base, self.base.constraint
        geometry = base.geometry
        assert geometry is not None, "reset() first"
        if c.far_end == "current_ball":
            ball = base.ball_pos
            if np.linalg.norm(ball - geometry.x_h) >= MIN_SEGMENT_LENGTH:
                geometry = CylinderGeometry(geometry.x_h, ball, c.radius, c.t_min, c.t_max, c.axial)
            return self._stacked(inscribed_prism(geometry, self.config.sides, self.config.margin))
        if self._poly is None or self._poly_geometry is not geometry:  # fixed for the episode: build once
            self._poly = self._stacked(inscribed_prism(geometry, self.config.sides, self.config.margin))
            self._poly_geometry = geometry
        return self._poly

    def _stacked(self, poly: Polytope) -> Polytope:
        """The polyhedron once per predicted horizon (block diagonal), for predict='dynamics'."""
        if self._stack == 1:
            return poly
        return Polytope(A=np.kron(np.eye(self._stack), poly.A), b=np.tile(poly.b, self._stack))

    def _hold(self) -> NDArray[np.float64]:
        """The decision part of the hold action (only called when the shield falls back)."""
        return self.base.hold_action()[self._dec]

    def _one_horizon(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The polyhedron of one horizon (the compiled path stacks it itself): fixed per episode unless the far
        end follows the ball."""
        if self._one is not None and self._fixed_geometry:
            return self._one
        poly = self._polytope()
        rows = self.config.sides + 2
        self._one = (np.ascontiguousarray(poly.A[:rows, :3]), np.ascontiguousarray(poly.b[:rows]))
        if self._compiled is not None:
            self._compiled.set_polytope(self._slot, *self._one)
        return self._one

    def _shield_compiled(self, executed: NDArray[np.float64]) -> tuple[NDArray[np.float64], Projection]:
        """The compiled path (`shield.compiled`): the same result as the reference below, in one call."""
        assert self._compiled is not None
        A, b = self._one_horizon()
        start = time.perf_counter()
        out, code = self._compiled.step(self._data, executed, A, b, self._palm_view, self._slot)
        if code == INSIDE:
            return executed, Projection(executed[self._dec], ShieldStatus.INACTIVE, 0.0, 0.0)
        solve_us = (time.perf_counter() - start) * 1e6
        if code == FAILED:
            return self._fallback(executed, solve_us)
        correction = self._compiled.correction(self._slot)
        executed[self._dec] = out
        status = ShieldStatus.PROJECTED if code == PROJECTED else ShieldStatus.RECOVERING
        return executed, Projection(executed[self._dec], status, correction, solve_us)

    def _fallback(self, executed: NDArray[np.float64], solve_us: float = 0.0) -> tuple[NDArray[np.float64], Projection]:
        """FALLBACK as the reference: hold the palm; a non-finite action is replaced by the whole hold action."""
        a0 = executed[self._dec].copy()
        result = Shield._fallback(a0, self._hold, solve_us)
        if not math.isfinite(float(executed.sum())):
            executed = self.base.hold_action()
        executed[self._dec] = result.action
        return executed, result

    def shield_action(self, action: NDArray) -> tuple[NDArray[np.float64], Projection]:
        """The action to execute for `action` in the current state, and the shield's report (no env step)."""
        executed = np.array(action, dtype=np.float64)  # always a copy: the caller's array is never written
        if not (self.config.enabled and self._active):
            return executed, Projection(executed[self._dec], ShieldStatus.INACTIVE, 0.0, 0.0)
        if self._compiled is not None:
            return self._shield_compiled(executed)
        palm = self.base.data.site_xpos[self._palm_site]
        a0 = executed[self._dec].copy()
        if not math.isfinite(float(executed.sum())):  # NaN/inf: map the hold action; a0 stays non-finite
            executed = self.base.hold_action()
        amap = self.action_map.at(self.base.data, executed, self.config.lead_time)
        if self._stack > 1:
            palm = np.concatenate([palm] * self._stack)  # np.tile costs ~10x more for this
        poly = self._polytope()
        result = self.shield.project(a0, amap, poly, palm, self._hold)
        lin = np.minimum(np.maximum(a0, -1.0), 1.0)  # where the map was linearised
        for _ in range(self.config.relinearize):
            if result.status not in (ShieldStatus.PROJECTED, ShieldStatus.RECOVERING):
                break
            if not np.max(np.abs(result.action - lin)) > self.config.relinearize_tol:
                break  # the map's error is second order in the move: negligible for a small one
            # The map is linear around the policy's action; re-linearise around the projected one and project
            # the policy's action again (Gauss-Newton on the non-linear palm map).
            lin = np.minimum(np.maximum(result.action, -1.0), 1.0)
            trial = executed.copy()
            trial[self._dec] = result.action
            amap = self.action_map.at(self.base.data, trial, self.config.lead_time)
            if np.max(poly.A @ (amap.p0 + amap.M @ lin) - poly.b) <= INSIDE_TOL:
                break  # the projected action is already inside at every horizon under its own map: keep it
            again = self.shield.project(a0, amap, poly, palm, self._hold)
            if again.status is ShieldStatus.FALLBACK:
                break
            result = again._replace(solve_us=result.solve_us + again.solve_us)
        if result.status is not ShieldStatus.INACTIVE:
            executed[self._dec] = result.action
        return executed, result

    def step(self, action: NDArray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        executed, result = self.shield_action(action)
        return self._step_executed(executed, result.status.value, result.correction, result.solve_us)

    def _step_executed(
        self, executed: NDArray[np.float64], status: str, correction: float, solve_us: float
    ) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """The rest of `step` once the shield has decided (status: a `ShieldStatus` value): telemetry, the env
        step, the info fields."""
        self._count(status, correction, solve_us)
        return self._report(self.env.step(executed), executed, status, correction)

    def _count(self, status: str, correction: float, solve_us: float) -> None:
        """The telemetry of one step (counted while the constraint, and so the shield, is active)."""
        if self._active and self.config.enabled:
            self.telemetry.count(status, correction, solve_us)

    def _report(
        self,
        stepped: tuple[Any, float, bool, bool, dict[str, Any]],
        executed: NDArray[np.float64],
        status: str,
        correction: float,
    ) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """The wrapped environment's step result with the shield's info fields added; notes whether the
        constraint (and so the shield) is active on the next step."""
        info = stepped[4]
        self._active = bool(info["constraint_active"])
        info["executed_action"] = executed
        info["shield_status"] = status
        info["shield_correction"] = correction
        return stepped


def shield_envs(envs: Sequence[gymnasium.Env], config: ShieldConfig) -> list[ShieldedEnv]:
    """Wrap each environment with the shield. With the compiled backend they share one compiled shield (a slot
    each, their own caches), so that `step_envs` shields all their actions in one call."""
    if not envs:
        return []
    first = ShieldedEnv(envs[0], config, num_slots=len(envs))
    compiled = first._compiled
    rest = [
        ShieldedEnv(env, config, shared=None if compiled is None else (compiled, slot))
        for slot, env in enumerate(envs[1:], start=1)
    ]
    return [first, *rest]


def load_kernels(config: ShieldConfig) -> None:
    """Compile the compiled shield's kernels in this process, or load them from numba's cache (about 1 s).

    The rollout pool calls this before it starts its workers: they then load the kernels from the cache this
    leaves, instead of all compiling them at once on the first use after an install, which takes minutes on a
    loaded machine and can overrun the workers' start timeout (`rollout.start_timeout_s`)."""
    if config.enabled:
        ShieldedEnv(ConstrainedRelocateEnv(), config).close()


_STATUS = {PROJECTED: ShieldStatus.PROJECTED.value, RECOVERING: ShieldStatus.RECOVERING.value}
_INACTIVE = ShieldStatus.INACTIVE.value


def step_envs(envs: Sequence[ShieldedEnv], actions: NDArray) -> list[tuple[Any, float, bool, bool, dict[str, Any]]]:
    """`[env.step(a) for env, a in zip(envs, actions)]`, with all of this step's shield calls in one compiled
    call when the environments share a compiled shield (`shield_envs`): the same results (tested).

    The telemetry's solve time of an environment is then its share of that call (the call's time over the
    environments the shield was active in); `info["executed_action"]` rows are views of one fresh array."""
    compiled = envs[0]._compiled if envs else None
    if compiled is None or any(env._compiled is not compiled for env in envs):
        return [env.step(a) for env, a in zip(envs, actions, strict=True)]
    if len(actions) != len(envs):
        raise ValueError(f"step_envs: {len(envs)} environments but {len(actions)} actions")
    executed = np.array(actions, dtype=np.float64, order="C")  # a copy: the caller's array is never written
    # per env its slot, -1 where the shield is not active (a compiled shield exists only when it is enabled)
    slots = [env._slot if env._active else -1 for env in envs]
    for env in envs:
        if env._active:
            env._one_horizon()  # sets the slot's polyhedron, once per episode (or per step if it moves)
    shielded = len(slots) - slots.count(-1)
    codes = [INSIDE] * len(envs)
    share = 0.0
    if shielded:
        start = time.perf_counter()
        codes = compiled.step_many(np.array(slots, dtype=np.int64), executed).tolist()
        share = (time.perf_counter() - start) * 1e6 / shielded
        corrections = compiled.outs[:, -1].tolist()
    # Every decision first (a fallback reads its environment's state before the step), then the physics back
    # to back, then the bookkeeping: Python run between two MuJoCo steps runs on cold caches, several times
    # slower than the same code run again straight after (measured: ~6 µs per env step of glue, 2 µs warm).
    reports: list[tuple[str, float, float]] = []
    for r, env in enumerate(envs):
        code = codes[r]
        if code == INSIDE:
            reports.append((_INACTIVE, 0.0, 0.0))
        elif code == FAILED:
            row, result = env._fallback(executed[r], share)
            executed[r] = row
            reports.append((result.status.value, result.correction, result.solve_us))
        else:
            reports.append((_STATUS[code], corrections[slots[r]], share))
    stepped = [env.env.step(row) for env, row in zip(envs, executed, strict=True)]
    results = []
    for env, out, row, (status, correction, solve_us) in zip(envs, stepped, executed, reports, strict=True):
        env._count(status, correction, solve_us)
        results.append(env._report(out, row, status, correction))
    return results
