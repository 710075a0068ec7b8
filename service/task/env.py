"""`dexsafe/ConstrainedRelocate-v0`: the Adroit relocate task with the paper's cylinder constraint as a cost.

Built on gymnasium-robotics' `AdroitHandRelocate-v1` (its MJCF model, actuator settings and reset
distribution), but dexsafe steps the simulation and computes reward, success and cost itself:
- the released gymnasium-robotics 1.4.2 rewards *moving away* from the ball (+0.1·|palm−ball|); DAPG's dense
  reward, which the paper trained on, has −0.1·|palm−ball|;
- the cost of Eq. 1 needs the palm and ball positions at reset, which only the environment knows.
"""

from __future__ import annotations

import contextlib
import io
import math
from typing import Any, Literal

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

# gymnasium-robotics prints a notice on stderr at import that its v1 Adroit rewards changed; dexsafe computes
# the reward itself (below), so the notice only confuses users of dexsafe's output.
with contextlib.redirect_stderr(io.StringIO()):
    from gymnasium_robotics.envs.adroit_hand.adroit_relocate import AdroitHandRelocateEnv

from service.task.batch import (
    ACT_DIM,
    GOAL_RADIUS,
    OBS_DIM,
    SUCCESS_MIN_STEPS,
    TaskBatch,
    dapg_reward,
    nonfinite_error,
    to_ctrl,
)
from service.task.plant import Plant, PlantSpec
from shield.config import ConstraintConfig
from shield.geometry import CylinderGeometry

__all__ = ["ACT_DIM", "ENV_ID", "GOAL_RADIUS", "HORIZON", "OBS_DIM", "SUCCESS_MIN_STEPS", "ConstrainedRelocateEnv"]

ENV_ID = "dexsafe/ConstrainedRelocate-v0"
HORIZON = 200

NonFinite = Literal["raise", "hold"]


def dapg_relocate_reward(palm: NDArray, ball: NDArray, target: NDArray, lift_height: float = 0.04) -> float:
    """DAPG's dense relocate reward (Rajeswaran et al. 2018) of one state; `service.task.batch.dapg_reward` per row."""
    palm, ball, target = (np.asarray(v, dtype=np.float64) for v in (palm, ball, target))
    pb, pt, bt = (np.array([math.hypot(*v)]) for v in (palm - ball, palm - target, ball - target))
    return float(dapg_reward(pb, pt, bt, np.array([ball[2]]), lift_height)[0])


class ConstrainedRelocateEnv(gymnasium.Env[NDArray[np.float64], NDArray[np.float32]]):
    """Relocate the ball to the target; cost c per violated cylinder constraint per step (Eq. 1).

    Keyword arguments are the fields of `shield.config.ConstraintConfig` (radius, t_min, t_max, penalty,
    axial, far_end, active, lift_height), validated the same way, or a whole `constraint=` config.
    `nonfinite_action="raise"` rejects NaN/inf actions with a ValueError; `"hold"` replaces them by the
    action that holds every joint where it is and counts them in `info["nonfinite_actions"]`.
    `plant`: a simulated plant that differs from the model (`service.task.plant`; off by default): each
    episode's is drawn from `reset`'s `options["plant_seed"]` if given, else from (plant.seed, the reset seed);
    `info["plant_seed"]` at reset says which.
    """

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 100}  # noqa: RUF012

    def __init__(
        self,
        constraint: ConstraintConfig | None = None,
        nonfinite_action: NonFinite = "raise",
        horizon: int = HORIZON,
        render_mode: str | None = None,
        plant: PlantSpec | None = None,
        **constraint_fields: Any,
    ) -> None:
        base = constraint.model_dump() if constraint is not None else {}
        self.constraint = ConstraintConfig(**{**base, **constraint_fields})
        if nonfinite_action not in ("raise", "hold"):
            raise ValueError(f"nonfinite_action must be 'raise' or 'hold', got {nonfinite_action!r}")
        if not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
        self.nonfinite_action: NonFinite = nonfinite_action
        self.horizon = horizon
        self.render_mode = render_mode

        self._inner = AdroitHandRelocateEnv(render_mode=render_mode)
        self.model: mujoco.MjModel = self._inner.model
        self.data: mujoco.MjData = self._inner.data
        self.frame_skip: int = self._inner.frame_skip
        self.act_mean = np.asarray(self._inner.act_mean, dtype=np.float64)
        self.act_rng = np.asarray(self._inner.act_rng, dtype=np.float64)
        self._palm_site = self._inner.S_grasp_site_id
        self._target_site = self._inner.target_obj_site_id
        self._ball_body = self._inner.obj_body_id

        # Views into MjData, made once: MjData's attribute access builds a new numpy view on every call, and
        # step() reads these every step. MjData's arrays never move, so the views stay valid.
        self._ctrl = self.data.ctrl
        self._palm_view = self.data.site_xpos[self._palm_site]
        self._ball_view = self.data.xpos[self._ball_body]
        self._target_view = self.data.site_xpos[self._target_site]
        self._hand_qpos = self.data.qpos[: self.model.nq - 6]  # the 30 hand joints; the ball's 6 come last

        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(ACT_DIM,), dtype=np.float32)
        self.dt = self.model.opt.timestep * self.frame_skip

        self.geometry: CylinderGeometry | None = None
        # The step's math (observation, reward, cost, tallies) is `service.task.batch`'s, shared with the batched
        # environment of the rollout workers: this environment is a batch of one.
        self.task = TaskBatch(1, self.constraint, horizon)
        self._live = np.ones(1, dtype=np.bool_)
        self._ctrl_row = np.zeros((1, ACT_DIM))
        # Off (None, or p = 0 and no delay), nothing below is made and every step is today's.
        self.plant: Plant | None = (
            Plant(self.model, self.data, plant, self.frame_skip) if plant is not None and plant.active else None
        )
        self._plant_rng = np.random.default_rng(plant.seed) if self.plant is not None and plant is not None else None

    # -- state -----------------------------------------------------------------------------------------
    @property
    def palm_pos(self) -> NDArray[np.float64]:
        return self._palm_view.copy()

    @property
    def ball_pos(self) -> NDArray[np.float64]:
        return self._ball_view.copy()

    @property
    def target_pos(self) -> NDArray[np.float64]:
        return self._target_view.copy()

    @property
    def elapsed_steps(self) -> int:
        return int(self.task.steps[0])

    def get_env_state(self) -> dict[str, NDArray[np.float64]]:
        """qpos, qvel, obj_pos, target_pos (and more): what `reset(options={"initial_state_dict": ...})` takes."""
        return self._inner.get_env_state()

    def hold_action(self) -> NDArray[np.float64]:
        """The normalised action that holds every joint where it is, against gravity.

        Every actuator here is `force = gain·ctrl + bias1·q`. Holding needs the actuator to supply the bias
        force (gravity and Coriolis, MuJoCo's qfrc_bias) at the current q: ctrl = (qfrc_bias − bias1·q) / gain.
        Without the qfrc_bias term the heavy arm sags (ARRx by ~0.08 rad, ARTy drops to its limit). A joint
        resting on a limit that takes the load (ARTy at reset) is left on it rather than lifted off.
        """
        m = self.model
        joint = m.actuator_trnid[:, 0]
        q = self.data.qpos[m.jnt_qposadr[joint]]
        bias_force = self.data.qfrc_bias[m.jnt_dofadr[joint]]
        lo, hi = m.jnt_range[joint, 0], m.jnt_range[joint, 1]
        limited = m.jnt_limited[joint].astype(bool)
        on_limit = limited & (((q <= lo + 1e-3) & (bias_force > 0)) | ((q >= hi - 1e-3) & (bias_force < 0)))
        bias_force = np.where(on_limit, 0.0, bias_force)
        gain = m.actuator_gainprm[:, 0]
        bias = m.actuator_biasprm[:, 1]
        ctrl = np.clip((bias_force - bias * q) / gain, m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1])
        return np.clip((ctrl - self.act_mean) / self.act_rng, -1.0, 1.0)

    # -- gymnasium API ---------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        super().reset(seed=seed)
        inner = self._inner
        inner.np_random = self.np_random  # one generator: the ball and target draws follow `seed`
        plant_seed = self._perturb(seed, options) if self.plant is not None else None
        mujoco.mj_resetData(self.model, self.data)
        inner.reset_model()
        if options and "initial_state_dict" in options:
            inner.set_env_state(options["initial_state_dict"])
        if self.plant is not None:
            self.plant.start()
        c = self.constraint
        self.geometry = CylinderGeometry(
            x_h=self.palm_pos, x_b=self.ball_pos, radius=c.radius, t_min=c.t_min, t_max=c.t_max, axial=c.axial
        )
        self.task.start(0, self.geometry)
        obs = inner._get_obs()
        info = self.evaluate_constraint(self._palm_view, self._ball_view)
        if plant_seed is not None:
            info["plant_seed"] = plant_seed
        return obs, info

    def _perturb(self, seed: int | None, options: dict[str, Any] | None) -> tuple[int, ...]:
        """Draw this episode's plant (before the state's reset: `mj_setConst` runs in a scratch MjData)."""
        assert self.plant is not None and self._plant_rng is not None
        if options and options.get("plant_seed") is not None:
            plant_seed: tuple[int, ...] = (int(options["plant_seed"]),)
        else:
            episode = int(seed) if seed is not None else int(self._plant_rng.integers(2**63))
            plant_seed = (self.plant.spec.seed, episode)
        self.plant.perturb(plant_seed)
        return plant_seed

    def step(self, action: NDArray[np.float32]) -> tuple[NDArray[np.float64], float, bool, bool, dict[str, Any]]:
        if self.geometry is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (ACT_DIM,):
            raise ValueError(f"action must have shape ({ACT_DIM},), got {a.shape}")
        task = self.task
        # A finite sum proves every component finite in one reduction; only otherwise (NaN, inf, or an overflowing
        # sum of huge values) is each component checked.
        if not math.isfinite(float(a.sum())) and not np.isfinite(a).all():
            if self.nonfinite_action == "raise":
                raise nonfinite_error(a)
            a = self.hold_action()
            task.nonfinite[0] += 1
        to_ctrl(a[None], self.act_mean, self.act_rng, self._ctrl_row)
        if self.plant is None:
            self._ctrl[:] = self._ctrl_row[0]
        else:
            self._ctrl[:] = self.plant.command(self._ctrl_row[0])
        # Same integration as gymnasium's MujocoEnv.do_simulation, minus mj_rnePostConstraint, which only
        # feeds force sensors that this task does not have.
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        task.hand[0], task.palm[0], task.ball[0], task.target[0] = (
            self._hand_qpos,
            self._palm_view,
            self._ball_view,
            self._target_view,
        )
        task.evaluate(self._live)
        info = self._constraint_info()
        info["success"] = bool(task.success[0])
        info["success_steps"] = int(task.success_steps[0])
        info["episode_success"] = bool(task.episode_success[0])
        info["nonfinite_actions"] = int(task.nonfinite[0])
        return task.obs[0].copy(), float(task.reward[0]), False, bool(task.truncated[0]), info

    def evaluate_constraint(self, palm: NDArray[np.float64], ball: NDArray[np.float64]) -> dict[str, Any]:
        """Cost and geometry of one step with the palm at `palm` and the ball at `ball` (world, metres).

        Advances the `until_lift` latch: call it once per step, as `step()` does.
        """
        if self.geometry is None:
            raise RuntimeError("call reset() before evaluate_constraint()")
        self.task.palm[0], self.task.ball[0] = palm, ball
        self.task.evaluate_constraint(self._live)
        return self._constraint_info()

    def _constraint_info(self) -> dict[str, Any]:
        task = self.task
        return {
            "cost": float(task.cost[0]),
            "violations": int(task.violations[0]),
            "radial_distance": float(task.radial[0]),
            "axial_t": float(task.axial[0]),
            "constraint_active": bool(task.active[0]),
        }

    def render(self) -> Any:
        return self._inner.render()

    def close(self) -> None:
        self._inner.close()


def register() -> None:
    """Register `dexsafe/ConstrainedRelocate-v0` with gymnasium (idempotent)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point=ConstrainedRelocateEnv, max_episode_steps=HORIZON)
