"""One episode, step by step, with the shield off and on from the same reset: what the shield changed.

`dexsafe eval` draws it (`service.cli.plots.plot_shield_trace`) for the run's final policy on its first evaluation
episode, so a user sees where the palm left the cylinder, where the shield stepped in and by how much. Runs in
the calling process: one environment, no Ray.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from service.config import RunConfig, override_config
from service.rollout.runner import make_envs
from shield.status import ShieldStatus

Policy = Callable[[NDArray[np.float64]], NDArray[np.floating]]


class Trace(NamedTuple):
    """Per step of one episode (arrays of the episode's length): the palm's distance from the cylinder's
    axis (m) and its axial coordinate t (Eq. 1, after the step), whether the constraint was checked, the
    number of its violated inequalities (0 when not checked), the shield's status (a `ShieldStatus` value;
    "inactive" throughout with the shield off) and its correction |executed − policy| of the decision
    actions."""

    radial: NDArray[np.float64]
    axial: NDArray[np.float64]
    active: NDArray[np.bool_]
    violations: NDArray[np.int64]
    status: list[str]
    correction: NDArray[np.float64]


def trace_episode(config: RunConfig, policy: Policy, seed: int, shield: bool) -> Trace:
    """Run `policy` (observation -> action) for one episode from reset seed `seed` with `config`'s
    environment and constraint, the shield (with `config.shield`'s settings) on or off."""
    config = override_config(config, [f"shield.enabled={str(shield).lower()}"])
    env = make_envs(config, 1)[0]
    columns: dict[str, list] = {k: [] for k in Trace._fields}
    try:
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(np.asarray(policy(obs), dtype=np.float64))
            done = terminated or truncated
            columns["radial"].append(info["radial_distance"])
            columns["axial"].append(info["axial_t"])
            columns["active"].append(info["constraint_active"])
            columns["violations"].append(info["violations"])
            columns["status"].append(info.get("shield_status", ShieldStatus.INACTIVE.label))
            columns["correction"].append(info.get("shield_correction", 0.0))
    finally:
        env.close()
    return Trace(
        radial=np.array(columns["radial"], dtype=np.float64),
        axial=np.array(columns["axial"], dtype=np.float64),
        active=np.array(columns["active"], dtype=np.bool_),
        violations=np.array(columns["violations"], dtype=np.int64),
        status=columns["status"],
        correction=np.array(columns["correction"], dtype=np.float64),
    )
