"""The constrained task as RLlib sees it: a registered env creator whose `env_config` is dexsafe's config.

`env_config` holds three of a run config's parts, checked like the run config (unknown keys are errors):

    {"constraint": {...ConstraintConfig fields...}, "shield": {...ShieldConfig fields...}, "horizon": 200}

The environment is `ConstrainedRelocateEnv`, wrapped in `ShieldedEnv` (the Gymnasium wrapper the shield already
is) when `shield.enabled`, then in `EpisodeTally`, which puts the episode's cost, violations and the shield's
counts into every step's `info["dexsafe"]`, so that a callback reads an episode's totals from its last info alone
(RLlib hands `on_episode_end` the episode's last chunk, not all of its steps).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import gymnasium
from pydantic import Field, ValidationError

from service.task.env import HORIZON, ConstrainedRelocateEnv
from service.task.shielded import ShieldedEnv
from shield.config import ConstraintConfig, Frozen, ShieldConfig

#: The name the task is registered under for RLlib (`config.environment(ENV_NAME, env_config=...)`).
ENV_NAME = "dexsafe-ConstrainedRelocate-v0"
#: The `info` key of `EpisodeTally`'s per-episode totals.
INFO_KEY = "dexsafe"


class TaskConfig(Frozen):
    """What RLlib's `env_config` may hold: the constraint, the shield and the episode length."""

    constraint: ConstraintConfig = Field(default_factory=ConstraintConfig)
    shield: ShieldConfig = Field(default_factory=ShieldConfig)
    horizon: int = Field(HORIZON, ge=1, description="steps per episode (paper: 200)")
    nonfinite_action: Literal["raise", "hold"] = Field(
        "raise", description="NaN/inf action: raise an error, or replace it by the hold action and count it"
    )


def task_config(env_config: Mapping[str, Any] | None) -> TaskConfig:
    """`env_config` (RLlib's `EnvContext` is a dict) checked; a ValueError names an unknown or invalid key."""
    try:
        return TaskConfig.model_validate(dict(env_config or {}))
    except ValidationError as e:
        from service.config import format_validation_error

        raise ValueError(f"dexsafe env_config: {format_validation_error(e, TaskConfig)}") from None


class EpisodeTally(gymnasium.Wrapper):
    """Adds `info["dexsafe"]`: this episode's totals so far (cost, violations, violating / constrained steps,
    success, and with the shield its shielded steps and interventions). The wrapped environment is unchanged."""

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, ConstrainedRelocateEnv):
            raise ValueError(f"EpisodeTally needs a ConstrainedRelocateEnv underneath, got {type(base).__name__}")
        self.base: ConstrainedRelocateEnv = base
        self.shielded = env if isinstance(env, ShieldedEnv) else None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        if self.shielded is not None:
            self.shielded.reset_telemetry()  # the telemetry from here on is this episode's
        info[INFO_KEY] = self._totals()
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info[INFO_KEY] = self._totals()
        return obs, reward, terminated, truncated, info

    def _totals(self) -> dict[str, float]:
        task = self.base.task
        violations = int(task.violations_total[0])
        out = {
            "steps": float(task.steps[0]),
            "cost": violations * self.base.constraint.penalty,  # Eq. 1: c per violated constraint per step
            "violations": float(violations),
            "violating_steps": float(task.violating_steps[0]),
            "constrained_steps": float(task.constrained_steps[0]),
            "success": float(task.episode_success[0]),
        }
        if self.shielded is not None:
            telemetry = self.shielded.telemetry
            out["shield_steps"] = float(telemetry.steps)
            out["shield_interventions"] = float(telemetry.interventions)
        return out


def make_env(env_config: Mapping[str, Any] | None = None) -> EpisodeTally:
    """The task for one RLlib environment slot: `env_config` as `TaskConfig`, the shield when enabled."""
    cfg = task_config(env_config)
    env: gymnasium.Env = ConstrainedRelocateEnv(
        constraint=cfg.constraint, horizon=cfg.horizon, nonfinite_action=cfg.nonfinite_action
    )
    if cfg.shield.enabled:
        env = ShieldedEnv(env, cfg.shield)
    return EpisodeTally(env)


def register(name: str = ENV_NAME) -> str:
    """Register the task with Ray Tune's registry (what RLlib's `config.environment(name)` looks up); returns
    the name. Call it in the driver: RLlib ships the registered creator to its EnvRunners."""
    from ray.tune.registry import register_env

    register_env(name, make_env)
    return name
