"""benchmarks/diagnose_shield_grasps.py: the approach summary, worked by hand, and one short roll-out."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from diagnose_shield_grasps import APPROACH_STEPS, approach, roll

from service.task.plant import PlantSpec


def test_approach_stops_at_the_lift():
    axial = np.array([0.1, 0.5, 1.08, 0.9, 1.3])
    radial = np.array([0.07, 0.02, 0.03, 0.01, 0.09])
    # lifted at step 3: steps 0-3 count, not the 1.3 and 0.09 after it
    assert approach(axial, radial, 3) == (1.08, 0.07)
    # never lifted: the whole episode
    assert approach(axial, radial, -1) == (1.3, 0.09)
    # only the last APPROACH_STEPS steps up to the lift count for the distance from the axis
    long_axial = np.zeros(APPROACH_STEPS + 10)
    long_radial = np.zeros(APPROACH_STEPS + 10)
    long_radial[0] = 0.2  # too early to count
    long_radial[APPROACH_STEPS + 5] = 0.04
    assert approach(long_axial, long_radial, APPROACH_STEPS + 5) == (0.0, 0.04)


def test_a_short_roll_out_records_what_it_summarises():
    rng = np.random.default_rng(0)

    def policy(obs: np.ndarray) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, (len(obs), 30))

    episodes, traces = roll(policy, 0.05, None, PlantSpec(), plants=2, rounds=1, shield_t_max=None, horizon=15)
    assert len(episodes) == len(traces) == 2
    for e, tr in zip(episodes, traces, strict=True):
        end = len(tr["axial"]) if e.lift < 0 else e.lift + 1
        assert e.max_axial == pytest.approx(tr["axial"][:end].max())
        assert e.changed == 0  # shield off
        assert 0 <= e.violating <= 15 and not e.success
