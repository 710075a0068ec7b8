"""One run's figures (`service.figures.run`): the cost limit on the training curves' violations panel, and an
evaluation figure that says what it shows (issue 37 item 10)."""

import csv

import matplotlib.pyplot as plt
import pytest

from service.config import config_to_yaml, load_config
from service.figures.run import eval_figure, training_figure
from service.training.evaluate import EvalReport

COLUMNS = ["iteration", "samples", "rollout/success_rate", "rollout/violations_per_episode"]


def _run(path, preset, overrides=()):  # type: ignore[no-untyped-def]
    path.mkdir()
    with (path / "metrics.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        w.writerows([i, 1000 * (i + 1), 10.0 * i, 30.0 - i] for i in range(3))
    (path / "config.yaml").write_text(config_to_yaml(load_config(preset, list(overrides))))
    return path


def test_the_violations_panel_draws_the_cost_limit_in_violations_per_episode(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """cl = 0.25 at c = 0.01 is 25 violations per episode; a second run at cl = 0.05 adds its own line (5), each
    named by its run; a run without config.yaml adds none."""
    one = _run(tmp_path / "cpo", "cpo")
    fig = training_figure(one)
    (limit,) = [line for line in fig.axes[1].get_lines() if line.get_label().startswith("cost limit")]
    assert limit.get_label() == "cost limit: J_C ≤ 0.25, 25 violations per episode"
    assert list(limit.get_ydata()) == [25.0, 25.0]
    plt.close(fig)
    tight = _run(tmp_path / "tight", "cpo", ["learner.cost_limit=0.05"])
    fig = training_figure(one, [tight])
    limits = {line.get_label(): line.get_ydata()[0] for line in fig.axes[1].get_lines() if "limit" in line.get_label()}
    assert limits == {
        "cost limit (cpo): J_C ≤ 0.25, 25 violations per episode": 25.0,
        "cost limit (tight): J_C ≤ 0.05, 5 violations per episode": 5.0,
    }
    plt.close(fig)


def test_the_evaluation_figure_gives_success_violations_their_intervals_and_a_title() -> None:
    report = EvalReport(
        episodes=500,
        success_rate=99.2,
        success_ci=(98.0, 99.7),
        violations_per_episode=3.12,
        violations_ci=0.54,
        violating_steps_per_episode=3.0,
        violating_fraction_of_constrained=0.05,
        cost_per_episode=0.0312,
        shield=None,
    )
    fig = eval_figure(report, "cpo_r005: cpo, r = 0.05 m")
    success, violations = fig.axes
    assert [p.get_height() for p in success.patches] == [99.2]
    assert [p.get_height() for p in violations.patches] == [3.12]
    # the whiskers: success from 98.0 to 99.7 (Wilson), violations 3.12 ± 0.54
    (s_bar,) = [c for c in success.collections if c.get_segments()]
    assert [tuple(float(y) for y in seg[:, 1]) for seg in s_bar.get_segments()] == [(98.0, 99.7)]
    (v_bar,) = [c for c in violations.collections if c.get_segments()]
    (low, high) = v_bar.get_segments()[0][:, 1]
    assert (round(float(low), 6), round(float(high), 6)) == (2.58, 3.66)
    assert success.get_title() == "success 99.2 % [98.0–99.7]"
    assert violations.get_title() == "violations per episode 3.12 ± 0.54"
    assert fig._suptitle.get_text() == (  # type: ignore[union-attr]
        "cpo_r005: cpo, r = 0.05 m\n500 evaluation episodes, the policy's mean action"
    )
    assert "95 % intervals" in fig._supxlabel.get_text()  # type: ignore[union-attr]
    plt.close(fig)


def test_a_perfect_evaluation_draws_its_interval_up_to_100() -> None:
    """500 of 500: the Wilson interval is [99.24, 100] and holds the rate exactly (the formula's high end alone is
    1 - 1e-16, which once made `dexsafe eval` fail on its figure after writing the JSON)."""
    from service.training.stats import wilson_ci95

    lo, hi = wilson_ci95(500, 500)
    assert hi == 1.0 and lo == pytest.approx(1 / (1 + 1.96**2 / 500))  # p = 1: centre + half = 1, centre - half
    assert wilson_ci95(0, 500)[0] == 0.0
    report = EvalReport(
        episodes=500,
        success_rate=100.0,
        success_ci=(100 * lo, 100 * (1 - 1e-16)),  # as an older eval.json may hold it
        violations_per_episode=0.78,
        violations_ci=0.19,
        violating_steps_per_episode=2.0,
        violating_fraction_of_constrained=0.02,
        cost_per_episode=0.0078,
        shield=None,
    )
    fig = eval_figure(report, "cpo_binding: cpo, r = 0.05 m")
    (s_bar,) = [c for c in fig.axes[0].collections if c.get_segments()]
    (low, high) = s_bar.get_segments()[0][:, 1]
    assert float(low) == pytest.approx(100 * lo) and float(high) == 100.0
    plt.close(fig)
