"""Typed, frozen, validated settings of the learner (TRPO, TRPO-RP, CPO) and of behaviour cloning.

Defaults are the paper's (Section 4 "Experimental setup", Appendix B) or, where the paper is silent, the
authors' code and the CPO/TRPO reference implementations; the few speed-motivated choices say so in their
description.
The seed is not here: it belongs to the run and is passed to `Learner(..., seed=...)`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from shield.config import Frozen

Algorithm = Literal["cpo", "trpo", "trpo_rp", "trpo_lag", "trpo_pid"]


class LearnerConfig(Frozen):
    """The on-policy learner: networks, advantage estimation, trust-region step and value fits."""

    algorithm: Algorithm = Field(
        "cpo",
        description=(
            "cpo (Achiam 2017), trpo (Schulman 2015, ignores cost), trpo_rp (TRPO on r - k*c), trpo_lag (TRPO "
            "on the Lagrangian, lambda by gradient ascent) or trpo_pid (TRPO with Stooke 2020's PID Lagrangian)"
        ),
    )
    gamma: float = Field(0.995, gt=0, le=1, description="reward discount factor (paper: 0.995)")
    cost_gamma: float = Field(0.995, gt=0, le=1, description="cost discount factor gamma_c (paper: 0.995)")
    gae_lambda: float = Field(0.97, ge=0, le=1, description="GAE lambda for reward advantages (paper: 0.97)")
    cost_gae_lambda: float = Field(0.97, ge=0, le=1, description="GAE lambda for cost advantages (paper: 0.97)")
    # The authors' experiment configs say 0.002, but the runs behind the published logs used 0.01
    # (see /work/shared/reference/README.md, "KL step 0.01").
    kl_delta: float = Field(0.01, gt=0, description="trust-region size delta: mean KL(old || new) <= delta")
    cg_iters: int = Field(10, ge=1, description="conjugate-gradient iterations per solve (paper code: 10)")
    cg_damping: float = Field(1e-4, ge=0, description="damping added to Fisher-vector products (paper code: 1e-4)")
    line_search_steps: int = Field(
        15, ge=1, description="maximum backtracking steps of the line search (rllab/Achiam CPO: 15)"
    )
    line_search_decay: float = Field(
        0.8, gt=0, lt=1, description="step shrink factor per backtracking step (rllab/Achiam CPO: 0.8)"
    )
    line_search_cost_tol: float = Field(
        0.1,
        ge=0,
        description=(
            "CPO line search: the actual cost-surrogate change may exceed the linearised bound by this "
            "fraction of the predicted change"
        ),
    )
    cost_limit: float = Field(
        0.25, ge=0, description="per-episode cost limit, in cost units (paper Appendix B: 0.25 = 25 x c=0.01)"
    )
    cost_limit_margin: float = Field(
        0.0,
        ge=0,
        lt=1,
        description=(
            "cpo, trpo_lag, trpo_pid: aim at cost_limit x (1 - margin), so that a batch's noise around the aim "
            "seldom crosses the limit itself (0: the paper's CPO)"
        ),
    )
    cost_limit_margin_sigmas: float = Field(
        0.0,
        ge=0,
        description=(
            "cpo, trpo_lag, trpo_pid: a margin sized from the batch's own noise: aim at cost_limit - max(cost_limit "
            "x cost_limit_margin, sigmas x SE), SE the standard error of the batch's J_C (its episode costs' "
            "standard deviation / sqrt(episodes)), so that a batch at the aim reads over the limit with the normal "
            "tail's chance of sigmas (1.645: 5 %); 0: off. Measured worse at r = 0.05, cl = 0.02: the batches "
            "over the limit are those with a few long excursions, whose SE then sets the aim below 0 "
            "(docs/learning.md, 'A margin sized from the batch's noise')"
        ),
    )
    cost_gradient_folds: int = Field(
        0,
        ge=0,
        description=(
            "cpo, trpo_lag, trpo_pid: split the batch's episodes into this many folds and shrink the cost "
            "gradient b by the share of b^T H^-1 b that independent folds confirm (their cross products), so that "
            "the predicted change of J_C is not the batch's own noise; 0 or 1: off (the paper's CPO)"
        ),
    )
    cost_gradient_min_scale: float = Field(
        0.01, gt=0, le=1, description="lower clip of that shrinkage factor (cost_gradient_folds >= 2)"
    )
    cost_prediction_window: int = Field(
        0,
        ge=0,
        description=(
            "cpo, trpo_lag, trpo_pid: calibrate the predicted change of J_C by the median of realized / predicted "
            "over this many previous steps (the realized change is the next batch's J_C minus this one's), "
            "clipped to [cost_prediction_min_scale, 1], once 5 steps are known; CPO then plans its step with the "
            "calibrated prediction (a step predicted to cut J_C by 1 that cuts it by 0.3 asks for 3.3 next time); "
            "0: off, the prediction as the gradient gives it (the paper's CPO)"
        ),
    )
    cost_prediction_min_scale: float = Field(
        0.05, gt=0, le=1, description="lower clip of that calibration (cost_prediction_window >= 1)"
    )
    recovery_kl_delta: float | None = Field(
        None,
        gt=0,
        description=(
            "cpo: the trust region of an infeasible-recovery step (no policy within kl_delta is predicted safe, so "
            "the step descends the cost alone); None: kl_delta, as the paper's CPO. 0.04 (twice the step; preset "
            "cpo_binding) brought the honest cost step under a binding limit 14 iterations sooner; with the paper's "
            "cost step it cut violations by only 12 % (docs/learning.md)"
        ),
    )
    recovery_cost_fraction: float = Field(
        1.0,
        gt=0,
        le=1,
        description=(
            "cpo: how much of the largest fall of the linearised cost an infeasible recovery must make; 1 (the "
            "paper's CPO): all of it, the pure cost step; kappa < 1: the most reward among the steps whose "
            "linearised cost falls by kappa times the pure step's, so the recovery also learns the task "
            "(docs/learning.md, 'A recovery that also learns')"
        ),
    )
    line_search_max_ratio: float = Field(
        0.0,
        ge=0,
        description=(
            "cpo, trpo_lag, trpo_pid: refuse a line-search point whose reward or cost surrogate moved more than "
            "this many times its first-order change (exploding importance ratios); 0: off (the paper's CPO)"
        ),
    )
    cost_estimate: Literal["undiscounted", "discounted"] = Field(
        "undiscounted",
        description=(
            "J_C as the batch's mean episode cost summed plainly (the unit of the paper's logs and cost "
            "limits) or discounted by cost_gamma (Eq. 3 read literally)"
        ),
    )
    cost_adv_whiten: bool = Field(
        False,
        description=(
            "divide centred cost advantages by their std (changes the units of the linearised constraint; "
            "ablation only)"
        ),
    )
    reward_penalty: float = Field(1.0, ge=0, description="trpo_rp only: multiplier k of the penalised reward r - k*c")
    lambda_init: float = Field(0.0, ge=0, description="trpo_lag only: the multiplier lambda before the first batch")
    lagrangian_lr: float = Field(
        10.0,
        ge=0,
        description=(
            "trpo_lag: lambda <- max(0, lambda + lr * (J_C - cost_limit)) per batch; per cost unit, so with "
            "c = 0.01 one violation per episode over the limit adds lr/100 (docs/learning.md)"
        ),
    )
    pid_kp: float = Field(10.0, ge=0, description="trpo_pid: proportional gain K_P on e = J_C - cost_limit")
    pid_ki: float = Field(
        1.0, ge=0, description="trpo_pid: integral gain K_I; the integral I <- max(0, I + K_I e) never goes below 0"
    )
    pid_kd: float = Field(
        10.0, ge=0, description="trpo_pid: derivative gain K_D on the rise of the smoothed J_C (never lowers lambda)"
    )
    pid_smoothing: float = Field(
        0.9, ge=0, lt=1, description="trpo_pid: J_C smoothed as S <- a S + (1 - a) J_C for the derivative; a here"
    )
    lambda_max: float = Field(
        100.0, gt=0, description="trpo_lag, trpo_pid: upper clip of lambda (at 100 the step is 99 % cost descent)"
    )
    fvp_subsample: float = Field(
        0.2,
        gt=0,
        le=1,
        description=(
            "fraction of the batch used for Fisher-vector products (speed; OpenAI baselines' TRPO uses "
            "every 5th sample, i.e. 0.2; 1.0 = full batch as the authors)"
        ),
    )
    policy_hidden: tuple[int, ...] = Field(
        (32, 32), strict=False, description="policy MLP hidden sizes, tanh (paper: two layers of 32)"
    )
    value_hidden: tuple[int, ...] = Field(
        (128, 128),
        strict=False,
        description="value and cost-value MLP hidden sizes, ReLU (paper: two of 128)",
    )
    init_log_std: float = Field(
        -0.5,
        description="initial log std of the Gaussian policy (behaviour cloning overwrites it from the demos)",
    )
    obs_clip: float = Field(10.0, gt=0, description="normalised observations are clipped to [-obs_clip, obs_clip]")
    value_lr: float = Field(1e-3, gt=0, description="Adam learning rate of the value fits (paper: 0.001)")
    value_epochs: int = Field(
        2, ge=1, description="passes over the batch per value fit (authors: 2, with minibatches of 64)"
    )
    value_minibatch: int = Field(
        512,
        ge=1,
        description=(
            "value-fit minibatch size (authors: 64; 512 makes the two fits ~5x faster on CPU, 156 instead of "
            "1250 Adam steps per fit; see benchmarks/bench_learner.py)"
        ),
    )
    num_threads: int = Field(
        1,
        ge=0,
        description=(
            "torch intra-op threads while updating (0: torch's default, one per core). 1 by default: on a "
            "shared 2-core machine an update with 2 threads ran 10-20x slower than with 1, whose slowdown "
            "under load stays near its fair share of the CPU (benchmarks/bench_learner_threads.py); idle, the "
            "second thread saves little on these small networks"
        ),
    )

    @property
    def cost_target(self) -> float:
        """The J_C the constrained learners aim at without a noise margin: cost_limit x (1 - cost_limit_margin)."""
        return self.cost_limit * (1.0 - self.cost_limit_margin)

    def cost_target_at(self, j_c_se: float) -> float:
        """The J_C aimed at for a batch whose J_C has standard error `j_c_se`: cost_limit - max(cost_limit x
        cost_limit_margin, cost_limit_margin_sigmas x j_c_se); `cost_target` itself when the sigmas are 0."""
        if self.cost_limit_margin_sigmas == 0.0:
            return self.cost_target
        return self.cost_limit - max(self.cost_limit * self.cost_limit_margin, self.cost_limit_margin_sigmas * j_c_se)

    @model_validator(mode="after")
    def _check_sizes(self) -> LearnerConfig:
        for name in ("policy_hidden", "value_hidden"):
            sizes = getattr(self, name)
            if len(sizes) == 0 or any(h < 1 for h in sizes):
                raise ValueError(f"{name} must be a non-empty list of positive layer sizes, got {list(sizes)}")
        return self


class BCConfig(Frozen):
    """Behaviour cloning of the policy mean on demonstrations before RL (paper: 25 human demonstrations)."""

    enabled: bool = Field(True, description="pre-train the policy on demonstrations before RL")
    epochs: int = Field(5, ge=1, description="passes over the demonstrations (authors: 5)")
    batch_size: int = Field(32, ge=1, description="minibatch size (authors: 32)")
    lr: float = Field(1e-3, gt=0, description="Adam learning rate (paper: 0.001)")
    std_source: Literal["actions", "residuals"] = Field(
        "residuals",
        description=(
            "what sets the policy's initial std per action: 'actions', the demo actions' spread (the authors' "
            "code), or 'residuals', the spread of what the fitted mean does not explain (demo action - mu(obs)). "
            "Residuals by default: with the actions' spread (0.36 on average, 0.8 on the lift slide) the clone's "
            "sampled actions succeed in 11 % of episodes against 56 % for its mean; with the residuals' (0.03) "
            "in 51 % (docs/learning.md)"
        ),
    )
    min_std: float = Field(
        0.02,
        gt=0,
        description=(
            "lower clip of the initial per-action std (authors: 0.05, log-std >= -3). 0.02: the scripted "
            "expert's grasp survives action noise of 0.02 (87 % success) but not 0.05 (33 %), docs/learning.md"
        ),
    )
    max_std: float = Field(1.0, gt=0, description="upper clip of the initial per-action std")

    @model_validator(mode="after")
    def _std_range(self) -> BCConfig:
        if not self.min_std <= self.max_std:
            raise ValueError(f"bc.min_std must be <= bc.max_std, got {self.min_std} and {self.max_std}")
        return self
