"""The on-policy learner: one `update(batch)` = normaliser update, GAE, a TRPO or CPO policy step, value fits.

Order per update (the authors' order): advantages from the current value networks, the policy step, then the
reward and cost value fits on this batch's returns.

Units of the cost constraint (paper Eq. 3, Appendix B). J_C is the mean episode cost over *all* episodes of
the batch (summed plainly or discounted, `cost_estimate`), compared with the per-episode `cost_limit`, so
c = J_C - limit is in cost per episode. The cost surrogate L_C = mean_t[ratio_t A^C_t] is a per-step mean; the
first-order change of an episode's cost is sum_t ratio_t A^C_t ~= H * L_C, with H the mean episode length
(undiscounted) or the discounted horizon (1 - gamma_c^L) / (1 - gamma_c) (discounted; uniform weights stand in
for gamma_c^t). We multiply L_C by that H, so b and c share the unit "cost per episode".
We deliberately differ from the authors' code, which estimated J_C from the first trajectory of the batch only
and divided it by 13 (the number of keys in its trajectory record, not a horizon).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, NamedTuple

import numpy as np
import torch
from numpy.typing import NDArray

from learner.algorithms import Direction, Trial, make_algorithm
from learner.batch import Batch
from learner.bc import BCResult, behaviour_clone
from learner.calibration import prediction_calibration
from learner.config import BCConfig, LearnerConfig
from learner.cpo import CpoCase
from learner.gae import bootstrap_next_values, gae
from learner.lagrangian import MultiplierState
from learner.networks import (
    ValueNet,
    gaussian_kl,
    gaussian_log_prob,
    linears,
    preserve_first_layer,
)
from learner.state import LearnerState
from learner.trust_region import FisherVectorProduct, conjugate_gradient, flat_grad, get_flat, set_flat


class UpdateMetrics(NamedTuple):
    """What one update did, as plain data. Surrogate changes are per step; cost-surrogate changes and j_c are
    per episode (cost units, see the module docstring). NaN marks a quantity the algorithm does not have."""

    iteration: int
    kl: float
    surrogate_expected: float
    surrogate_improvement: float
    cost_surrogate_predicted: float
    cost_surrogate_actual: float
    cpo_case: CpoCase | None
    lam: float
    nu: float
    line_search_steps: int
    line_search_accepted: bool
    cost_gradient_scale: float
    prediction_calibration: float
    j_c: float
    j_c_change: float
    j_c_se: float
    cost_target: float
    constraint_value: float
    lagrange_lambda: float
    lagrange_p: float
    lagrange_i: float
    lagrange_d: float
    value_loss_before: float
    value_loss_after: float
    cost_value_loss_before: float
    cost_value_loss_after: float
    mean_episode_return: float
    mean_episode_cost: float
    policy_std: float
    time_policy_step: float
    time_value_fit: float
    time_cost_value_fit: float
    time_total: float

    def to_log_dict(self) -> dict[str, float | int | str]:
        """Namespaced scalars for the logger (`learner/kl`, `cpo/case`, `time/policy_step`, ...)."""
        out: dict[str, float | int | str] = {}
        for name, value in self._asdict().items():
            if name == "cpo_case":
                out["cpo/case"] = value.value if value is not None else "none"
                out["cpo/achiam_case"] = value.achiam_case if value is not None else -1
            elif name in (
                "lam",
                "nu",
                "j_c",
                "j_c_change",
                "j_c_se",
                "cost_target",
                "constraint_value",
                "cost_surrogate_predicted",
                "cost_surrogate_actual",
                "cost_gradient_scale",
                "prediction_calibration",
            ):
                out[f"cpo/{name}"] = value
            elif name.startswith("lagrange_"):
                out[f"lagrangian/{name.removeprefix('lagrange_')}"] = value
            elif name.startswith("time_"):
                out[f"time/{name[5:]}"] = value
            else:
                out[f"learner/{name}"] = value if not isinstance(value, bool) else int(value)
        return out


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Use n intra-op threads inside the block (n = 0: leave the process setting), restoring it after."""
    if n <= 0:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


class _Advantages(NamedTuple):
    """advantages[T] (GAE) and targets[T] (bootstrapped discounted returns, the value-fit targets)."""

    advantages: NDArray[np.float64]
    targets: NDArray[np.float64]


class Learner:
    """The update: TRPO, TRPO-RP or CPO on a batch, over a `LearnerState` (the networks, their optimisers, the
    RNG and the iteration), which is all a resume needs."""

    def __init__(self, obs_dim: int, act_dim: int, config: LearnerConfig, seed: int) -> None:
        self.config = config
        self.algorithm = make_algorithm(config)
        self.state = LearnerState.initial(obs_dim, act_dim, config, seed)

    # The state's parts, read by the update.
    obs_dim = property(lambda self: self.state.obs_dim)
    act_dim = property(lambda self: self.state.act_dim)
    seed = property(lambda self: self.state.seed)
    policy = property(lambda self: self.state.policy)
    value = property(lambda self: self.state.value)
    cost_value = property(lambda self: self.state.cost_value)
    value_opt = property(lambda self: self.state.value_opt)
    cost_value_opt = property(lambda self: self.state.cost_value_opt)
    generator = property(lambda self: self.state.generator)

    @property
    def iteration(self) -> int:
        return self.state.iteration

    @iteration.setter
    def iteration(self, value: int) -> None:
        self.state.iteration = value

    # ------------------------------------------------------------------ public API

    def numpy_params(self) -> dict[str, NDArray[np.float32]]:
        """The policy for rollout workers (`learner.networks.NumpyPolicy`)."""
        return self.policy.numpy_params()

    def policy_metadata(self) -> dict[str, Any]:
        """JSON-able description of the policy, for `policy_io.policy_to_bytes`."""
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "hidden": list(self.policy.hidden),
            "activation": self.policy.activation,
            "algorithm": self.config.algorithm,
            "iteration": self.iteration,
        }

    def behaviour_clone(self, obs: NDArray[np.floating], actions: NDArray[np.floating], config: BCConfig) -> BCResult:
        """Pre-train the policy on demonstrations (see `learner.bc.behaviour_clone`).

        One thread: minibatches of 32 gain nothing from more, and on a busy machine OpenMP's barriers between
        tiny ops make it many times slower with two (`docs/learner_threads.md`).
        """
        with torch_threads(1):
            return behaviour_clone(self.policy, obs, actions, config, self.generator)

    def update(self, batch: Batch) -> UpdateMetrics:
        """One iteration of TRPO / TRPO-RP / CPO on an on-policy batch collected with `numpy_params()`."""
        batch.validate(self.obs_dim, self.act_dim)
        with torch_threads(self.config.num_threads):
            return self._update(batch)

    # ------------------------------------------------------------------ the update

    def _update(self, batch: Batch) -> UpdateMetrics:
        cfg = self.config
        t_start = time.perf_counter()
        use_cost = self.algorithm.uses_cost
        self._update_normalizer(batch.obs)
        with torch.no_grad():
            x = self.policy.norm(torch.from_numpy(batch.obs))
            x_last = self.policy.norm(torch.from_numpy(batch.last_obs))
        actions = torch.from_numpy(batch.actions)
        ends = batch.episode_ends

        rewards = self.algorithm.rewards(batch.rewards, batch.costs)
        reward = self._advantages(self.value, x, x_last, batch, rewards, ends, cfg.gamma, cfg.gae_lambda)
        # Whitening the reward advantages changes only the step's scale, which the trust region fixes anyway.
        adv = reward.advantages - reward.advantages.mean()
        adv = adv / (adv.std() + 1e-8)

        episode_cost = np.bincount(batch.episode_index, weights=batch.costs, minlength=batch.num_episodes)
        episode_return = np.bincount(batch.episode_index, weights=batch.rewards, minlength=batch.num_episodes)
        j_c, j_c_se, horizon = self._cost_estimate(batch)
        cost_target = cfg.cost_target_at(j_c_se)
        constraint_value = j_c - cost_target  # c of the CPO subproblem, cost per episode
        j_c_change = j_c - self.state.last_j_c  # the previous step's realized change (NaN at the first)
        self.state.last_j_c = j_c
        calibration = self._calibration(j_c_change)
        # The Lagrangian learners set this step's multiplier from this batch's J_C; the others keep it.
        self.state.multiplier = self.algorithm.observe(self.state.multiplier, j_c, cost_target)
        multiplier = self.state.multiplier

        cost: _Advantages | None = None
        cost_adv = np.zeros_like(adv)
        if use_cost:
            cost = self._advantages(
                self.cost_value, x, x_last, batch, batch.costs, ends, cfg.cost_gamma, cfg.cost_gae_lambda
            )
            # Centring removes a baseline (no bias in expectation); whitening would rescale the cost units.
            cost_adv = cost.advantages - cost.advantages.mean()
            if cfg.cost_adv_whiten:
                cost_adv = cost_adv / (cost_adv.std() + 1e-8)

        step_adv = self.algorithm.advantages(adv, cost_adv, multiplier)
        t_policy = time.perf_counter()
        step = self._policy_step(
            x, actions, step_adv, cost_adv * horizon, constraint_value, batch.episode_index, calibration
        )
        t_policy = time.perf_counter() - t_policy
        # This step's forecast before calibration, to be scored against the next batch's J_C.
        self.state.last_cost_predicted = step["cost_surrogate_predicted"] / calibration

        t_value = time.perf_counter()
        v_before, v_after = self._fit_value(self.value, self.value_opt, x, reward.targets)
        t_value = time.perf_counter() - t_value
        cv_before = cv_after = t_cost_value = float("nan")
        if cost is not None:
            t_cost_value = time.perf_counter()
            cv_before, cv_after = self._fit_value(self.cost_value, self.cost_value_opt, x, cost.targets)
            t_cost_value = time.perf_counter() - t_cost_value

        self.iteration += 1
        logged = self._logged_multiplier(multiplier)
        return UpdateMetrics(
            iteration=self.iteration,
            **step,
            j_c=j_c,
            j_c_change=j_c_change,
            j_c_se=j_c_se,
            cost_target=cost_target,
            constraint_value=constraint_value,
            lagrange_lambda=logged.lam,
            lagrange_p=logged.p,
            lagrange_i=logged.i,
            lagrange_d=logged.d,
            value_loss_before=v_before,
            value_loss_after=v_after,
            cost_value_loss_before=cv_before,
            cost_value_loss_after=cv_after,
            mean_episode_return=float(episode_return.mean()),
            mean_episode_cost=float(episode_cost.mean()),
            policy_std=float(torch.exp(self.policy.log_std.detach()).mean()),
            time_policy_step=t_policy,
            time_value_fit=t_value,
            time_cost_value_fit=t_cost_value,
            time_total=time.perf_counter() - t_start,
        )

    def _calibration(self, j_c_change: float) -> float:
        """The factor for this step's predicted change of J_C (`learner.calibration`), after pairing the previous
        step's forecast with its outcome, `j_c_change`; 1 while `cost_prediction_window` is 0."""
        cfg, state = self.config, self.state
        if cfg.cost_prediction_window <= 0:
            return 1.0
        predicted = state.last_cost_predicted
        if np.isfinite(predicted) and predicted != 0 and np.isfinite(j_c_change):
            state.prediction_pairs = [*state.prediction_pairs, (predicted, j_c_change)][-cfg.cost_prediction_window :]
        return prediction_calibration(state.prediction_pairs, cfg.cost_prediction_window, cfg.cost_prediction_min_scale)

    def _logged_multiplier(self, m: MultiplierState) -> MultiplierState:
        """The multiplier as the metrics show it: NaN where the algorithm has no such term."""
        nan = float("nan")
        if self.config.algorithm == "trpo_pid":
            return m
        if self.config.algorithm == "trpo_lag":
            return m._replace(p=nan, i=nan, d=nan)
        return m._replace(lam=nan, p=nan, i=nan, d=nan)

    def _update_normalizer(self, obs: NDArray[np.float32]) -> None:
        """Fold the batch into the observation statistics before the update (frozen during it), compensating
        every network's first layer so that none of their outputs change."""
        norm = self.policy.norm
        old_mean, old_std = norm.mean.clone(), norm.std.clone()
        norm.update(obs)
        for net in (self.policy, self.value, self.cost_value):
            preserve_first_layer(linears(net.layers)[0], old_mean, old_std, norm.mean, norm.std)

    def _cost_estimate(self, batch: Batch) -> tuple[float, float, float]:
        """(J_C, SE, H): mean episode cost over all episodes, its standard error (the episode costs' sample
        standard deviation / sqrt(episodes); NaN for one episode), and the horizon that scales the per-step cost
        surrogate into per-episode units (module docstring)."""
        cfg = self.config
        lengths = batch.episode_lengths.astype(np.float64)
        weights: NDArray[np.float64]
        if cfg.cost_estimate == "undiscounted":
            weights = np.ones(batch.num_steps)
            horizon = float(lengths.mean())
        else:
            starts = np.repeat(np.cumsum(batch.episode_lengths) - batch.episode_lengths, batch.episode_lengths)
            weights = np.power(cfg.cost_gamma, (np.arange(batch.num_steps) - starts).astype(np.float64))
            g = cfg.cost_gamma
            horizon = float(np.mean((1 - g**lengths) / (1 - g))) if g < 1 else float(lengths.mean())
        per_episode = np.bincount(batch.episode_index, weights=batch.costs * weights, minlength=batch.num_episodes)
        n = len(per_episode)
        se = float(per_episode.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
        return float(per_episode.mean()), se, horizon

    @torch.no_grad()
    def _advantages(
        self,
        net: ValueNet,
        x: torch.Tensor,
        x_last: torch.Tensor,
        batch: Batch,
        rewards: NDArray[np.float64],
        ends: NDArray[np.bool_],
        gamma: float,
        lam: float,
    ) -> _Advantages:
        values = net(x).double().numpy()
        next_values = bootstrap_next_values(
            values, batch.episode_lengths, net(x_last).double().numpy(), batch.terminated
        )
        advantages, _ = gae(rewards, values, next_values, ends, gamma, lam)
        # Value targets are bootstrapped Monte-Carlo returns (lam = 1), as the authors' baselines fit returns.
        _, targets = gae(rewards, values, next_values, ends, gamma, 1.0)
        return _Advantages(advantages, targets)

    def _policy_step(
        self,
        x: torch.Tensor,
        actions: torch.Tensor,
        adv_np: NDArray[np.float64],
        cost_adv_np: NDArray[np.float64],
        constraint_value: float,
        episode_index: NDArray[np.int64],
        calibration: float = 1.0,
    ) -> dict[str, Any]:
        """The algorithm's step (TRPO: Eq. 2, CPO: Eq. 3) with a backtracking line search; returns metric fields.

        x[T, D] normalised observations, actions[T, A], adv[T] whitened reward advantages, cost_adv[T] centred
        cost advantages already multiplied by the horizon H (so mean(ratio * cost_adv) is per episode);
        calibration the factor of the predicted change of J_C (`learner.calibration`).
        """
        cfg = self.config
        policy = self.policy
        params = policy.policy_parameters()
        adv = torch.from_numpy(adv_np).float()
        cost_adv = torch.from_numpy(cost_adv_np).float()
        use_cost = self.algorithm.uses_cost
        with torch.no_grad():
            mean_old = policy.mean_from_normalized(x)
            log_std_old = policy.log_std.detach().clone()
            logp_old = gaussian_log_prob(mean_old, log_std_old, actions)

        def surrogates() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            mean = policy.mean_from_normalized(x)
            ratio = torch.exp(gaussian_log_prob(mean, policy.log_std, actions) - logp_old)
            kl = gaussian_kl(mean_old, log_std_old, mean, policy.log_std)
            return (ratio * adv).mean(), (ratio * cost_adv).mean(), kl

        surr, cost_surr, _ = surrogates()
        g = flat_grad(surr, params, retain_graph=use_cost).double().numpy()
        b = flat_grad(cost_surr, params).double().numpy() if use_cost else np.zeros_like(g)
        surr_old, cost_surr_old = float(surr.detach()), float(cost_surr.detach())

        # The Fisher only sets the step's metric, so a random subsample estimates it well and costs much less.
        n = x.shape[0]
        n_sub = max(1, round(cfg.fvp_subsample * n))
        sub = torch.randperm(n, generator=self.generator)[:n_sub] if n_sub < n else slice(None)
        x_sub, mean_old_sub = x[sub], mean_old[sub]
        fvp = FisherVectorProduct(
            lambda: gaussian_kl(mean_old_sub, log_std_old, policy.mean_from_normalized(x_sub), policy.log_std),
            params,
            cfg.cg_damping,
        )
        scale = float("nan")
        if use_cost and cfg.cost_gradient_folds >= 2 and float(b @ b) > 0:
            folds = episode_index % cfg.cost_gradient_folds  # whole episodes: folds are independent samples
            scale = self._cost_gradient_scale(x, actions, logp_old, cost_adv, folds, b, fvp)
        b_step = b if np.isnan(scale) else scale * b
        if calibration != 1.0:
            b_step = calibration * b_step  # the gradient the step plans with: its forecasts come out calibrated
        direction: Direction = self.algorithm.direction(g, b_step, constraint_value, fvp)
        full_step = direction.step

        theta_old = get_flat(params)
        step_t = torch.from_numpy(full_step).to(theta_old.dtype)
        expected_full, cost_pred_full = float(g @ full_step), float(b_step @ full_step)
        cost_linear_full = float(b @ full_step) if use_cost else float("nan")
        accepted, n_steps = False, 0
        kl = improvement = cost_change = 0.0
        frac = 1.0
        for k in range(cfg.line_search_steps):
            frac = cfg.line_search_decay**k
            n_steps = k + 1
            set_flat(params, theta_old + frac * step_t)
            with torch.no_grad():
                surr_new, cost_surr_new, kl_new = surrogates()
            kl, improvement = float(kl_new), float(surr_new) - surr_old
            cost_change = float(cost_surr_new) - cost_surr_old
            trial = Trial(
                kl, improvement, cost_change, frac * cost_pred_full, frac * expected_full, frac * cost_linear_full
            )
            if self.algorithm.accept(trial, constraint_value, direction):
                accepted = True
                break
        if not accepted:  # keep the old policy, as TRPO and Achiam's CPO do when no step is acceptable
            set_flat(params, theta_old)
            kl = improvement = cost_change = 0.0
        return {
            "kl": kl,
            "surrogate_expected": frac * expected_full if accepted else 0.0,
            "surrogate_improvement": improvement,
            "cost_surrogate_predicted": frac * cost_pred_full if accepted and use_cost else float("nan"),
            "cost_surrogate_actual": cost_change if use_cost else float("nan"),
            "cpo_case": direction.case,
            "lam": direction.lam,
            "nu": direction.nu,
            "line_search_steps": n_steps,
            "line_search_accepted": accepted,
            "cost_gradient_scale": scale,
            "prediction_calibration": calibration if use_cost else float("nan"),
        }

    def _cost_gradient_scale(
        self,
        x: torch.Tensor,
        actions: torch.Tensor,
        logp_old: torch.Tensor,
        cost_adv: torch.Tensor,
        folds: NDArray[np.int64],
        b: NDArray[np.float64],
        fvp: FisherVectorProduct,
    ) -> float:
        """The share of s = b^T H^-1 b that is signal, from K folds of whole episodes: for fold gradients b_k,
        E[b_i^T H^-1 b_j] (i != j) is the true gradient's s, while the batch's own s also holds the noise's trace
        (every fold's noise is independent of the others'). So a step along H^-1 b changes the true J_C by this
        share of what b predicts; clipped to [cost_gradient_min_scale, 1]."""
        cfg = self.config
        policy = self.policy
        params = policy.policy_parameters()
        solved = []
        grads = []
        for k in range(cfg.cost_gradient_folds):
            idx = torch.from_numpy(np.flatnonzero(folds == k))
            if len(idx) == 0:
                return float("nan")
            mean = policy.mean_from_normalized(x[idx])
            ratio = torch.exp(gaussian_log_prob(mean, policy.log_std, actions[idx]) - logp_old[idx])
            b_k = flat_grad((ratio * cost_adv[idx]).mean(), params).double().numpy()
            grads.append(b_k)
            solved.append(conjugate_gradient(fvp, b_k, cfg.cg_iters))
        k_folds = len(grads)
        cross = [float(grads[i] @ solved[j]) for i in range(k_folds) for j in range(k_folds) if i != j]
        s_hat = float(b @ conjugate_gradient(fvp, b, cfg.cg_iters))
        if not s_hat > 0:
            return float("nan")
        return float(np.clip(np.mean(cross) / s_hat, cfg.cost_gradient_min_scale, 1.0))

    def _fit_value(
        self, net: ValueNet, opt: torch.optim.Optimizer, x: torch.Tensor, targets_np: NDArray[np.float64]
    ) -> tuple[float, float]:
        """Minibatch Adam regression of V(x) on targets[T]; returns the MSE (return units^2) before, after."""
        cfg = self.config
        targets = torch.from_numpy(targets_np).float()
        net.set_target_stats(float(targets.mean()), float(targets.std()) if targets.numel() > 1 else 1.0)
        y = (targets - net.target_mean) / net.target_std
        scale = float(net.target_std) ** 2
        with torch.no_grad():
            before = float(((net.normalized(x) - y) ** 2).mean()) * scale
        n = x.shape[0]
        for _ in range(cfg.value_epochs):
            perm = torch.randperm(n, generator=self.generator)
            for start in range(0, n, cfg.value_minibatch):
                idx = perm[start : start + cfg.value_minibatch]
                loss = ((net.normalized(x[idx]) - y[idx]) ** 2).mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
        with torch.no_grad():
            after = float(((net.normalized(x) - y) ** 2).mean()) * scale
        return before, after

    # ------------------------------------------------------------------ exact resume

    def state_dict(self) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
        """(arrays, metadata) for an exact resume (`LearnerState.to_arrays`)."""
        return self.state.to_arrays()

    def load_state_dict(self, arrays: dict[str, NDArray[Any]], metadata: dict[str, Any]) -> None:
        """Restore a `state_dict()`; raises ValueError if it belongs to a learner of another shape."""
        self.state.load_arrays(arrays, metadata)
