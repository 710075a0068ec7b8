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


def test_batch_tally_equals_each_rows_telemetry_merged_in_row_order() -> None:
    """`BatchTally` (one compiled update per step) gives what one `ShieldTelemetry` per row, counted step by step
    and merged in row order, gives; a row not shielded (slot -1) is not counted, and a shared solve time is a
    sample for each row not INACTIVE."""
    import numpy as np

    from shield.telemetry import BatchTally

    N, P, R, F = (int(s) for s in ShieldStatus)  # iNactive, Projected, Recovering, Fallback
    steps = [  # (slots, statuses, corrections, solve time: shared, or per row)
        ([0, 1, -1], [P, N, N], [0.5, 0.0, 0.0], 12.0),
        ([0, 1, 2], [R, F, P], [0.25, 1.0, 0.125], 9.0),
        ([-1, 1, 2], [N, P, N], [0.0, 0.75, 0.0], np.array([0.0, 4.0, 0.0])),
        ([0, -1, -1], [N, N, N], [0.0, 0.0, 0.0], 7.0),  # inside: counted, no solve time
    ]
    tally, rows = BatchTally(3), [ShieldTelemetry() for _ in range(3)]
    for slots, statuses, corrections, solve in steps:
        tally.add(np.array(slots), np.array(statuses), np.array(corrections), solve)
        for r, (slot, status, correction) in enumerate(zip(slots, statuses, corrections, strict=True)):
            if slot >= 0:
                us = float(solve[r]) if isinstance(solve, np.ndarray) else (solve if status != N else 0.0)
                rows[r].count(status, correction, us)
    want = rows[0].merge(rows[1]).merge(rows[2])
    got = tally.take()
    assert (got.steps, got.status_counts) == (8, {"inactive": 3, "projected": 3, "recovering": 1, "fallback": 1})
    assert (got.corrections_sum, got.correction_max) == (0.5 + 0.25 + 1.0 + 0.125 + 0.75, 1.0)
    for field in ("steps", "corrections_sum", "correction_max", "status_counts"):
        assert getattr(got, field) == getattr(want, field), field
    assert sorted(got.solve_us) == sorted(want.solve_us) == [4.0, 9.0, 9.0, 9.0, 12.0]
    assert tally.take().steps == 0  # a new count after each take
