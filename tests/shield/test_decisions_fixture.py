"""The shield's decisions are the recorded ones, bit for bit (`tests/shield/decisions.py`: 36 seeded roll-outs of
the braking and the old shield, three radii, the plant off and on, random actions, a fresh policy and the BC
start, recorded at commit 79ecda6). A sweep of shielded trials runs on that code: work on the shield's speed must
not change one executed action, status or correction."""

import numpy as np
import pytest
from decisions import FIXTURE, cases, probe, recorded_params, roll_out  # tests/shield/ is on the path

from shield.status import ShieldStatus

pytestmark = [pytest.mark.mujoco, pytest.mark.slow]


@pytest.fixture(scope="module")
def recorded() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as f:
        data = {k: f[k] for k in f.files}
    # The refreshes and the policy's layers go through BLAS: another CPU's kernels may round differently, and then
    # no roll-out here can be compared to the recording bit for bit.
    if not np.array_equal(probe(recorded_params(data, "start")), data["probe"]):
        pytest.skip("this machine's BLAS rounds the recorded probe differently: the recording is not comparable here")
    return data


@pytest.mark.parametrize("shield", ["braking", "todays"])
def test_decisions_are_the_recorded_ones(recorded: dict[str, np.ndarray], shield: str) -> None:
    checked = 0
    for case in (c for c in cases() if c.shield == shield):
        params = None if case.policy == "random" else recorded_params(recorded, case.policy)
        got = roll_out(case, params)
        for key, value in got.items():
            want = recorded[f"{case.key}/{key}"]
            assert np.array_equal(value, want), f"{case.key}: {key} differs from the recording ({_first(value, want)})"
        checked += int(np.count_nonzero(got["status"]))
    assert checked > 1000  # the shield did act (projected or recovering) on many of the steps compared


def test_the_fixture_covers_what_matters(recorded: dict[str, np.ndarray]) -> None:
    """Both shields, all three radii and both plants project, recover, and leave the constraint inactive."""
    for case in cases():
        assert np.count_nonzero(recorded[f"{case.key}/status"] == ShieldStatus.PROJECTED) > 0, case.key
    start = [c for c in cases() if c.policy == "start"]
    assert all(
        np.count_nonzero(recorded[f"{c.key}/status"] == ShieldStatus.RECOVERING) > 0 for c in start if c.radius < 0.1
    )
    assert all(not recorded[f"{c.key}/active"].all() for c in start)  # some steps unconstrained (the ball lifted)


def _first(value: np.ndarray, want: np.ndarray) -> str:
    if value.shape != want.shape:
        return f"shapes {value.shape} / {want.shape}"
    where = np.argwhere(value != want)
    return f"first at {where[0].tolist()}: {value[tuple(where[0])]!r} / {want[tuple(where[0])]!r}" if len(where) else ""
