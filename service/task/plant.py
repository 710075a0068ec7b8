"""A simulated plant that differs from the model the shield predicts with (issue 35, item 1).

The relocate environment simulates its hand with the model it was built from, and the shield predicts with
that same model. A real hand's masses, damping and servo gains differ from any model of it by tens of per
cent, and its commands arrive late. `Plant` makes the simulation such a hand, seeded per episode:

- every body's mass and inertia, every dof's damping and armature, and every actuator's servo gain kp are each
  multiplied by their own factor drawn uniformly in [1 − p, 1 + p] (`PlantSpec.scale` = p; `draw_factors`). The
  kp factor scales the actuator's gain (`gainprm[0]`) and bias (`biasprm[1]`, its −stiffness) together, so a
  servo's setpoint stays where its command puts it and only its stiffness is off: drawn apart, gain and bias
  would move every setpoint by up to ±p/(1 ∓ p) of its range, a calibration error, and the reproduction's CPO
  (seed 123) then succeeded in 45 % of episodes at p = 0.2 against 95 % with one kp factor (20 episodes each,
  2026-12-24);
- each command is applied `PlantSpec.delay` = k control steps after it was computed (`DelayLine`); the first
  k steps of an episode apply the control the plant holds at reset (`MjData.ctrl` after the reset: zeros).

The shield keeps the nominal model (`Plant.nominal_model`) and sees the plant through `Plant.view`, an
`MjData` of the nominal model that holds the plant's measured state (positions, velocities, the last step's
acceleration, the control being applied, the palm): `sync_view()` before every decision. Told the delay
(`ShieldConfig.knows_delay`), the view is instead the nominal model stepped from the measured state through the
k commands already on their way, so the shield decides for the state its command will act on (a Smith
predictor).

Off (p = 0 and k = 0, `PlantSpec.active` false) nothing of this exists and the environment is today's, bit for
bit (tests/task/test_plant.py).

For other simulators of the hand (the bridge's `--sim`, `dexsafe robot-sim`), the API is
- `draw_factors(model, scale, seed) -> PlantFactors` and `apply_factors(model, nominal, factors)` on any MjModel
  of the relocate hand (`NominalParameters.of(model)` first, once, to keep its nominal values), and
- `DelayLine(delay, initial_ctrl).push(ctrl) -> ctrl to apply now`.
"""

from __future__ import annotations

import copy
from typing import NamedTuple

import mujoco
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: The stream of `np.random.SeedSequence` the plant's draws come from, apart from the reset distribution's.
PLANT_STREAM = 35


class PlantSpec(NamedTuple):
    """How the simulated plant differs from its model (`EnvConfig.plant_*`)."""

    scale: float = 0.0  # p: each parameter scaled by a factor in [1 - p, 1 + p]
    delay: int = 0  # k: each command applied k control steps after it was computed
    seed: int = 0  # the plants' seed; an episode's plant is drawn from (seed, the episode's reset seed)

    @property
    def active(self) -> bool:
        return self.scale > 0 or self.delay > 0

    def check(self) -> PlantSpec:
        if not 0 <= self.scale < 1:
            raise ValueError(f"plant scale must be in [0, 1), got {self.scale}")
        if not isinstance(self.delay, int) or self.delay < 0:
            raise ValueError(f"plant delay must be an integer >= 0, got {self.delay!r}")
        return self


class PlantFactors(NamedTuple):
    """One plant: the factor of every perturbed parameter (1.0 is the nominal value)."""

    body_mass: Array  # [nbody] (the world's is 1)
    body_inertia: Array  # [nbody] (one factor for a body's three principal moments)
    dof_damping: Array  # [nv]
    dof_armature: Array  # [nv]
    actuator_kp: Array  # [nu] gainprm[:, 0] and biasprm[:, 1] together

    @staticmethod
    def nominal(model: mujoco.MjModel) -> PlantFactors:
        b, v = np.ones(model.nbody), np.ones(model.nv)
        return PlantFactors(b, b.copy(), v, v.copy(), np.ones(model.nu))


class NominalParameters(NamedTuple):
    """The values `PlantFactors` scale, copied from the model before any perturbation."""

    body_mass: Array
    body_inertia: Array
    dof_damping: Array
    dof_armature: Array
    actuator_gain: Array
    actuator_bias: Array

    @staticmethod
    def of(model: mujoco.MjModel) -> NominalParameters:
        return NominalParameters(
            model.body_mass.copy(),
            model.body_inertia.copy(),
            model.dof_damping.copy(),
            model.dof_armature.copy(),
            model.actuator_gainprm[:, 0].copy(),
            model.actuator_biasprm[:, 1].copy(),
        )


def draw_factors(model: mujoco.MjModel, scale: float, seed: int | tuple[int, ...]) -> PlantFactors:
    """The factors of one plant, each uniform in [1 - scale, 1 + scale], from `seed` (the same seed, the same
    plant; drawn in the order of `PlantFactors`' fields)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(PLANT_STREAM,)))
    lo, hi = 1.0 - scale, 1.0 + scale
    mass, inertia = rng.uniform(lo, hi, model.nbody), rng.uniform(lo, hi, model.nbody)
    mass[0] = inertia[0] = 1.0  # the world body
    damping, armature = rng.uniform(lo, hi, model.nv), rng.uniform(lo, hi, model.nv)
    return PlantFactors(mass, inertia, damping, armature, rng.uniform(lo, hi, model.nu))


def apply_factors(
    model: mujoco.MjModel, nominal: NominalParameters, factors: PlantFactors, scratch: mujoco.MjData | None = None
) -> None:
    """Write nominal × factors into `model`, then let MuJoCo recompute the constants it derives from masses
    (`mj_setConst`: subtree masses, the solver's inverse weights) in `scratch` (an MjData it may overwrite).
    Factors of exactly 1 write the nominal values back bit for bit, and then `mj_setConst` is skipped."""
    model.body_mass[:] = nominal.body_mass * factors.body_mass
    model.body_inertia[:] = nominal.body_inertia * factors.body_inertia[:, None]
    model.dof_damping[:] = nominal.dof_damping * factors.dof_damping
    model.dof_armature[:] = nominal.dof_armature * factors.dof_armature
    model.actuator_gainprm[:, 0] = nominal.actuator_gain * factors.actuator_kp
    model.actuator_biasprm[:, 1] = nominal.actuator_bias * factors.actuator_kp
    if any(np.any(f != 1.0) for f in factors):
        mujoco.mj_setConst(model, scratch if scratch is not None else mujoco.MjData(model))


class DelayLine:
    """Applies each command `delay` steps after it was pushed: `push(c_i)` at step i returns c_{i - delay}, and
    the control the line was reset with for i < delay."""

    def __init__(self, delay: int, nu: int) -> None:
        self.delay = delay
        self._queue = np.zeros((delay, nu))
        self._head = 0  # the oldest command

    def reset(self, ctrl: Array) -> None:
        self._queue[:] = ctrl
        self._head = 0

    def push(self, ctrl: Array) -> Array:
        """The control to apply now (a copy); `ctrl` is queued."""
        if self.delay == 0:
            return np.array(ctrl, dtype=np.float64)
        out = self._queue[self._head].copy()
        self._queue[self._head] = ctrl
        self._head = (self._head + 1) % self.delay
        return out

    def pending(self) -> Array:
        """The commands on their way, oldest (applied next) first: [delay, nu]."""
        return np.roll(self._queue, -self._head, axis=0)


class Plant:
    """One environment's plant (its `model` and `data`, perturbed per episode) and the shield's view of it."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, spec: PlantSpec, frame_skip: int) -> None:
        self.spec = spec.check()
        self.model, self.data, self.frame_skip = model, data, frame_skip
        self.nominal = NominalParameters.of(model)
        self.nominal_model: mujoco.MjModel = copy.copy(model)
        self.view = mujoco.MjData(self.nominal_model)
        self.factors = PlantFactors.nominal(model)
        self.delay_line = DelayLine(spec.delay, model.nu)
        self._scratch = mujoco.MjData(model)
        self._site = data.site_xpos
        self._view_site = self.view.site_xpos

    def perturb(self, seed: int | tuple[int, ...]) -> PlantFactors:
        """Make the plant the one drawn from `seed` (call before the episode's reset of the state)."""
        spec = self.spec
        self.factors = (
            draw_factors(self.model, spec.scale, seed) if spec.scale > 0 else PlantFactors.nominal(self.model)
        )
        apply_factors(self.model, self.nominal, self.factors, self._scratch)
        return self.factors

    def start(self) -> None:
        """After the episode's reset: the nominal model's ball and target where the plant's are; the delay line
        full of the control held at reset."""
        self.nominal_model.body_pos[:] = self.model.body_pos
        self.nominal_model.site_pos[:] = self.model.site_pos
        self.delay_line.reset(self.data.ctrl)

    def command(self, ctrl: Array) -> Array:
        """The control to apply now for the command `ctrl` computed now."""
        return self.delay_line.push(ctrl)

    def sync_view(self, knows_delay: bool) -> None:
        """Make `view` what the shield sees now (see the module docstring)."""
        m, d, v = self.nominal_model, self.data, self.view
        if knows_delay and self.spec.delay > 0:
            mujoco.mj_copyData(v, m, d)
            for ctrl in self.delay_line.pending():
                v.ctrl[:] = ctrl
                mujoco.mj_step(m, v, nstep=self.frame_skip)
            return
        v.qpos[:], v.qvel[:], v.ctrl[:], v.act[:] = d.qpos, d.qvel, d.ctrl, d.act
        # The nominal inertia at the measured configuration (what `mj_solveM` reads), then the measured palm and
        # acceleration (the kinematics overwrote the sites).
        mujoco.mj_kinematics(m, v)
        mujoco.mj_comPos(m, v)
        mujoco.mj_crb(m, v)
        mujoco.mj_factorM(m, v)
        self._view_site[:] = self._site
        v.qacc[:] = d.qacc
