"""dexsafe's Gaussian policy as the initial weights of RLlib's default PPO module (the behaviour-cloned start).

RLlib's default MLP module with `model_config()` below has the same sizes as dexsafe's policy: an actor encoder
39 -> 32 -> 32 (tanh), a linear head 32 -> 30 and, with `free_log_std=True`, a state-independent log-std. What it
lacks is dexsafe's observation normaliser, clip((obs - mean) / std, ±obs_clip). Two ways to carry it:

- exactly (`fold=False`): the normaliser as an env-to-module connector (`service.rllib.connector.with_normaliser`),
  the layers copied as they are: RLlib's mean equals dexsafe's for every observation (tested);
- folded into the first layer (`fold=True`), for a config without that connector:

      W0 (obs - m) / s + b0  =  (W0 diag(1/s)) obs + (b0 - W0 (m / s))

  exact only for observations the clip leaves alone, |obs - m| / s <= obs_clip in every dimension, up to float32
  rounding. The clip does bind: 3.7 % of the steps of the behaviour-cloned policy's own episodes have a dimension
  beyond it (`clipped_share`; docs/rllib.md), and there the folded policy acts differently.

The critic (PPO's value function) is not part of dexsafe's policy and keeps RLlib's initialisation, as dexsafe's
own value networks start untrained after behaviour cloning.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

#: RLlib's parameter names of the default PPO module's actor (encoder layers, head, free log-std).
ACTOR_KEYS = (
    ("encoder.actor_encoder.net.mlp.0.weight", "encoder.actor_encoder.net.mlp.0.bias"),
    ("encoder.actor_encoder.net.mlp.2.weight", "encoder.actor_encoder.net.mlp.2.bias"),
    ("pi.net.mlp.0.weight", "pi.net.mlp.0.bias"),
)
LOG_STD_KEY = "pi.log_std"


def model_config(hidden: tuple[int, ...] = (32, 32)) -> Any:
    """RLlib's `DefaultModelConfig` of dexsafe's policy: tanh MLP of `hidden`, free log-std, separate critic."""
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    return DefaultModelConfig(
        fcnet_hiddens=list(hidden), fcnet_activation="tanh", free_log_std=True, vf_share_layers=False
    )


def actor_weights(params: Mapping[str, NDArray[np.floating]], *, fold: bool) -> dict[str, NDArray[np.float32]]:
    """dexsafe policy parameters (`GaussianPolicy.numpy_params()`, or a loaded policy file) as RLlib actor
    weights: {RLlib parameter name: float32 array}; with `fold`, the normaliser folded into the first layer.

    Only dexsafe's default depth (two hidden layers) maps onto `ACTOR_KEYS`; ValueError for another."""
    n_layers = sum(1 for k in params if k.startswith("layers.") and k.endswith(".weight"))
    if n_layers != len(ACTOR_KEYS):
        raise ValueError(
            f"the policy has {n_layers} layers; RLlib's default module of model_config() maps {len(ACTOR_KEYS)} "
            "(two hidden layers): give model_config the policy's hidden sizes and a two-hidden-layer policy"
        )
    mean = np.asarray(params["obs_mean"], dtype=np.float64)
    std = np.asarray(params["obs_std"], dtype=np.float64)
    out: dict[str, NDArray[np.float32]] = {}
    for i, (w_key, b_key) in enumerate(ACTOR_KEYS):
        w = np.asarray(params[f"layers.{i}.weight"], dtype=np.float64)
        b = np.asarray(params[f"layers.{i}.bias"], dtype=np.float64)
        if i == 0 and fold:
            w, b = w / std[None, :], b - w @ (mean / std)  # float64, then rounded once
        out[w_key], out[b_key] = w.astype(np.float32), b.astype(np.float32)
    out[LOG_STD_KEY] = np.asarray(params["log_std"], dtype=np.float32).copy()
    return out


def clipped_share(params: Mapping[str, NDArray[np.floating]], obs: NDArray[np.floating]) -> float:
    """Share of observations obs[N, D] with some dimension that dexsafe's normaliser clips (where a folded first
    layer differs from dexsafe's policy)."""
    z = (np.asarray(obs, dtype=np.float64) - params["obs_mean"]) / params["obs_std"]
    return float(np.mean(np.any(np.abs(z) > float(np.asarray(params["obs_clip"])), axis=-1)))


def load_into_module(module: Any, params: Mapping[str, NDArray[np.floating]], *, fold: bool) -> None:
    """Write the actor weights into an RLlib torch RLModule in place (its critic is left as it is); `fold=False`
    for a module behind `ObsNormaliser`, `fold=True` for one that sees raw observations.

    Checks that every actor parameter exists with the same shape; ValueError naming the first that does not."""
    weights = actor_weights(params, fold=fold)
    state = module.state_dict()
    for key, value in weights.items():
        if key not in state:
            raise ValueError(f"the RLlib module has no parameter {key!r}: build it with service.rllib.model_config()")
        if tuple(state[key].shape) != value.shape:
            raise ValueError(f"{key}: the RLlib module has shape {tuple(state[key].shape)}, the policy {value.shape}")
    with torch.no_grad():
        for key, value in weights.items():
            state[key].copy_(torch.from_numpy(value))


def load_into_algorithm(algorithm: Any, params: Mapping[str, NDArray[np.floating]], *, fold: bool) -> None:
    """Set the policy as the actor of a built RLlib Algorithm's learners, then send the weights to every
    EnvRunner (so the first iteration samples with it). `fold=False` if the algorithm's config was made with
    `with_normaliser(config, params)` (exact), `fold=True` otherwise."""
    from ray.rllib.core import DEFAULT_MODULE_ID

    plain = {k: np.asarray(v) for k, v in params.items()}  # travels to the learner actors, if any

    def load(learner: Any) -> None:
        load_into_module(learner.module[DEFAULT_MODULE_ID], plain, fold=fold)

    algorithm.learner_group.foreach_learner(load)
    algorithm.env_runner_group.sync_weights(
        from_worker_or_learner_group=algorithm.learner_group, inference_only=True, timeout_seconds=60.0
    )


def action_mean(module: Any, obs: NDArray[np.floating]) -> NDArray[np.float32]:
    """The RLlib module's Gaussian mean mu[B, A] for obs[B, D] (its action distribution inputs, mean half)."""
    from ray.rllib.core.columns import Columns

    with torch.no_grad():
        out = module.forward_inference({Columns.OBS: torch.as_tensor(np.asarray(obs, dtype=np.float32))})
    inputs = out[Columns.ACTION_DIST_INPUTS].numpy()
    return inputs[:, : inputs.shape[1] // 2]
