"""Trust-region machinery shared by TRPO and CPO: flat parameters, conjugate gradient, Fisher-vector products.

The linear algebra runs in float64 numpy on flat parameter vectors (a few thousand numbers for the paper's
policy); only the Fisher-vector product itself touches the torch graph.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch
from numpy.typing import NDArray

Vector = NDArray[np.float64]
MatVec = Callable[[Vector], Vector]


def flat_grad(
    output: torch.Tensor,
    params: Sequence[torch.Tensor],
    retain_graph: bool | None = None,
    create_graph: bool = False,
) -> torch.Tensor:
    """d output / d params, concatenated into one flat vector [P] (retain_graph defaults to create_graph)."""
    grads = torch.autograd.grad(output, list(params), retain_graph=retain_graph, create_graph=create_graph)
    return torch.cat([g.reshape(-1) for g in grads])


def get_flat(params: Sequence[torch.Tensor]) -> torch.Tensor:
    """Parameters concatenated into a detached flat vector [P]."""
    return torch.cat([p.detach().reshape(-1) for p in params])


@torch.no_grad()
def set_flat(params: Sequence[torch.Tensor], flat: torch.Tensor) -> None:
    """Write a flat vector [P] back into the parameters, in the order of `get_flat`."""
    offset = 0
    for p in params:
        n = p.numel()
        p.copy_(flat[offset : offset + n].view_as(p))
        offset += n
    assert offset == flat.numel(), "flat vector length does not match the parameters"


def conjugate_gradient(matvec: MatVec, b: Vector, iters: int, residual_tol: float = 1e-10) -> Vector:
    """Approximately solve H x = b for SPD H given only x -> H x (Nocedal & Wright Alg. 5.2).

    Shapes: b[P] -> x[P]. Stops after `iters` products or when |r|^2 < residual_tol.
    """
    x = np.zeros_like(b, dtype=np.float64)
    r = np.array(b, dtype=np.float64)
    p = r.copy()
    rr = float(r @ r)
    for _ in range(iters):
        if rr < residual_tol:
            break
        hp = matvec(p)
        alpha = rr / float(p @ hp)
        x += alpha * p
        r -= alpha * hp
        rr_new = float(r @ r)
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def as_solver(hvp_or_matrix: MatVec | NDArray[np.floating], cg_iters: int) -> tuple[MatVec, MatVec]:
    """(matvec, solve) for an explicit SPD matrix [P, P] (exact solve) or a product function (CG)."""
    if isinstance(hvp_or_matrix, np.ndarray):
        h = np.asarray(hvp_or_matrix, dtype=np.float64)
        if h.ndim != 2 or h.shape[0] != h.shape[1]:
            raise ValueError(f"H must be a square matrix, got shape {h.shape}")
        return (lambda v: h @ v), (lambda v: np.asarray(np.linalg.solve(h, v), dtype=np.float64))
    matvec = hvp_or_matrix
    return matvec, (lambda v: conjugate_gradient(matvec, v, cg_iters))


class FisherVectorProduct:
    """v -> (F + damping I) v, F the Fisher of the policy at theta_old on (a subsample of) the batch.

    F is the Hessian of mean KL(pi_old || pi_theta) at theta = theta_old; the first derivative graph is built
    once here and each product is one more backward pass through it (Schulman 2015, Appendix C.1). For a
    diagonal Gaussian this equals the Gauss-Newton form: J^T diag(1/sigma^2) J for the mean parameters and
    2 per action dimension for the log-std.
    """

    def __init__(
        self,
        kl_fn: Callable[[], torch.Tensor],
        params: Sequence[torch.Tensor],
        damping: float,
    ) -> None:
        self.params = list(params)
        self.damping = damping
        self.kl_grad = flat_grad(kl_fn(), self.params, create_graph=True)
        self.calls = 0

    def __call__(self, v: Vector) -> Vector:
        self.calls += 1
        v_t = torch.as_tensor(v, dtype=self.kl_grad.dtype)
        hv = flat_grad(self.kl_grad @ v_t, self.params, retain_graph=True)
        return hv.double().numpy() + self.damping * np.asarray(v, dtype=np.float64)


def trpo_step(g: Vector, hvp_or_matrix: MatVec | NDArray[np.floating], delta: float, cg_iters: int) -> Vector:
    """The natural-gradient step of TRPO: x = sqrt(2 delta / g^T H^-1 g) H^-1 g (Schulman 2015, Appendix C).

    It maximises g^T x subject to 1/2 x^T H x <= delta. Shapes: g[P] -> x[P]; a zero gradient gives x = 0.
    """
    _, solve = as_solver(hvp_or_matrix, cg_iters)
    v = solve(np.asarray(g, dtype=np.float64))
    q = float(g @ v)
    if not q > 0:
        return np.zeros_like(v)
    return np.sqrt(2.0 * delta / q) * v
