"""`ActionShield`: the shield's one face. It decides the action to execute for one environment's policy action,
or for a batch of them, with the compiled kernel (`shield.kernel`) or the Python reference
(`shield.action_map` + `shield.projection`), for `num_slots` environments of one model (a slot each).

Per slot it owns the reference's action map and QP shield, the slot's polyhedron (the prism inscribed in the
cylinder, stacked over the predicted horizons for the reference; one horizon for the kernel, which stacks it
itself) and the fallback (hold the palm). Which backend runs is `uses_compiled_kernel(config)`. It reads the
simulator state from each slot's MjData and knows nothing of environments: the caller says when an episode
starts (`reset`), which cylinder holds (`set_geometry`) and what holding the palm means (the `hold` action).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import NamedTuple

import mujoco
import numpy as np
from numpy.typing import NDArray

from shield.action_map import ArmActionMap, PredictiveActionMap
from shield.barrier import barrier_factors, barrier_map
from shield.config import ShieldConfig
from shield.geometry import CylinderGeometry
from shield.kernel import CompiledPredictiveShield
from shield.polytope import Polytope, inscribed_prism
from shield.projection import INSIDE_TOL, Projection, Shield
from shield.status import ShieldStatus
from shield.telemetry import BatchTally

Array = NDArray[np.float64]
#: The whole hold action [nu] of a slot's environment: evaluated only when the shield falls back.
Hold = Callable[[], Array]

_INACTIVE = int(ShieldStatus.INACTIVE)
_FALLBACK = int(ShieldStatus.FALLBACK)


def uses_compiled_kernel(config: ShieldConfig) -> bool:
    """Whether a shield with `config` runs the compiled kernel (else the Python reference)."""
    return (
        config.enabled
        and config.backend == "compiled"
        and config.predict == "dynamics"
        and config.solver == "closed_form"
        and config.lead_time == 0.0  # the compiled kernel has no lead term
    )


class Decisions(NamedTuple):
    """A batch's decisions, per row: the status (`ShieldStatus` values), |executed − policy| of the decision
    actions, and the solve time (µs; a compiled batch's time shared by its shielded rows, 0 when inside)."""

    statuses: NDArray[np.int64]
    corrections: Array
    solve_us: Array


class _Slot:
    """One environment's part of the shield: its model and data, the reference's map and QP, the polyhedron."""

    def __init__(
        self, config: ShieldConfig, model: mujoco.MjModel, data: mujoco.MjData, act_mean: Array, act_rng: Array,
        frame_skip: int,
    ) -> None:  # fmt: skip
        self.data = data
        self.action_map: ArmActionMap | PredictiveActionMap
        if config.predict == "dynamics":
            self.action_map = PredictiveActionMap(
                model, act_mean, act_rng, config.horizons, frame_skip, joints=config.joints
            )
        else:
            # ShieldConfig refuses joints='chain' with predict='steady_state'.
            self.action_map = ArmActionMap(model, act_mean=act_mean, act_rng=act_rng, joints=config.joints)  # type: ignore[arg-type]
        self.shield = Shield(config)
        self.decision = self.action_map.decision_index
        self.palm = data.site_xpos[self.action_map.site_id]  # a view: the palm now
        self.geometry: CylinderGeometry | None = None
        self.poly: Polytope | None = None  # stacked over the horizons (the reference's)
        self.one: tuple[Array, Array] | None = None  # one horizon's (A, b) (the kernel's)


class ActionShield:
    """The QP shield for `num_slots` environments of one model (see the module docstring).

    Per slot: `bind` it to its environment's model and MjData, `reset` it at every episode start, give it the
    episode's cylinder (`set_geometry`, again whenever the cylinder moves), then `decide` one action or
    `decide_many` a batch (one compiled call for all of them).
    """

    def __init__(
        self, config: ShieldConfig, act_mean: Array, act_rng: Array, frame_skip: int, num_slots: int = 1
    ) -> None:
        self.config = config
        self.num_slots = num_slots
        self._act_mean, self._act_rng, self._frame_skip = act_mean, act_rng, frame_skip
        self._stack = len(config.horizons) if config.predict == "dynamics" else 1  # horizons the polyhedron is for
        self._rows = config.sides + 2
        self._rho = barrier_factors(config)  # the barrier's rows (none: all zero)
        self._slots: list[_Slot | None] = [None] * num_slots
        self.compiled: CompiledPredictiveShield | None = None

    # -- slots -----------------------------------------------------------------------------------------------
    def bind(self, slot: int, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Make `slot` shield the environment simulated by (model, data). The compiled kernel is built from the
        first slot bound (its constants are the model's; every slot's model must have the same sizes)."""
        part = _Slot(self.config, model, data, self._act_mean, self._act_rng, self._frame_skip)
        self._slots[slot] = part
        if uses_compiled_kernel(self.config):
            if self.compiled is None:
                assert isinstance(part.action_map, PredictiveActionMap)
                self.compiled = CompiledPredictiveShield(part.action_map, self.config, num_slots=self.num_slots)
            self.compiled.bind(slot, data, model)

    def slot(self, slot: int) -> _Slot:
        part = self._slots[slot]
        if part is None:
            raise ValueError(f"ActionShield: slot {slot} is not bound")
        return part

    def reset(self, slot: int) -> None:
        """A new episode in `slot`: forget its polyhedron and warm starts, refresh the kernel's caches."""
        part = self.slot(slot)
        part.geometry = part.poly = part.one = None
        part.action_map.reset()
        if self.compiled is not None:
            self.compiled.reset(slot)

    def set_geometry(self, slot: int, geometry: CylinderGeometry) -> None:
        """The cylinder `slot`'s palm must stay in from now on: its polyhedron is the inscribed prism (built
        again only for a different geometry object)."""
        part = self.slot(slot)
        if part.geometry is geometry and part.poly is not None:
            return
        prism = inscribed_prism(geometry, self.config.sides, self.config.margin)
        part.geometry = geometry
        part.poly = self._stacked(prism)
        part.one = (np.ascontiguousarray(prism.A), np.ascontiguousarray(prism.b))
        if self.compiled is not None:
            self.compiled.set_polytope(slot, *part.one)

    def _stacked(self, poly: Polytope) -> Polytope:
        """The polyhedron once per predicted horizon (block diagonal), for predict='dynamics'."""
        if self._stack == 1:
            return poly
        stacked = np.asarray(np.kron(np.eye(self._stack), poly.A), dtype=np.float64)
        return Polytope(A=stacked, b=np.tile(poly.b, self._stack))

    def polytope(self, slot: int) -> Polytope:
        """The slot's polyhedron, stacked over the horizons (`set_geometry` first)."""
        poly = self.slot(slot).poly
        if poly is None:
            raise ValueError(f"ActionShield: set_geometry({slot}, ...) first")
        return poly

    def one_horizon(self, slot: int) -> tuple[Array, Array]:
        """The slot's polyhedron for one horizon, (A [F, 3], b [F]) (`set_geometry` first)."""
        one = self.slot(slot).one
        if one is None:
            raise ValueError(f"ActionShield: set_geometry({slot}, ...) first")
        return one

    # -- decisions -------------------------------------------------------------------------------------------
    def decide(self, slot: int, executed: Array, hold: Hold) -> tuple[Array, Projection]:
        """The action to execute for the policy's `executed` [nu] (float64, which this may write into or
        replace) in the slot's current state, and the shield's report."""
        if self.compiled is not None:
            return self._decide_compiled(slot, executed, hold)
        part = self.slot(slot)
        dec, config = part.decision, self.config
        palm = part.palm
        a0 = executed[dec].copy()

        def hold_decision() -> Array:
            return hold()[dec]

        if not math.isfinite(float(executed.sum())):  # NaN/inf: map the hold action; a0 stays non-finite
            executed = hold()
        amap = barrier_map(part.action_map.at(part.data, executed, config.lead_time), self._rho)
        if self._stack > 1:
            palm = np.concatenate([palm] * self._stack)  # np.tile costs ~10x more for this
        poly = self.polytope(slot)
        result = part.shield.project(a0, amap, poly, palm, hold_decision)
        lin = np.minimum(np.maximum(a0, -1.0), 1.0)  # where the map was linearised
        for _ in range(config.relinearize):
            if result.status not in (ShieldStatus.PROJECTED, ShieldStatus.RECOVERING):
                break
            recovering = result.status is ShieldStatus.RECOVERING
            if recovering and config.relinearize_recovery == "never":
                break  # keep the recovery as the first QP gave it (ShieldConfig.relinearize_recovery)
            if not np.max(np.abs(result.action - lin)) > config.relinearize_tol:
                break  # the map's error is second order in the move: negligible for a small one
            # The map is linear around the policy's action; re-linearise around the projected one and project
            # the policy's action again (Gauss-Newton on the non-linear palm map).
            lin = np.minimum(np.maximum(result.action, -1.0), 1.0)
            trial = executed.copy()
            trial[dec] = result.action
            amap = barrier_map(part.action_map.at(part.data, trial, config.lead_time), self._rho)
            if np.max(poly.A @ (amap.p0 + amap.M @ lin) - poly.b) <= INSIDE_TOL:
                break  # the projected action is already inside at every horizon under its own map: keep it
            again = part.shield.project(a0, amap, poly, palm, hold_decision)
            if again.status is ShieldStatus.FALLBACK:
                break
            if recovering and config.relinearize_recovery == "best":
                # Keep the first answer unless the second is predicted (each under its own map) no further out at
                # the hard horizons.
                first = self._hard_excess(amap.p0 + amap.M @ lin, poly)
                trial[dec] = again.action
                second = barrier_map(part.action_map.at(part.data, trial, config.lead_time), self._rho)
                clipped = np.minimum(np.maximum(again.action, -1.0), 1.0)
                if self._hard_excess(second.p0 + second.M @ clipped, poly) > first:
                    break
            result = again._replace(solve_us=result.solve_us + again.solve_us)
        if result.status is not ShieldStatus.INACTIVE:
            executed[dec] = result.action
        return executed, result

    def _hard_excess(self, points: Array, poly: Polytope) -> float:
        """How far the worst of the stacked predicted `points` [3K] lies outside the polyhedron at the hard
        horizons (the first `hard_horizons`, or all)."""
        k = min(self.config.hard_horizons or self._stack, self._stack)
        rows = self._rows * k
        return float(np.max(poly.A[:rows, : 3 * k] @ points[: 3 * k] - poly.b[:rows]))

    def _decide_compiled(self, slot: int, executed: Array, hold: Hold) -> tuple[Array, Projection]:
        """`decide` by the compiled kernel: the same result as the reference, in one call."""
        compiled = self.compiled
        assert compiled is not None
        part = self.slot(slot)
        dec = part.decision
        A, b = self.one_horizon(slot)
        start = time.perf_counter()
        out, code = compiled.step(part.data, executed, A, b, part.palm, slot)
        if code == _INACTIVE:
            return executed, Projection(executed[dec], ShieldStatus.INACTIVE, 0.0, 0.0)
        solve_us = (time.perf_counter() - start) * 1e6
        if code == _FALLBACK:
            return self.fallback(slot, executed, hold, solve_us)
        correction = compiled.correction(slot)
        executed[dec] = out
        return executed, Projection(executed[dec], ShieldStatus(code), correction, solve_us)

    def fallback(self, slot: int, executed: Array, hold: Hold, solve_us: float = 0.0) -> tuple[Array, Projection]:
        """FALLBACK: hold the palm (the decision part of the hold action); a non-finite action is replaced by
        the whole hold action."""
        dec = self.slot(slot).decision
        a0 = executed[dec].copy()
        result = Shield._fallback(a0, lambda: hold()[dec], solve_us)
        if not math.isfinite(float(executed.sum())):
            executed = hold()
        executed[dec] = result.action
        return executed, result

    def decide_many(
        self, slots: NDArray[np.int64], actions: Array, holds: Sequence[Hold], tally: BatchTally | None = None
    ) -> Decisions:
        """`decide` for row r of `actions` [k, nu] (float64, C order) in slot slots[r] (-1: leave the row alone,
        INACTIVE), in place; holds[r]: row r's hold action. With the compiled kernel, one call for all rows.
        `tally`: count each shielded row's decision in its row (one compiled call, not a Python loop)."""
        k = len(slots)
        compiled = self.compiled
        if compiled is None:  # the Python reference, one row at a time
            statuses = np.full(k, _INACTIVE, dtype=np.int64)
            corrections, solve_us = np.zeros(k), np.zeros(k)
            for r in np.flatnonzero(slots >= 0).tolist():
                actions[r], result = self.decide(int(slots[r]), np.array(actions[r], dtype=np.float64), holds[r])
                statuses[r], corrections[r], solve_us[r] = result.status, result.correction, result.solve_us
            if tally is not None:
                tally.add(slots, statuses, corrections, solve_us)
            return Decisions(statuses, corrections, solve_us)
        statuses, corrections, solve_us = np.empty(k, dtype=np.int64), np.empty(k), np.empty(k)
        # One compiled call (`CompiledPredictiveShield.decide_many`): the refreshes, every row's decision, the
        # corrections and, unless a row fell back, the tally; Python around it runs on the caches the physics left.
        start = time.perf_counter()
        shielded, fallbacks, counted = compiled.decide_many(slots, actions, statuses, corrections, solve_us, tally)
        if not shielded:
            return Decisions(statuses, corrections, solve_us)
        share = (time.perf_counter() - start) * 1e6 / shielded
        if fallbacks:  # rows that fell back: hold their palms, then count the step
            for r in np.flatnonzero(statuses == _FALLBACK).tolist():
                actions[r], result = self.fallback(int(slots[r]), actions[r], holds[r], share)
                corrections[r] = result.correction
            if tally is not None:
                tally.add(slots, statuses, corrections, share)
        elif tally is not None:
            tally.add_solves(share, counted)
        solve_us *= share  # 1.0 where the status is not INACTIVE, else 0.0
        return Decisions(statuses, corrections, solve_us)
