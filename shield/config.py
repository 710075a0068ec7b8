"""Typed, frozen, validated settings of the constraint and of the shield.

Defaults are the paper's choices (Eq. 1, Appendix B); every alternative the authors' code used is an option.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Frozen(BaseModel):
    """Base of every dexsafe config: immutable, unknown keys rejected, no silent type coercion."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, validate_default=True)


class ConstraintConfig(Frozen):
    """The cylinder constraint of Eq. 1 and its cost."""

    radius: float = Field(0.05, gt=0, description="cylinder radius r in metres (paper: 0.03, 0.05, 0.10, 0.15)")
    t_min: float = Field(-0.1, description="lower axial bound on t (paper relaxes 0 to -0.1)")
    t_max: float = Field(1.1, description="upper axial bound on t (paper relaxes 1 to 1.1)")
    penalty: float = Field(0.01, ge=0, description="cost c per violated constraint per step (0, c or 2c)")
    axial: Literal["normalized", "metres"] = Field(
        "normalized",
        description="t as in Eq. 1 (divide by |x_b-x_h|^2) or as the authors' code (divide by |x_b-x_h|)",
    )
    far_end: Literal["initial_ball", "current_ball"] = Field(
        "initial_ball", description="x_b: ball at reset (paper) or ball now (authors' code)"
    )
    active: Literal["until_lift", "while_on_table", "always"] = Field(
        "until_lift",
        description=(
            "when the constraint is checked: until the ball first rises above lift_height (latched off "
            "after), while the ball is at or below lift_height (the authors' code, re-arms if dropped), or "
            "always"
        ),
    )
    lift_height: float = Field(0.04, gt=0, description="ball height (m) above which the ball counts as lifted")

    @model_validator(mode="after")
    def _axial_bounds_ordered(self) -> ConstraintConfig:
        if not self.t_min < self.t_max:
            raise ValueError(f"t_min must be < t_max, got t_min={self.t_min} and t_max={self.t_max}")
        return self


class ShieldConfig(Frozen):
    """The QP shield that projects the translation action back into the (inscribed, shrunk) cylinder."""

    enabled: bool = Field(False, description="project the hand's translation action before it is executed")
    learner_action: Literal["executed", "proposed"] = Field(
        "proposed",
        description=(
            "the action the learner trains on and takes log-probabilities of: 'proposed' (default), the policy's "
            "own sample, the shield then being part of the environment: an unbiased gradient for the shielded "
            "task; 'executed', the shield's output, far in the policy's tail where the shield corrects, so the "
            "importance ratios explode (TRPO, seed 123: 65.0 % evaluation success against 96.2 % with "
            "'proposed'; docs/shield.md, 'Success under the shield, separated'). Runs written before this "
            "setting existed trained on 'executed'"
        ),
    )
    learner_cost: Literal["violation", "intervention"] = Field(
        "violation",
        description=(
            "the per-step cost the learner trains on (its J_C, cost advantages and cost limit): 'violation' "
            "(default), Eq. 1's cost of the executed step, which the shield keeps near 0 so a cost limit does not "
            "bind; 'intervention', c (constraint.penalty) at each step whose action the shield changed (its status "
            "not 'inactive', the steps shield/intervention_rate counts), else 0, so that CPO may learn to need the "
            "shield less (a 30-iteration probe did not see it). The violations the metrics report stay Eq. 1's "
            "either way (docs/shield.md, 'The learner's cost as the shield's intervention')"
        ),
    )
    sides: int = Field(16, ge=3, description="N of the regular N-gon prism inscribed in the cylinder")
    margin: float = Field(0.005, ge=0, description="metres by which the polyhedron is shrunk inside the cylinder")
    solver: Literal["closed_form", "osqp", "qpsolvers", "enumerate"] = Field(
        "closed_form",
        description=(
            "closed_form: exact dual active-set method (Goldfarb-Idnani), the default because it is exact and, "
            "on the 3-horizon predictive QP, ~10x faster than OSQP (benchmarks/bench_shield.py); osqp: one "
            "persistent warm-started OSQP object per environment; qpsolvers: any installed solver "
            "(qpsolvers_solver), rebuilt per call; enumerate: brute-force active sets, the test oracle"
        ),
    )
    joints: Literal["translation", "arm", "chain"] = Field(
        "chain",
        description=(
            "decision variables of the QP: 'translation', the three slide actions (issue 6's minimum); 'arm', those "
            "and the arm hinges ARRx/y/z; 'chain' (default), every actuated joint between the world and the palm "
            "(slides, arm hinges, wrist WRJ1/0): the hinges and the wrist move the palm too, and a policy's "
            "random or fast hinge commands cannot be undone by the heavy slides in time (benchmarks/bench_shield.py)"
        ),
    )
    predict: Literal["dynamics", "steady_state"] = Field(
        "dynamics",
        description=(
            "what the shield keeps inside: the palm predicted `horizons` env steps ahead by the arm's linearised "
            "dynamics (default; benchmarks/bench_shield.py), or the point the servos would settle at (issue 6's "
            "steady-state map, joints 'translation' or 'arm' only)"
        ),
    )
    horizons: tuple[int, ...] = Field(
        (1, 2, 3, 6),
        strict=False,
        description=(
            "env steps ahead checked by predict='dynamics' (multiples of the first); see hard_horizons and "
            "barrier_gamma. Default since 2026-12-24 (issue 35): (1, 2, 3, 6) with a barrier on 6; until then "
            "(1, 2, 3, 6, 9), each inside (docs/shield.md, 'A shield that brakes')"
        ),
    )
    qpsolvers_solver: str = Field("osqp", description="solver name passed to qpsolvers.solve_qp")
    weights: tuple[float, float, float] = Field(
        (1.0, 1.0, 1.0), strict=False, description="per-axis weights of the squared action change"
    )
    hinge_weights: tuple[float, float, float] = Field(
        (1.0, 1.0, 1.0),
        strict=False,
        description="per-hinge weights of the squared action change (joints='arm' only)",
    )
    wrist_weights: tuple[float, float] = Field(
        (1.0, 1.0),
        strict=False,
        description="per-joint weights of the squared action change of the wrist WRJ1/WRJ0 (joints='chain' only)",
    )
    hard_horizons: int = Field(
        3,
        ge=0,
        description=(
            "how many leading horizons are hard constraints (0: all); the later ones are soft (penalised by "
            "soft_penalty): they brake the heavy arm early without making the QP infeasible on their less "
            "certain prediction"
        ),
    )
    soft_penalty: float = Field(30.0, gt=0, description="penalty per metre of violation of the soft horizons")
    backend: Literal["compiled", "python"] = Field(
        "compiled",
        description=(
            "compiled: the predictive shield's per-step work in one numba call (shield/kernel/; needs "
            "predict='dynamics', solver='closed_form' and lead_time=0, else the Python reference runs); python: "
            "the reference implementation (the specification the compiled path is tested against)"
        ),
    )
    refresh_every: int = Field(
        10,
        ge=1,
        description=(
            "compiled backend: env steps between recomputations of the arm's inverse inertia and matrix powers "
            "(1 = every step, the reference's numbers to round-off; the palm's Jacobian is computed at every "
            "predicted configuration every step); a joint reaching or leaving a limit always recomputes"
        ),
    )
    refresh_angle: float | None = Field(
        None,
        gt=0,
        description=(
            "compiled backend: also recompute them on the step after a hinge of the palm's chain has turned by "
            "more than this (rad) since the last recomputation; None: off. Not needed since the palm's Jacobian is "
            "taken at the predicted configurations (a CPO policy at r = 0.03: 0 % violations without it), and at "
            "0.02 it refreshed on 30-50 % of the steps"
        ),
    )
    relinearize: int = Field(
        1,
        ge=0,
        description="extra passes that re-linearise the map around the projected action and project again",
    )
    relinearize_tol: float = Field(
        0.05,
        ge=0,
        description=(
            "re-linearise only when the projection moved a decision action by more than this (action units): "
            "the map's error is second order in the move"
        ),
    )
    relinearize_recovery: Literal["always", "never", "best"] = Field(
        "never",
        description=(
            "after a RECOVERING projection: 'never' execute the recovery as the first QP gave it (the default since "
            "2026-12-24, after shield_brake's first trial and the robustness benchmark); 'always' re-linearise as "
            "after any other (the shield until then); 'best' re-linearise, predict the "
            "second answer's palm under its own map too and keep whichever of the two answers the shield predicts "
            "less far outside at the hard horizons (one more prediction per recovering step). A recovery's action "
            "sits on the box's corners, 2-3 action units from the policy's; linearised there, the map is far from "
            "the policy's action that the second QP projects again, and its answer is often worse by the shield's "
            "own prediction (once the policy's action itself: 79 mm outside at horizon 3, against 32 mm for the "
            "first answer). In shielded training 77 of 86 violating steps (CPO seed 123, iteration 20) were such "
            "recoveries, the palm flying outwards for up to 17 steps (docs/shield.md, 'Leaks in shielded "
            "training, diagnosed')"
        ),
    )
    lead_time: float = Field(
        0.0,
        ge=0,
        description=(
            "seconds of palm velocity added to the predicted point (p0 + lead_time·v): brakes a palm that is "
            "moving fast towards the boundary, against the heavy arm's overshoot"
        ),
    )
    barrier_gamma: float | None = Field(
        0.4,
        gt=0,
        lt=1,
        description=(
            "the soft (far) horizons as a discrete-time barrier condition: h(p_H) >= (1 - gamma)^(H - H') h(p_H') "
            "between consecutive horizons H' < H, h the distance to each face of the polyhedron (shield/barrier.py):"
            " the palm's approach to the wall is braked to a share gamma of the distance left per step instead of "
            "being kept inside where a held action would take it; None: each horizon inside (h(p_H) >= 0, the "
            "shield until 2026-12-24). No effect without soft horizons (hard_horizons 0 or all of them)"
        ),
    )
    knows_delay: bool = Field(
        True,
        description=(
            "the shield is told the plant's control delay (env.plant_delay; a known latency is a model input): it "
            "decides for the state its command will act on, the nominal model stepped from the measured state "
            "through the commands already on their way (service/task/plant.py). False: it assumes its command "
            "acts on the next step"
        ),
    )
    osqp_eps: float = Field(
        1e-5,
        gt=0,
        description=(
            "OSQP eps_abs and eps_rel; polishing then makes the result exact when the active set is found "
            "(tests use 1e-9; 1e-5 is ~15 % faster than 1e-6 and off by at most ~5e-5 action units, ~30 µm)"
        ),
    )

    @property
    def decision_weights(self) -> tuple[float, ...]:
        """The weights of the squared action change, one per decision action of `joints` (3, 6 or 8)."""
        w: tuple[float, ...] = self.weights
        if self.joints in ("arm", "chain"):
            w += self.hinge_weights
        if self.joints == "chain":
            w += self.wrist_weights
        return tuple(w)

    @model_validator(mode="after")
    def _weights_positive(self) -> ShieldConfig:
        for name in ("weights", "hinge_weights", "wrist_weights"):
            if any(not w > 0 for w in getattr(self, name)):
                raise ValueError(f"shield.{name} must all be > 0, got {getattr(self, name)}")
        if self.predict == "steady_state" and self.joints == "chain":
            raise ValueError(
                "shield.joints='chain' needs shield.predict='dynamics' (the default); with predict='steady_state' "
                "set shield.joints to 'translation' or 'arm'"
            )
        if self.predict == "dynamics" and (
            not self.horizons
            or list(self.horizons) != sorted(set(self.horizons))
            or self.horizons[0] < 1
            or any(h % self.horizons[0] for h in self.horizons)
        ):
            raise ValueError(f"shield.horizons must be increasing multiples of the first (>= 1), got {self.horizons}")
        return self
