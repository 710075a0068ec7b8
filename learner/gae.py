"""Generalised advantage estimation (Schulman et al. 2016, Eq. 16): one function for rewards and costs."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter


def bootstrap_next_values(
    values: NDArray[np.floating],
    episode_lengths: NDArray[np.integer],
    last_values: NDArray[np.floating],
    terminated: NDArray[np.bool_],
) -> NDArray[np.float64]:
    """V(s_{t+1}) for every step of a flat batch.

    Shapes: values[T], episode_lengths[E], last_values[E] (= V(last_obs)), terminated[E]; returns [T].
    Inside an episode it is the next step's value; at the last step it is V(last_obs) for a time-limit cut
    (the state had a future we did not sample) and 0 for a true terminal state (it has none).
    """
    values = np.asarray(values, dtype=np.float64)
    ends = np.cumsum(episode_lengths) - 1
    next_values = np.empty_like(values)
    next_values[:-1] = values[1:]
    next_values[ends] = np.where(terminated, 0.0, np.asarray(last_values, dtype=np.float64))
    return next_values


def gae(
    rewards: NDArray[np.floating],
    values: NDArray[np.floating],
    next_values: NDArray[np.floating],
    episode_ends: NDArray[np.bool_],
    gamma: float,
    lam: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (advantages[T], returns[T]) for a flat batch of episodes.

    Shapes: rewards, values, next_values (from `bootstrap_next_values`) and episode_ends are [T].
        delta_t = r_t + gamma * V(s_{t+1}) - V(s_t)
        A_t     = delta_t + gamma * lam * A_{t+1}     (the recursion restarts after each episode end)
    returns = A + V: the lambda-return; with lam = 1 the bootstrapped discounted return-to-go.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    deltas = rewards + gamma * np.asarray(next_values, dtype=np.float64) - values
    ends = np.flatnonzero(np.asarray(episode_ends, dtype=bool))
    if ends.size == 0 or ends[-1] != deltas.shape[0] - 1:
        raise ValueError("episode_ends must mark the last step of the batch as an episode end")
    advantages = np.empty_like(deltas)
    start: int = 0
    # Per episode, A is a first-order IIR filter of the reversed deltas: A_t = delta_t + (gamma*lam) A_{t+1}.
    # lfilter runs it in C; the recursion never crosses an episode boundary because each episode is separate.
    for end in ends:
        segment = deltas[start : end + 1][::-1]
        advantages[start : end + 1] = lfilter([1.0], [1.0, -gamma * lam], segment)[::-1]
        start = int(end) + 1
    return advantages, advantages + values
