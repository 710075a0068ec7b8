"""The Lagrange multiplier of the constrained problem max J_R s.t. J_C <= cl, updated once per batch.

Two rules, each a pure function of (state, J_C) so that tests can work them by hand:

- `gradient_ascent`: lam <- max(0, lam + lr * (J_C - cl)), projected gradient ascent on the Lagrangian
  L = J_R - lam (J_C - cl) in lam (the "Lagrangian" baselines of Ray et al. 2019 and OmniSafe);
- `pid`: the PID Lagrangian of Stooke, Achiam and Abbeel (2020), lam = max(0, K_P e + I + K_D d) with
  e = J_C - cl, the integral I <- max(0, I + K_I e) kept non-negative (no wind-up below zero), and
  d = max(0, S_t - S_{t-1}) the rise of an exponentially smoothed J_C, S_t = a S_{t-1} + (1 - a) J_C
  (the derivative damps a rising cost only, as in their Algorithm 2; it never lowers lam).

J_C and cl are in the learner's cost units per episode (`learner.learner`), so the gains are per cost unit:
with the paper's c = 0.01 per violation, e = 0.01 is one violation per episode too many.
"""

from __future__ import annotations

from typing import NamedTuple


class MultiplierState(NamedTuple):
    """Everything the rules carry from one batch to the next (all of it goes into a checkpoint).

    lam: the multiplier used for the current step; p, i, d: the PID terms that made it (p = K_P e,
    i = the integral, d = K_D times the smoothed rise; gradient ascent leaves them 0); smoothed: S_t, the
    smoothed J_C (0 before the first batch); updates: batches seen.
    """

    lam: float = 0.0
    p: float = 0.0
    i: float = 0.0
    d: float = 0.0
    smoothed: float = 0.0
    updates: int = 0

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in self._asdict().items()}

    @classmethod
    def from_dict(cls, values: dict[str, float]) -> MultiplierState:
        fields = {k: float(values[k]) for k in cls._fields if k != "updates"}
        return cls(**fields, updates=int(values["updates"]))


def gradient_ascent(
    state: MultiplierState, j_c: float, cost_limit: float, lr: float, lam_max: float = float("inf")
) -> MultiplierState:
    """One projected step of lam along J_C - cl (the dual's descent: dL/dlam = -(J_C - cl)): lam grows while the
    cost is over the limit and shrinks, down to 0, while it is under; clipped at lam_max."""
    lam = min(lam_max, max(0.0, state.lam + lr * (j_c - cost_limit)))
    return state._replace(lam=lam, updates=state.updates + 1)


def pid(
    state: MultiplierState,
    j_c: float,
    cost_limit: float,
    kp: float,
    ki: float,
    kd: float,
    smoothing: float,
    lam_max: float,
) -> MultiplierState:
    """One PID update from this batch's J_C (module docstring); lam is clipped to [0, lam_max]."""
    error = j_c - cost_limit
    integral = max(0.0, state.i + ki * error)
    previous = state.smoothed if state.updates > 0 else j_c  # no rise on the first batch
    smoothed = smoothing * previous + (1.0 - smoothing) * j_c
    derivative = kd * max(0.0, smoothed - previous)
    proportional = kp * error
    lam = min(lam_max, max(0.0, proportional + integral + derivative))
    return MultiplierState(lam, proportional, integral, derivative, smoothed, state.updates + 1)
