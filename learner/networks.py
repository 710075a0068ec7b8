"""The Gaussian MLP policy, its numpy twin for rollout workers, the value MLPs and the observation normaliser.

Paper Section 4: policy = Gaussian MLP with two hidden layers of 32 (tanh, state-independent log-std);
value and cost-value = MLPs with two hidden layers of 128.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import NamedTuple, cast

import numba
import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

#: Added to the running variance before the square root, so constant observation dimensions stay finite.
NORM_EPS = 1e-8
LOG_2PI = float(np.log(2.0 * np.pi))


class RunningNorm(nn.Module):
    """Running mean / std of observations (parallel Welford update), applied as clip((x - mean) / std).

    The float64 statistics are updated only by `update`; `mean` and `std` are their float32 copies used in
    forward, so torch and the numpy twin normalise with bit-identical constants.
    """

    count: torch.Tensor
    mean64: torch.Tensor
    var64: torch.Tensor
    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, dim: int, clip: float) -> None:
        super().__init__()
        self.clip = float(clip)
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean64", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var64", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float32))
        self.register_buffer("std", torch.ones(dim, dtype=torch.float32))

    @torch.no_grad()
    def update(self, x: NDArray[np.floating]) -> None:
        """Fold a batch x[N, D] into the statistics (Chan et al. parallel variance)."""
        x64 = np.asarray(x, dtype=np.float64)
        n = float(x64.shape[0])
        if n == 0:
            return
        b_mean = torch.from_numpy(x64.mean(axis=0))
        b_var = torch.from_numpy(x64.var(axis=0))
        total = self.count + n
        delta = b_mean - self.mean64
        new_mean = self.mean64 + delta * (n / total)
        m2 = self.var64 * self.count + b_var * n + delta**2 * (self.count * n / total)
        self.mean64.copy_(new_mean)
        self.var64.copy_(m2 / total)
        self.count.copy_(total)
        self.mean.copy_(self.mean64.float())
        self.std.copy_(torch.sqrt(self.var64 + NORM_EPS).float())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.clamp((x - self.mean) / self.std, -self.clip, self.clip)


@torch.no_grad()
def preserve_first_layer(
    layer: nn.Linear,
    old_mean: torch.Tensor,
    old_std: torch.Tensor,
    new_mean: torch.Tensor,
    new_std: torch.Tensor,
) -> None:
    """Rescale the first layer so W'(x - m')/s' + b' == W(x - m)/s + b for every (unclipped) x.

    W' = W diag(s'/s), b' = b + W (m' - m)/s. Used when the normaliser moves, so the policy that collected the
    batch is still exactly pi_old of the update (importance ratios start at 1 on the data's own policy).
    """
    w = layer.weight
    layer.bias.add_(w @ ((new_mean - old_mean) / old_std))
    w.mul_((new_std / old_std).unsqueeze(0))


def linear_stack(sizes: Sequence[int]) -> nn.ModuleList:
    """Linear layers sizes[0] -> ... -> sizes[-1]; the owner applies its activation between them."""
    return nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(sizes))


def linears(stack: nn.ModuleList) -> list[nn.Linear]:
    """The layers of a `linear_stack`, typed as what they are."""
    return [cast(nn.Linear, layer) for layer in stack]


class GaussianPolicy(nn.Module):
    """pi(a|s) = N(mu_theta(norm(s)), diag(exp(log_std))^2): mu a tanh MLP, log_std state-independent."""

    activation = "tanh"

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int], init_log_std: float, obs_clip: float):
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, tuple(hidden)
        self.norm = RunningNorm(obs_dim, obs_clip)
        self.layers = linear_stack([obs_dim, *hidden, act_dim])
        # A near-zero output layer starts the policy at mean ~0 whatever the input (as mjrl's MLP policy).
        with torch.no_grad():
            linears(self.layers)[-1].weight.mul_(0.01)
            linears(self.layers)[-1].bias.zero_()
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))

    def mean_from_normalized(self, x: torch.Tensor) -> torch.Tensor:
        """mu[B, A] from already normalised observations x[B, D]."""
        for layer in self.layers[:-1]:
            x = torch.tanh(layer(x))
        return self.layers[-1](x)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """mu[B, A] from raw observations obs[B, D]."""
        return self.mean_from_normalized(self.norm(obs))

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log pi(a|s)[B] for obs[B, D], actions[B, A]."""
        return gaussian_log_prob(self(obs), self.log_std, actions)

    def policy_parameters(self) -> list[nn.Parameter]:
        """The parameters TRPO/CPO optimise (network weights and log-std; the normaliser is not learned)."""
        return [*self.layers.parameters(), self.log_std]

    def numpy_params(self) -> dict[str, NDArray[np.float32]]:
        """Everything `NumpyPolicy` needs, as float32 numpy arrays (safe to send to another process)."""
        out = {
            "obs_mean": self.norm.mean.numpy().copy(),
            "obs_std": self.norm.std.numpy().copy(),
            "obs_clip": np.array(self.norm.clip, dtype=np.float32),
            "log_std": self.log_std.detach().numpy().copy(),
        }
        for i, layer in enumerate(linears(self.layers)):
            out[f"layers.{i}.weight"] = layer.weight.detach().numpy().copy()
            out[f"layers.{i}.bias"] = layer.bias.detach().numpy().copy()
        return out


def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """log N(actions; mean, diag(exp(log_std))^2) summed over the action dimension: [B, A] -> [B]."""
    z = (actions - mean) * torch.exp(-log_std)
    return -0.5 * (z**2).sum(-1) - log_std.sum() - 0.5 * LOG_2PI * mean.shape[-1]


def gaussian_kl(
    mean_old: torch.Tensor, log_std_old: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor
) -> torch.Tensor:
    """Mean over the batch of KL(N_old || N_new) for diagonal Gaussians: means [B, A], log-stds [A] -> []."""
    var_old, var = torch.exp(2 * log_std_old), torch.exp(2 * log_std)
    kl = log_std - log_std_old + (var_old + (mean_old - mean) ** 2) / (2 * var) - 0.5
    return kl.sum(-1).mean()


class ValueNet(nn.Module):
    """V(x) = target_mean + target_std * f(x): a ReLU MLP on normalised observations with a rescaled output.

    ReLU rather than tanh: it is cheaper on CPU (the value fits dominate learner time) and is the usual choice
    for regression baselines. The output affine (target_mean, target_std) is reset to each batch's return
    statistics with the last layer compensated (the "preserving outputs" half of PopArt, van Hasselt 2016),
    so returns in the hundreds are fitted with well-scaled gradients.
    """

    target_mean: torch.Tensor
    target_std: torch.Tensor
    fitted: torch.Tensor

    def __init__(self, obs_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.layers = linear_stack([obs_dim, *hidden, 1])
        self.register_buffer("target_mean", torch.zeros((), dtype=torch.float32))
        self.register_buffer("target_std", torch.ones((), dtype=torch.float32))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    def normalized(self, x: torch.Tensor) -> torch.Tensor:
        """f(x)[B] in target-normalised units, x[B, D] already observation-normalised."""
        for layer in self.layers[:-1]:
            x = torch.relu(layer(x))
        return self.layers[-1](x).squeeze(-1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """V(x)[B] in return units."""
        return self.target_mean + self.target_std * self.normalized(x)

    @torch.no_grad()
    def set_target_stats(self, mean: float, std: float) -> None:
        """Move the output affine to (mean, std) without changing V: W' = W s/s', b' = (s b + m - m')/s'.

        Before the first fit V is arbitrary, so the affine is set without compensation: preserving an
        untrained V ~ 0 against returns in the hundreds would leave the network a large offset to learn
        at lr 1e-3.
        """
        std = max(float(std), 1e-6)
        if not bool(self.fitted):
            self.target_mean.fill_(mean)
            self.target_std.fill_(std)
            self.fitted.fill_(True)
            return
        last = linears(self.layers)[-1]
        ratio = self.target_std / std
        last.bias.mul_(ratio).add_((self.target_mean - mean) / std)
        last.weight.mul_(ratio)
        self.target_mean.fill_(mean)
        self.target_std.fill_(std)


class PolicySample(NamedTuple):
    """actions[B, A] sampled from the policy and their log-probabilities log_prob[B]."""

    actions: NDArray[np.floating]
    log_prob: NDArray[np.floating]


@numba.njit(cache=True, nogil=True, inline="always")
def _row_affine(
    h: NDArray[np.floating], w_t: NDArray[np.floating], b: NDArray[np.floating], out: NDArray[np.floating]
) -> None:
    out[:] = 0
    for i in range(h.shape[0]):
        hi = h[i]
        for o in range(out.shape[0]):  # no fastmath: every out[o] adds its products one by one, in i order
            out[o] += hi * w_t[i, o]
    for o in range(out.shape[0]):
        out[o] += b[o]


@numba.njit(cache=True, nogil=True)
def _normalised_affine(
    x: NDArray[np.floating],
    mean: NDArray[np.floating],
    std: NDArray[np.floating],
    clip: NDArray[np.floating],
    w_t: NDArray[np.floating],
    b: NDArray[np.floating],
    scratch: NDArray[np.floating],
    out: NDArray[np.floating],
) -> None:
    """out[B, O] = clip((x - mean) / std, -clip, clip) @ w_t + b for x[B, D], w_t[D, O] (`scratch`: [D]).

    The same operations in the same order as `NumpyPolicy.mean`'s numpy path, so the same bits: the
    normalisation and clip elementwise in the policy's dtype (a NaN stays NaN, as with np.clip), then each output
    summed over the inputs in index order from 0 (what np.einsum("bi,io->bo") does), the bias added last."""
    lo, hi = -clip[0], clip[0]
    for r in range(x.shape[0]):
        for i in range(x.shape[1]):
            v = (x[r, i] - mean[i]) / std[i]
            if v < lo:
                v = lo
            elif v > hi:
                v = hi
            scratch[i] = v
        _row_affine(scratch, w_t, b, out[r])


@numba.njit(cache=True, nogil=True)
def _affine(
    h: NDArray[np.floating], w_t: NDArray[np.floating], b: NDArray[np.floating], out: NDArray[np.floating]
) -> None:
    """out[B, O] = h[B, I] @ w_t[I, O] + b, each output summed in input order (as `_normalised_affine`)."""
    for r in range(h.shape[0]):
        _row_affine(h[r], w_t, b, out[r])


def load_policy_kernels(dtype: type[np.floating] = np.float32) -> None:
    """Compile (or load from numba's cache) the compiled forward pass's kernels for `dtype` in this process: the
    rollout pool calls it once in the driver, so its workers find them cached instead of compiling at once."""
    x, w, b = np.zeros((1, 2), dtype), np.zeros((2, 2), dtype), np.zeros(2, dtype)
    _normalised_affine(x, b, np.ones(2, dtype), np.ones(1, dtype), w, b, np.zeros(2, dtype), np.zeros((1, 2), dtype))
    _affine(x, w, b, np.zeros((1, 2), dtype))


class NumpyPolicy:
    """The Gaussian policy in numpy, for rollout workers: one batched forward for many environments.

    Built from `GaussianPolicy.numpy_params()` (or `policy_io.policy_from_bytes`). float32 by default, the
    precision the torch policy itself computes in; pass dtype=np.float64 for a reference evaluation.
    `compiled=True` runs the layers' arithmetic in numba kernels (`_normalised_affine`, `_affine`; the tanh stays
    numpy's): the same operations in the same order, so the same bits as the numpy path, for the rollout workers,
    where the numpy path's dozen calls per step were a few per cent of a worker's time (`docs/rollout.md`). Off
    by default: its first use in a fresh install compiles for a few seconds, which a real-time caller (the
    bridge) should not pay at its first decision.
    """

    def __init__(
        self, params: Mapping[str, NDArray[np.floating]], dtype: type[np.floating] = np.float32, compiled: bool = False
    ) -> None:
        missing = {"obs_mean", "obs_std", "obs_clip", "log_std", "layers.0.weight"} - set(params)
        if missing:
            raise ValueError(f"policy parameters lack {sorted(missing)}; got keys {sorted(params)}")
        self.dtype = dtype
        self.obs_mean = np.asarray(params["obs_mean"], dtype=dtype)
        self.obs_std = np.asarray(params["obs_std"], dtype=dtype)
        self.clip = float(np.asarray(params["obs_clip"]))
        self.log_std = np.asarray(params["log_std"], dtype=dtype)
        self.std = np.exp(self.log_std)
        n_layers = sum(1 for k in params if k.startswith("layers.") and k.endswith(".weight"))
        # Transposed, contiguous weights: each layer is then one [B, in] @ [in, out] matmul.
        self.weights_t = [
            np.ascontiguousarray(np.asarray(params[f"layers.{i}.weight"], dtype=dtype).T) for i in range(n_layers)
        ]
        self.biases = [np.asarray(params[f"layers.{i}.bias"], dtype=dtype) for i in range(n_layers)]
        self.compiled = compiled
        self._clip = np.array([self.clip], dtype=dtype)  # the kernels' clip, rounded to dtype as np.clip does
        self.obs_dim = self.weights_t[0].shape[0]
        self.act_dim = self.weights_t[-1].shape[1]
        if self.obs_mean.shape != (self.obs_dim,) or self.log_std.shape != (self.act_dim,):
            raise ValueError(
                f"inconsistent policy parameters: obs_mean {self.obs_mean.shape}, "
                f"log_std {self.log_std.shape}, "
                f"first layer expects {self.obs_dim} inputs and the last gives {self.act_dim} outputs"
            )

    def mean(self, obs: NDArray[np.floating]) -> NDArray[np.floating]:
        """Deterministic action mu[B, A] for obs[B, D] (or [D] -> [A])."""
        x = np.asarray(obs, dtype=self.dtype)
        if x.shape[-1] != self.obs_dim:
            raise ValueError(f"obs has {x.shape[-1]} dims, the policy expects {self.obs_dim}")
        if self.compiled:
            return self._mean_compiled(x)
        # Divide (not multiply by 1/std) to round exactly as the torch policy does.
        h = np.clip((x - self.obs_mean) / self.obs_std, -self.clip, self.clip)
        last = len(self.weights_t) - 1
        for i, (w_t, b) in enumerate(zip(self.weights_t, self.biases, strict=True)):
            # einsum, not @: BLAS picks kernels (and summation orders) by batch size, so with @ a row's result
            # depends on which other rows share its batch. einsum's own loop is the same for every row, so an
            # episode's actions do not depend on how many environments its worker steps (or which worker).
            h = np.einsum("bi,io->bo", h, w_t) + b if h.ndim == 2 else np.einsum("i,io->o", h, w_t) + b
            if i < last:
                np.tanh(h, out=h)
        return h

    def _mean_compiled(self, x: NDArray[np.floating]) -> NDArray[np.floating]:
        """`mean`'s numpy path in numba kernels, bit for bit: each layer's affine map one call, tanh numpy's own
        (numba's tanh is another implementation: it differs from numpy's float32 one in the last bit for about a
        third of inputs)."""
        rows = x.reshape(1, -1) if x.ndim == 1 else x
        w_t, b = self.weights_t[0], self.biases[0]
        h = np.empty((rows.shape[0], w_t.shape[1]), dtype=self.dtype)
        scratch = np.empty(self.obs_dim, dtype=self.dtype)
        _normalised_affine(rows, self.obs_mean, self.obs_std, self._clip, w_t, b, scratch, h)
        for w_t, b in zip(self.weights_t[1:], self.biases[1:], strict=True):
            np.tanh(h, out=h)
            out = np.empty((rows.shape[0], w_t.shape[1]), dtype=self.dtype)
            _affine(h, w_t, b, out)
            h = out
        return h[0] if x.ndim == 1 else h

    def sample(self, obs: NDArray[np.floating], rng: np.random.Generator) -> PolicySample:
        """Sample a ~ N(mu(obs), diag(std)^2) for obs[B, D]; returns actions[B, A] and log_prob[B]."""
        mu = self.mean(obs)
        noise = rng.standard_normal(mu.shape).astype(self.dtype, copy=False)
        actions = mu + noise * self.std
        log_prob = -0.5 * np.sum(noise**2, axis=-1) - np.sum(self.log_std) - 0.5 * LOG_2PI * self.act_dim
        return PolicySample(actions=actions, log_prob=log_prob)
