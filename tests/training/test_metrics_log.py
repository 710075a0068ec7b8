"""`MetricsLog`: every key declared or an error; columns in the first row's order, a later declared key appended."""

import csv

import pytest

from service.training.metrics import METRICS, MetricsLog, UnknownMetricError, read_metrics
from shield.status import ShieldStatus


def _header(run_dir):
    with (run_dir / "metrics.csv").open(newline="") as f:
        return next(csv.reader(f))


def test_columns_are_the_first_rows_keys_in_its_order(tmp_path):
    log = MetricsLog(tmp_path)
    log.write({"iteration": 0, "rollout/return": 1.5, "samples": 10})
    log.write({"samples": 20, "iteration": 1, "rollout/return": 2.5})  # another order: same columns
    log.close()
    assert _header(tmp_path) == ["iteration", "rollout/return", "samples"]
    assert read_metrics(tmp_path) == [
        {"iteration": "0", "rollout/return": "1.5", "samples": "10"},
        {"iteration": "1", "rollout/return": "2.5", "samples": "20"},
    ]


def test_an_undeclared_key_is_an_error_and_nothing_is_written(tmp_path):
    log = MetricsLog(tmp_path)
    with pytest.raises(UnknownMetricError, match=r"\['rollout/typo'\] are not declared"):
        log.write({"iteration": 0, "rollout/typo": 1.0})
    log.close()
    assert not (tmp_path / "metrics.csv").exists()


def test_a_declared_key_first_seen_after_the_first_row_becomes_a_column_not_dropped(tmp_path):
    log = MetricsLog(tmp_path)
    log.write({"iteration": 0, "samples": 10})
    log.write({"iteration": 1, "samples": 20, "shield/steps": 5.0})
    log.close()
    assert _header(tmp_path) == ["iteration", "samples", "shield/steps"]
    assert read_metrics(tmp_path) == [
        {"iteration": "0", "samples": "10", "shield/steps": ""},
        {"iteration": "1", "samples": "20", "shield/steps": "5.0"},
    ]


def test_a_resumed_log_keeps_the_files_rows_and_gains_newer_columns(tmp_path):
    """A run started by an older dexsafe and resumed by a newer one that records more (cluster/* columns)."""
    log = MetricsLog(tmp_path)
    for i in range(3):
        log.write({"iteration": i, "samples": 10 * i})
    log.close()
    resumed = MetricsLog(tmp_path, completed=2)  # iteration 2 came after the last checkpoint: dropped
    resumed.write({"iteration": 2, "samples": 21, "cluster/nodes_alive": 1})
    resumed.write({"iteration": 3, "samples": 31, "cluster/nodes_alive": 2})
    resumed.close()
    rows = read_metrics(tmp_path)
    assert [r["samples"] for r in rows] == ["0", "10", "21", "31"]
    assert [r["cluster/nodes_alive"] for r in rows] == ["", "", "1", "2"]


def test_every_shield_status_has_a_declared_count_and_every_key_a_description():
    assert {f"shield/status_{s.label}" for s in ShieldStatus} <= set(METRICS)
    assert all(isinstance(d, str) and d for d in METRICS.values())
