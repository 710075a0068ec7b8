"""benchmarks/diagnose_batch_tail.py: the batch's tail and one episode's story, worked by hand."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from diagnose_batch_tail import episode_story, tail_summary


def test_one_runaway_episode_carries_the_batch():
    # four episodes: 0, 2, 1 violations and a runaway of 9 that failed: mean 3, without it 1
    s = tail_summary(np.array([0, 2, 9, 1]), np.array([True, True, False, True]), worst=2)
    assert s["violations_per_episode"] == 3.0
    assert s["worst"] == [9, 2]
    assert s["without_worst"] == pytest.approx(1.0)  # (12 - 9) / 3
    assert s["failed_share"] == pytest.approx(0.75)  # 9 of 12
    assert s["episodes_without_violations"] == 1
    assert tail_summary(np.zeros(3, int), np.ones(3, bool))["failed_share"] == 0.0


def test_an_episode_whose_ball_falls_off_the_table():
    # three steps; obs ends with palm - ball, palm - target, ball - target (the target fixed at the origin here)
    ball = np.array([[0.1, 0.0, 0.0], [0.1, 0.3, 0.0], [0.1, 0.3, -1.0]])  # pushed 0.3 m, then a metre down
    palm = np.array([[0.1, 0.0, 0.2], [0.1, 0.05, 0.0], [0.1, 0.2, 0.0]])
    obs = np.concatenate([np.zeros((3, 5)), palm - ball, palm, ball], axis=1)
    story = episode_story(obs, np.array([0.0, 0.01, 0.02]))
    assert story["first_violating_step"] == 1 and story["violating_steps"] == 2
    assert story["ball_moved_max_mm"] == pytest.approx(1000 * np.hypot(0.3, 1.0))
    assert story["ball_moved_end_mm"] == story["ball_moved_max_mm"]
    assert story["ball_height_change_end_mm"] == pytest.approx(-1000.0)
    # palm - ball: (0, 0, 0.2), (0, -0.25, 0), (0, -0.1, 1.0): nearest at the start, 200 mm
    assert story["palm_ball_min_mm"] == pytest.approx(200.0)
    assert episode_story(obs, np.zeros(3))["first_violating_step"] == -1
