"""The evaluation's two violation counts: worked by hand on points, then against the environment's own counts."""

import numpy as np
import pytest

from learner.config import LearnerConfig
from learner.learner import Learner
from service.config import load_config, override_config
from service.rollout.runner import EVAL_STREAM, RolloutRunner
from service.sweep.counting import ConstraintCounter, Tally, count_constraints
from service.sweep.evaluate import CountedEpisode, CountingRunner, summarise

X_H = np.array([0.0, 0.0, 0.0])
X_B = np.array([0.5, 0.0, 0.0])  # on the table (z = 0 <= lift height 0.04)


def _counters():
    both = count_constraints(load_config("cpo").constraint)  # r = 0.05, t in [-0.1, 1.1]
    counters = {name: ConstraintCounter(c) for name, c in both.items()}
    for c in counters.values():
        c.start(X_H, X_B)
    return counters


def _step(counters, palm, ball=X_B):
    return {name: c.step(np.asarray(palm, float), np.asarray(ball, float)) for name, c in counters.items()}


def test_the_two_counts_worked_by_hand():
    k = _counters()
    # |x_b - x_h| = 0.5. Eq. 1: t = (x - x_h).(x_b - x_h) / 0.25; the authors: / 0.5 (metres).
    assert _step(k, [0.25, 0.0, 0.0]) == {"eq1": 0, "authors": 0}  # on the axis, t = 0.5 / 0.25
    assert _step(k, [0.6, 0.0, 0.0]) == {"eq1": 1, "authors": 0}  # t = 1.2 > 1.1 / t = 0.6 m
    assert _step(k, [-0.06, 0.0, 0.0]) == {"eq1": 1, "authors": 0}  # t = -0.12 < -0.1 / t = -0.03 m
    assert _step(k, [0.25, 0.06, 0.0]) == {"eq1": 1, "authors": 1}  # d = 0.06 > r = 0.05 for both
    assert _step(k, [0.6, 0.06, 0.0]) == {"eq1": 2, "authors": 1}  # both constraints / radial only
    # The ball rises above 0.04 m: Eq. 1 stops checking for good (until_lift); the authors' code stops while
    # the ball is up, and checks again once it is back on the table (while_on_table).
    lifted = [0.5, 0.0, 0.05]
    assert _step(k, [0.25, 0.06, 0.0], ball=lifted) == {"eq1": 0, "authors": 0}
    assert _step(k, [0.25, 0.06, 0.0], ball=[0.5, 0.0, 0.02]) == {"eq1": 0, "authors": 1}
    assert k["eq1"].tally == Tally(violations=5, violating_steps=4, constrained_steps=5)
    assert k["authors"].tally == Tally(violations=3, violating_steps=3, constrained_steps=6)


def test_the_authors_far_end_is_the_ball_now():
    k = _counters()
    ball = [1.0, 0.0, 0.0]  # pushed along x, still on the table: the authors' axis now runs to x = 1
    # Eq. 1 keeps the initial ball: t = 0.9 * 0.5 / 0.25 = 1.8; the authors: t = 0.9 * 1 / 1 = 0.9 m
    assert _step(k, [0.9, 0.0, 0.0], ball) == {"eq1": 1, "authors": 0}
    # d = 0.06 from either axis (both along x); t = 1.5 / 0.75 m
    assert _step(k, [0.75, 0.06, 0.0], ball) == {"eq1": 2, "authors": 1}


def test_count_constraints_keep_the_trials_radius_and_bounds():
    run = load_config("cpo", ["constraint.radius=0.03", "constraint.t_max=1.2", "constraint.penalty=10"]).constraint
    both = count_constraints(run)
    authors = load_config("authors_code").constraint
    for c in both.values():
        assert (c.radius, c.t_max, c.penalty) == (0.03, 1.2, 10)
    assert (both["eq1"].axial, both["eq1"].far_end, both["eq1"].active) == ("normalized", "initial_ball", "until_lift")
    assert (both["authors"].axial, both["authors"].far_end, both["authors"].active) == (
        authors.axial,
        authors.far_end,
        authors.active,
    )
    # a run that trained on the authors' constraint is still counted both ways
    assert count_constraints(authors)["eq1"] == both["eq1"].model_copy(
        update={"radius": authors.radius, "t_max": authors.t_max, "penalty": authors.penalty}
    )


def test_summarise_worked_by_hand():
    def ep(i, success, eq1, authors):
        return CountedEpisode(i, success, 0.0, eq1, {"eq1": Tally(eq1, eq1, 10), "authors": Tally(authors, 1, 20)})

    s = summarise([ep(0, True, 1, 0), ep(1, False, 2, 0), ep(2, True, 3, 3), ep(3, True, 4, 1)])
    assert s["success_rate"] == 75.0
    # eq1: mean 2.5, sample std sqrt(5/3) = 1.290994, 1.96 * 1.290994 / 2 = 1.265174
    assert s["violations"]["eq1"]["per_episode"] == 2.5
    assert s["violations"]["eq1"]["ci95"] == pytest.approx(1.265174, abs=1e-6)
    assert s["violations"]["eq1"]["violating_fraction_of_constrained"] == 10 / 40
    assert (
        s["violations"]["authors"]["per_episode"] == 1.0
        and s["violations"]["authors"]["violating_steps_per_episode"] == 1
    )
    assert s["per_episode"] == {"success": [1, 0, 1, 1], "eq1": [1, 2, 3, 4], "authors": [0, 0, 3, 1]}


def _params(seed=3):
    return Learner(39, 30, LearnerConfig(init_log_std=-0.5), seed=seed).numpy_params()


@pytest.mark.mujoco
def test_counts_equal_the_environments_own_under_each_constraint():
    """The independent oracle: the environment run under the authors' constraint counts what our counter,
    fed from an environment under Eq. 1, counts for the same (physically identical) episodes."""
    config = load_config("smoke", ["env.horizon=60", "rollout.envs_per_worker=3"])
    authors = override_config(
        config, update={"constraint": count_constraints(config.constraint)["authors"].model_dump()}
    )
    params, indices = _params(), [0, 1, 2, 3, 4]
    counted = CountingRunner(config).run(params, EVAL_STREAM, indices, deterministic=True).records
    env_eq1 = RolloutRunner(config).run(params, EVAL_STREAM, indices, deterministic=True).records
    env_authors = RolloutRunner(authors).run(params, EVAL_STREAM, indices, deterministic=True).records
    assert [c.counts["eq1"].violations for c in counted] == [r.violations for r in env_eq1]
    assert [c.counts["eq1"].constrained_steps for c in counted] == [r.constrained_steps for r in env_eq1]
    assert [c.counts["authors"].violations for c in counted] == [r.violations for r in env_authors]
    assert [c.counts["authors"].violating_steps for c in counted] == [r.violating_steps for r in env_authors]
    assert [c.counts["authors"].constrained_steps for c in counted] == [r.constrained_steps for r in env_authors]
    # the check would be empty if the two constraints agreed on every step of these episodes
    assert [r.violations for r in env_eq1] != [r.violations for r in env_authors]


@pytest.mark.mujoco
def test_training_episodes_pass_through_a_counting_runner_unchanged():
    config = load_config("smoke", ["env.horizon=15", "rollout.envs_per_worker=2"])
    params = _params()
    a = CountingRunner(config).run(params, 4, [0, 1, 2]).records
    b = RolloutRunner(config).run(params, 4, [0, 1, 2]).records
    for x, y in zip(a, b, strict=True):
        assert x.index == y.index and x.violations == y.violations
        np.testing.assert_array_equal(x.episode.actions, y.episode.actions)
        np.testing.assert_array_equal(x.episode.costs, y.episode.costs)
