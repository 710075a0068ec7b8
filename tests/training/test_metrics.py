"""`rollout_metrics` (service.training.metrics): an iteration's headline numbers, worked by hand from three episodes."""

import pytest

from service.config import load_config
from service.rollout.pool import IterationResult
from service.rollout.runner import EpisodeRecord
from service.training.metrics import rollout_metrics
from shield.telemetry import ShieldTelemetry


def _record(index, ret, cost, violations, violating, constrained, success, nonfinite=0):  # type: ignore[no-untyped-def]
    return EpisodeRecord(index, None, ret, cost, violations, violating, constrained, success, nonfinite)  # type: ignore[arg-type]


RECORDS = [
    _record(0, ret=10.0, cost=0.05, violations=5, violating=4, constrained=50, success=True),
    _record(1, ret=-2.0, cost=0.0, violations=0, violating=0, constrained=30, success=False, nonfinite=2),
    _record(2, ret=4.0, cost=0.10, violations=10, violating=6, constrained=20, success=False),
]


def test_rollout_metrics_worked_by_hand():
    config = load_config(None, ["learner.cost_limit=0.3"])
    result = IterationResult(RECORDS, steps=600, seconds=2.0, worker_failures=1, episodes_rerun=3, shield=None)
    m = rollout_metrics(result, config)
    assert m["rollout/success_rate"] == pytest.approx(100 / 3)  # 1 of 3 episodes
    assert m["rollout/violations_per_episode"] == 5.0  # (5 + 0 + 10) / 3
    assert m["rollout/violations_worst_episode"] == 10  # episode 2
    assert m["rollout/violating_steps_per_episode"] == pytest.approx(10 / 3)  # (4 + 0 + 6) / 3
    assert m["rollout/violating_fraction_of_constrained"] == pytest.approx(0.1)  # 10 of 50 + 30 + 20 steps
    assert m["rollout/cost_per_episode"] == pytest.approx(0.05)  # 0.15 / 3
    assert m["rollout/return"] == pytest.approx(4.0)  # 12 / 3
    assert m["rollout/cost_limit"] == 0.3
    assert m["rollout/episodes"] == 3
    assert m["rollout/steps_per_s"] == 300.0  # 600 steps in 2 s
    assert (m["rollout/worker_failures"], m["rollout/episodes_rerun"], m["rollout/nonfinite_actions"]) == (1, 3, 2)
    assert not any(k.startswith("shield/") for k in m)


def test_rollout_metrics_adds_the_merged_shield_telemetry():
    shield = ShieldTelemetry()
    for status in ("inactive", "projected", "projected", "inactive"):
        shield.count(status, 0.5 if status == "projected" else 0.0, 20.0 if status == "projected" else 0.0)
    result = IterationResult(RECORDS[:1], steps=200, seconds=0.0, worker_failures=0, episodes_rerun=0, shield=shield)
    m = rollout_metrics(result, load_config(None))
    assert m["shield/intervention_rate"] == 0.5 and m["shield/correction_mean"] == 0.5
    assert m["rollout/violating_fraction_of_constrained"] == pytest.approx(4 / 50)
    assert m["rollout/steps_per_s"] != m["rollout/steps_per_s"]  # NaN when no time was measured
