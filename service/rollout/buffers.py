"""The rollout runner's per-step copies between its environments and its episode buffers, compiled.

`RolloutRunner._run_task` keeps every episode of a task in buffers indexed [episode, t]; each step it copies the
live environments' observations in, their actions out and their rewards and costs in. In numpy that was about
fifteen small fancy-indexing calls per step of all K environments; here it is three calls, each the same
arithmetic (the float64 -> float32 casts, `mean + noise * std` in the policy's dtype) so the buffers hold the same
bits (tests/rollout/test_runner_oracle.py).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True, nogil=True)
def observe(
    obs: NDArray[np.float64],
    rows: NDArray[np.int64],
    episode: NDArray[np.int64],
    steps: NDArray[np.int64],
    obs_buf: NDArray[np.floating],
    x: NDArray[np.floating],
    where: NDArray[np.int64],
) -> None:
    """For live row j (environment k = rows[j]): where[j] = (its episode, its step t); obs_buf[episode, t] and
    x[j] = obs[k] rounded to float32 (x: the float32 policy's input, as its own cast would give)."""
    for j in range(rows.shape[0]):
        k = rows[j]
        e, t = episode[k], steps[k]
        where[j, 0], where[j, 1] = e, t
        for d in range(obs.shape[1]):
            v = np.float32(obs[k, d])
            obs_buf[e, t, d] = v
            x[j, d] = v


@numba.njit(cache=True, nogil=True)
def act(
    mean: NDArray[np.floating],
    noise: NDArray[np.floating],
    std: NDArray[np.floating],
    rows: NDArray[np.int64],
    where: NDArray[np.int64],
    sample: bool,
    actions: NDArray[np.floating],
) -> None:
    """mean[j] += noise[k, t] * std (when `sample`), in place, and actions[k] = mean[j], for k = rows[j] at its
    step t = where[j, 1]."""
    for j in range(rows.shape[0]):
        k, t = rows[j], where[j, 1]
        for o in range(mean.shape[1]):
            v = mean[j, o]
            if sample:
                v += noise[k, t, o] * std[o]
                mean[j, o] = v
            actions[k, o] = v


@numba.njit(cache=True, nogil=True)
def record(
    rows: NDArray[np.int64],
    where: NDArray[np.int64],
    learned: NDArray[np.floating],
    learned_by_env: bool,
    reward: NDArray[np.float64],
    cost: NDArray[np.float64],
    truncated: NDArray[np.bool_],
    act_buf: NDArray[np.floating],
    rew_buf: NDArray[np.float64],
    cost_buf: NDArray[np.float64],
    ended: NDArray[np.int64],
) -> int:
    """After the step: act_buf[episode, t] = the learner's action (`learned`'s row k if `learned_by_env`, else
    its row j), rew_buf and cost_buf[episode, t] = reward[k], cost[k]; the environments whose episode was
    truncated go to `ended` (in row order); returns how many."""
    n = 0
    for j in range(rows.shape[0]):
        k = rows[j]
        e, t = where[j, 0], where[j, 1]
        src = k if learned_by_env else j
        for o in range(act_buf.shape[2]):
            act_buf[e, t, o] = learned[src, o]
        rew_buf[e, t] = reward[k]
        cost_buf[e, t] = cost[k]
        if truncated[k]:
            ended[n] = k
            n += 1
    return n


def load_kernels() -> None:
    """Compile (or load from numba's cache) these kernels, the policy's (`learner.networks`) and the task's
    (`service.task.kernels`) for the types the runner passes: the pool calls it once in the driver, so that its
    workers, started together, find them cached instead of each compiling them (seconds, on a first use after an
    install)."""
    from learner.networks import load_policy_kernels
    from service.task.kernels import load_kernels as load_task_kernels

    load_policy_kernels(np.float32)
    load_task_kernels()
    f32, f64, i64 = np.float32, np.float64, np.int64
    rows, where = np.zeros(1, i64), np.zeros((1, 2), i64)
    mean, actions = np.zeros((1, 1), f32), np.zeros((1, 1), f32)
    observe(np.zeros((1, 1)), rows, rows, rows, np.zeros((1, 1, 1), f32), np.zeros((1, 1), f32), where)
    act(mean, np.zeros((1, 1, 1), f32), np.zeros(1, f32), rows, where, True, actions)
    for learned in (mean, np.zeros((1, 1), f64)):  # the policy's sample, or the shield's output
        record(
            rows, where, learned, learned.dtype == f64, np.zeros(1), np.zeros(1), np.zeros(1, np.bool_),
            np.zeros((1, 1, 1), f32), np.zeros((1, 1)), np.zeros((1, 1)), np.zeros(1, i64),
        )  # fmt: skip
