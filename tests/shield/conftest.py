"""Fixtures of the shield's tests."""

from collections.abc import Iterator

import pytest


@pytest.fixture(scope="module")
def relocate_env() -> Iterator:
    """One relocate environment (r = 5 cm, non-finite actions held) for a test module."""
    from service.task.env import ConstrainedRelocateEnv

    e = ConstrainedRelocateEnv(radius=0.05, nonfinite_action="hold")
    yield e
    e.close()
