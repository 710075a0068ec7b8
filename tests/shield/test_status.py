"""`ShieldStatus` (shield/status.py): one type from the kernel to the telemetry."""

import pytest

from shield.kernel import qp
from shield.status import ShieldStatus
from shield.telemetry import ShieldTelemetry


def test_values_labels_and_the_kernels_integers() -> None:
    """The integer values are the kernel's status codes and index the batched environment's count columns
    (0..3 in declaration order); the labels are the metric keys' suffixes."""
    assert [int(s) for s in ShieldStatus] == [0, 1, 2, 3]
    assert [s.label for s in ShieldStatus] == ["inactive", "projected", "recovering", "fallback"]
    assert (qp.INACTIVE, qp.PROJECTED, qp.RECOVERING, qp.FALLBACK) == tuple(ShieldStatus)
    assert ShieldStatus("recovering") is ShieldStatus.RECOVERING is ShieldStatus(2)
    with pytest.raises(ValueError):
        ShieldStatus("inside")


def test_telemetry_counts_statuses_by_label() -> None:
    """A status, its value or its label count the same; the metric keys are shield/status_<label>."""
    tele = ShieldTelemetry()
    tele.count(ShieldStatus.PROJECTED, 0.5, 10.0)
    tele.count(1, 0.25, 0.0)
    tele.count("fallback", 1.0, 3.0)
    tele.count(ShieldStatus.INACTIVE, 0.0, 0.0)
    m = tele.metrics()
    assert (m["shield/status_projected"], m["shield/status_fallback"], m["shield/status_inactive"]) == (2, 1, 1)
    assert m["shield/status_recovering"] == 0 and m["shield/steps"] == 4
    assert m["shield/correction_mean"] == pytest.approx(1.75 / 3)  # (0.5 + 0.25 + 1.0) over 3 interventions
    assert tele.solve_us == [10.0, 3.0]  # zero solve times are not samples
