"""Conjugate gradient against a direct solve; Fisher-vector products against the analytic Fisher matrix."""

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from learner.networks import GaussianPolicy, gaussian_kl
from learner.trust_region import FisherVectorProduct, conjugate_gradient, get_flat, set_flat, trpo_step


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 12), seed=st.integers(0, 10_000))
def test_conjugate_gradient_matches_direct_solve(n, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n))
    h = a @ a.T + 1e-1 * np.eye(n)
    b = rng.normal(size=n)
    # In exact arithmetic CG terminates in n steps; allow 3n for rounding on ill-conditioned draws.
    x = conjugate_gradient(lambda v: h @ v, b, iters=3 * n, residual_tol=1e-24)
    np.testing.assert_allclose(h @ x, b, atol=1e-6 * max(1.0, np.abs(b).max()))


def test_conjugate_gradient_ten_iterations_on_a_well_conditioned_system():
    rng = np.random.default_rng(0)
    n = 50
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    h = q @ np.diag(np.linspace(1.0, 2.0, n)) @ q.T  # condition number 2: 10 iterations reach ~1e-8
    b = rng.normal(size=n)
    x = conjugate_gradient(lambda v: h @ v, b, iters=10)
    np.testing.assert_allclose(x, np.linalg.solve(h, b), rtol=1e-5, atol=1e-6)


def _tiny_policy() -> tuple[GaussianPolicy, torch.Tensor]:
    torch.manual_seed(0)
    policy = GaussianPolicy(obs_dim=2, act_dim=2, hidden=(3,), init_log_std=0.0, obs_clip=10.0)
    with torch.no_grad():
        policy.log_std.copy_(torch.tensor([-0.3, 0.4]))  # sigma^2 = exp(-0.6), exp(0.8)
        policy.layers[-1].weight.normal_()
    obs = torch.randn(5, 2)
    return policy, obs


def test_fisher_vector_product_matches_analytic_fisher():
    """F = [[mean_i J_i^T diag(1/sigma^2) J_i, 0], [0, 2 I]] for mean parameters and log-std."""
    policy, obs = _tiny_policy()
    params = policy.policy_parameters()
    x = policy.norm(obs)
    with torch.no_grad():
        mean_old = policy.mean_from_normalized(x)
        log_std_old = policy.log_std.clone()

    fvp = FisherVectorProduct(
        lambda: gaussian_kl(mean_old, log_std_old, policy.mean_from_normalized(x), policy.log_std),
        params,
        0.0,
    )
    n_params = get_flat(params).numel()
    fvp_matrix = np.stack([fvp(np.eye(n_params)[k]) for k in range(n_params)], axis=1)

    # Analytic: Jacobian of the mean [B, A, P_mean] by autograd, then J^T diag(1/sigma^2) J averaged over B.
    theta = get_flat(params)
    n_mean = n_params - 2

    jac = torch.autograd.functional.jacobian(lambda p: _functional_mean(policy, x, p), theta[:n_mean]).double()
    set_flat(params, theta)
    inv_var = torch.exp(-2 * log_std_old).double()
    f_mean = torch.einsum("bap,a,baq->pq", jac, inv_var, jac) / obs.shape[0]
    analytic = np.zeros((n_params, n_params))
    analytic[:n_mean, :n_mean] = f_mean.numpy()
    analytic[n_mean:, n_mean:] = 2.0 * np.eye(2)  # d^2 KL / d log_std^2 = 2 per action dimension
    np.testing.assert_allclose(fvp_matrix, analytic, rtol=1e-4, atol=1e-5)


def _functional_mean(policy: GaussianPolicy, x: torch.Tensor, flat_mean: torch.Tensor) -> torch.Tensor:
    """The policy mean as a pure function of its flat mean-network parameters (for the autograd Jacobian)."""
    out, offset = x, 0
    layers = list(policy.layers)
    for i, layer in enumerate(layers):
        w_n, b_n = layer.weight.numel(), layer.bias.numel()
        w = flat_mean[offset : offset + w_n].view_as(layer.weight)
        b = flat_mean[offset + w_n : offset + w_n + b_n]
        offset += w_n + b_n
        out = out @ w.T + b
        if i < len(layers) - 1:
            out = torch.tanh(out)
    return out


def test_fisher_vector_product_adds_damping():
    policy, obs = _tiny_policy()
    params = policy.policy_parameters()
    x = policy.norm(obs)
    with torch.no_grad():
        mean_old, log_std_old = policy.mean_from_normalized(x), policy.log_std.clone()

    def kl() -> torch.Tensor:
        return gaussian_kl(mean_old, log_std_old, policy.mean_from_normalized(x), policy.log_std)

    v = np.random.default_rng(0).normal(size=get_flat(params).numel())
    plain, damped = FisherVectorProduct(kl, params, 0.0)(v), FisherVectorProduct(kl, params, 0.1)(v)
    np.testing.assert_allclose(damped - plain, 0.1 * v, rtol=1e-5, atol=1e-6)


def test_trpo_step_sits_on_the_trust_region_boundary():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(4, 4))
    h = a @ a.T + np.eye(4)
    g = rng.normal(size=4)
    x = trpo_step(g, h, delta=0.02, cg_iters=10)
    # x = sqrt(2 delta / g^T H^-1 g) H^-1 g  =>  1/2 x^T H x = delta exactly
    assert abs(0.5 * x @ h @ x - 0.02) < 1e-12
    np.testing.assert_allclose(x / np.linalg.norm(x), np.linalg.solve(h, g) / np.linalg.norm(np.linalg.solve(h, g)))
