"""Behaviour cloning of the policy mean on demonstrations (the paper: 25 human demonstrations)."""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import torch
from numpy.typing import NDArray

from learner.config import BCConfig
from learner.networks import GaussianPolicy


class BCResult(NamedTuple):
    """epoch_losses: mean minibatch MSE of each epoch; log_std[A]: the log-std set from the demonstrations."""

    epoch_losses: list[float]
    log_std: NDArray[np.float32]
    seconds: float


def bc_loss(policy: GaussianPolicy, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Mean squared error between the policy mean mu(obs)[B, A] and demo actions[B, A] (mean over B and A)."""
    return ((policy(obs) - actions) ** 2).mean()


def behaviour_clone(
    policy: GaussianPolicy,
    obs: NDArray[np.floating],
    actions: NDArray[np.floating],
    config: BCConfig,
    generator: torch.Generator,
) -> BCResult:
    """Fit the policy mean to demonstrations obs[N, D] -> actions[N, A] with minibatch Adam.

    Order: the observation normaliser first absorbs the demo observations (so the network sees normalised
    inputs from the start), then `epochs` passes of MSE regression of the mean, then the log-std per action
    dimension, clipped to [min_std, max_std]:
    - `std_source="actions"`: the std of the demo actions (the authors' code). It measures how much the
      demonstrator's actions vary over an episode, not how precisely they must be executed;
    - `std_source="residuals"`: the std of demo action - mu(obs) after the fit, the part of the demonstrator's
      behaviour the clone cannot explain: the noise level at which the clone's own samples stay as good as its
      mean (see docs/learning.md for the measurement).
    """
    obs = np.asarray(obs, dtype=np.float32)
    actions = np.asarray(actions, dtype=np.float32)
    if obs.ndim != 2 or actions.ndim != 2 or obs.shape[0] != actions.shape[0] or obs.shape[0] == 0:
        raise ValueError(
            f"demonstrations must be obs[N, D] and actions[N, A] with N >= 1, got {obs.shape} and {actions.shape}"
        )
    if obs.shape[1] != policy.obs_dim or actions.shape[1] != policy.act_dim:
        raise ValueError(
            f"demonstrations have obs/act dims {obs.shape[1]}/{actions.shape[1]}, the policy "
            f"expects {policy.obs_dim}/{policy.act_dim}"
        )
    if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(actions))):
        raise ValueError("demonstrations contain NaN or inf")
    start = time.perf_counter()
    policy.norm.update(obs)
    obs_t, act_t = torch.from_numpy(obs), torch.from_numpy(actions)
    opt = torch.optim.Adam([p for layer in policy.layers for p in layer.parameters()], lr=config.lr)
    losses = []
    n = obs.shape[0]
    for _ in range(config.epochs):
        perm = torch.randperm(n, generator=generator)
        total, batches = 0.0, 0
        for s in range(0, n, config.batch_size):
            idx = perm[s : s + config.batch_size]
            loss = bc_loss(policy, obs_t[idx], act_t[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total, batches = total + float(loss.detach()), batches + 1
        losses.append(total / batches)
    if config.std_source == "actions":
        spread = actions.std(axis=0)
    else:
        with torch.no_grad():
            spread = (act_t - policy(obs_t)).numpy().std(axis=0)
    std = np.clip(spread, config.min_std, config.max_std)
    with torch.no_grad():
        policy.log_std.copy_(torch.from_numpy(np.log(std).astype(np.float32)))
    return BCResult(losses, policy.log_std.detach().numpy().copy(), time.perf_counter() - start)
