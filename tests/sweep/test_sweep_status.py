"""`dexsafe sweep --status`: each trial's state and pace read from its files, and the time to go worked by hand."""

import csv
import json
import os
import shutil

import pytest

from service.cli.main import main
from service.config import ConfigError
from service.sweep.status import seconds_to_go, status_text, sweep_status

NOW = 1_900_000_000.0


def _trial(sweep, trial, *, planned, paces=(), idle=None, evaluated=False, status="running", run_dir=None):
    """One trial of `sweep`: its index row, and a metrics.csv of one row per pace (seconds per iteration)."""
    d = sweep / "trials" / trial
    d.mkdir(parents=True)
    if paces:
        with (d / "metrics.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["iteration", "rollout/success_rate", "time/iteration"])
            for i, pace in enumerate(paces):
                w.writerow([i, 50 + i, pace])
        os.utime(d / "metrics.csv", (NOW - idle, NOW - idle))
    if evaluated:
        (d / "evaluation.json").write_text("{}")
    return {"trial": trial, "status": status, "iterations": planned, "run_dir": str(run_dir or d)}


def _tune_state(sweep, *, idle, name="run-1/experiment_state-2026-12-25_02-43-18.json", text="{}"):
    """The driver's Tune experiment state, last written `idle` seconds before NOW (the driver rewrites it every few
    seconds while it lives)."""
    state = sweep / "tune" / name
    state.parent.mkdir(parents=True, exist_ok=True)
    state.write_text(text)
    os.utime(state, (NOW - idle, NOW - idle))
    return state


def _sweep(path, rows):
    path.mkdir(parents=True, exist_ok=True)
    with (path / "trials.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["trial", "status", "iterations", "run_dir"])
        w.writeheader()
        w.writerows(rows)
    return path


@pytest.fixture
def sweeps(tmp_path):
    a = tmp_path / "queue" / "a"
    _sweep(
        a,
        [
            # index says running (it lags), evaluation.json says finished; recorded run_dir gone (a copied sweep)
            _trial(a, "done", planned=3, paces=[2, 4, 6], idle=9000, evaluated=True, run_dir="/nonexistent/done"),
            _trial(a, "live", planned=10, paces=[10, 20, 30, 40], idle=60),  # median 25, 6 left: 150 s
            _trial(a, "halted", planned=5, paces=[1, 1, 1], idle=400),  # older than max(300 s, 5 x 1 s)
            _trial(a, "waiting", planned=4, status="pending"),  # no pace: the sweep's median (4), 16 s
            _trial(a, "unevaluated", planned=2, paces=[3, 3], idle=1000),
            _trial(a, "evaluating", planned=1, paces=[5], idle=10),
            _trial(a, "broken", planned=7, status="failed"),  # 7 left at 4 s: 28 s
        ],
    )
    # a's driver is alive; "unevaluated" was trained elsewhere and adopted, and waits its turn
    entry = json.dumps({"custom_dirname": "unevaluated", "status": "PENDING", "trial_id": "x"})
    _tune_state(a, idle=5, text=json.dumps({"trial_data": [[entry, "{}"]], "runner_data": {}, "stats": {}}))
    b = tmp_path / "queue" / "b"
    _sweep(b, [_trial(b, "later", planned=10, status="pending")])  # no pace in b: all sweeps' median (4), 40 s
    (tmp_path / "queue" / "not_a_sweep").mkdir()
    return tmp_path / "queue"


def test_states_and_paces_from_each_trials_files(sweeps):
    got = {p.trial: p for p in sweep_status([sweeps], now=NOW)}
    assert {t: (p.sweep, p.state, p.done, p.planned, p.left) for t, p in got.items()} == {
        "done": ("a", "finished", 3, 3, 0),
        "live": ("a", "running", 4, 10, 6),
        "halted": ("a", "stopped", 3, 5, 2),
        "waiting": ("a", "pending", 0, 4, 4),
        "unevaluated": ("a", "trained", 2, 2, 0),
        "evaluating": ("a", "evaluating", 1, 1, 0),
        "broken": ("a", "failed", 0, 7, 7),
        "later": ("b", "pending", 0, 10, 10),
    }
    assert got["live"].pace_s == 25.0 and got["live"].idle_s == pytest.approx(60.0)
    assert got["live"].success == 53.0  # the last row's
    assert got["waiting"].pace_s is None and got["waiting"].idle_s is None


def test_a_trained_trial_is_evaluating_while_its_sweeps_driver_writes_tunes_state(sweeps):
    """The evaluation writes nothing until it is done; the driver rewrites Tune's experiment state every few seconds.
    Once the driver has died, nothing of its sweep runs, however fresh a trial's metrics."""
    state = _tune_state(sweeps / "a", idle=0)  # names no trial
    for idle, expected in [(30, ("evaluating", "running", "evaluating")), (301, ("trained", "stopped", "trained"))]:
        os.utime(state, (NOW - idle, NOW - idle))  # MIN_STALE_S = 300
        got = {p.trial: p.state for p in sweep_status([sweeps / "a"], now=NOW)}
        assert (got["unevaluated"], got["live"], got["evaluating"]) == expected
        assert (got["halted"], got["done"], got["broken"]) == ("stopped", "finished", "failed")  # either way


def test_a_sweep_copied_from_published_results_runs_nothing(sweeps, tmp_path):
    """Published results leave Tune's state out; a copy (or a clone) gives every file a new time, yet no driver."""
    shutil.rmtree(sweeps / "a" / "tune")
    got = {p.trial: p.state for p in sweep_status([sweeps / "a"], now=NOW)}
    assert (got["live"], got["evaluating"], got["unevaluated"], got["halted"]) == (
        "stopped",
        "trained",
        "trained",
        "stopped",
    )
    assert "5 trials stopped, failed or not yet evaluated" in status_text(sweep_status([sweeps / "a"], now=NOW))


def test_a_trained_trial_tune_has_not_started_waits_and_is_not_evaluating(sweeps):
    """A trial trained elsewhere and adopted into the sweep waits its turn: Tune's state has it pending."""
    state = sweeps / "a" / "tune" / "run-1" / "experiment_state-2026-12-25_02-43-18.json"

    def tune_state(**statuses):
        entries = [
            [json.dumps({"custom_dirname": trial, "status": s, "trial_id": "x"}), "{}"] for trial, s in statuses.items()
        ]
        state.write_text(json.dumps({"trial_data": entries, "runner_data": {}, "stats": {}}))
        os.utime(state, (NOW - 5, NOW - 5))
        return {p.trial: p.state for p in sweep_status([sweeps / "a"], now=NOW)}

    assert tune_state(unevaluated="PENDING", live="RUNNING")["unevaluated"] == "trained"
    assert tune_state(unevaluated="RUNNING", live="PENDING")["unevaluated"] == "evaluating"
    assert tune_state(live="RUNNING")["unevaluated"] == "evaluating"  # not named: as before
    state.write_text("not json")
    os.utime(state, (NOW - 5, NOW - 5))
    assert {p.trial: p.state for p in sweep_status([sweeps / "a"], now=NOW)}["unevaluated"] == "evaluating"


def test_time_to_go_worked_by_hand(sweeps):
    progress = sweep_status([sweeps], now=NOW)
    # live 6 x 25 + halted 2 x 1 + waiting 4 x 4 + broken 7 x 4 + later 10 x 4 (medians of 4, 25, 1, 3, 5: 4)
    assert seconds_to_go(progress) == (150 + 2 + 16 + 28 + 40, 0)
    text = status_text(progress)
    assert "sweep a: 1/7 trials finished" in text and "sweep b: 0/1 trials finished" in text
    assert "to go: 7 of 8 trials, 29 iterations, about 4 min of training" in text  # 236 s
    assert "3 trials stopped, failed or not yet evaluated" in text and "(a)" in text


def test_a_pending_trial_with_no_pace_anywhere_is_left_out_and_said():
    from service.sweep.status import TrialProgress

    progress = [TrialProgress("s", "t", "pending", 0, 200, None, None, None)]
    assert seconds_to_go(progress) == (0.0, 1)
    assert "1 trial with no pace yet is not in that" in status_text(progress)


def test_the_command_reads_one_sweep_or_a_directory_of_them(sweeps, capsys):
    assert main(["sweep", "--status", str(sweeps / "b")]) == 0
    out = capsys.readouterr().out
    assert "sweep b: 0/1" in out and "sweep a" not in out and "no pace yet" in out
    assert main(["sweep", "--status", str(sweeps)]) == 0
    assert "sweep a: 1/7" in capsys.readouterr().out
    with pytest.raises(ConfigError, match="not_a_sweep is not a sweep directory"):
        sweep_status([sweeps / "not_a_sweep"])
    assert main(["sweep", "--status", str(sweeps), "--resume", str(sweeps / "a")]) == 2
    assert "--status only reads sweep directories" in capsys.readouterr().err
