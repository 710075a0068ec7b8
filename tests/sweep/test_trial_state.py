"""What a trial's run directory says about it (`run_state`): what a resumed sweep starts from."""

import csv
from pathlib import Path

from service.sweep.evaluate import EVALUATION_FILE
from service.sweep.trial import run_state
from service.training import runs


def _metrics(run_dir: Path, n: int) -> None:
    run_dir.mkdir(parents=True)
    with (run_dir / runs.METRICS_FILE).open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["iteration", "rollout/success_rate"])
        w.writeheader()
        w.writerows({"iteration": i, "rollout/success_rate": 10 * i} for i in range(n))


def test_a_missing_run_directory_is_a_trial_not_started(tmp_path):
    assert run_state(tmp_path / "absent") == (0, False, False, None)


def test_a_published_finished_run_counts_its_metrics_rows_as_done(tmp_path):
    # deploy/reproduce.sh publish keeps metrics and evaluation but no checkpoint: a sweep resumed from the
    # published copy must keep the trial finished with all its iterations, not 0.
    d = tmp_path / "cpo,seed=123"
    _metrics(d, 5)
    (d / EVALUATION_FILE).write_text("{}")
    state = run_state(d)
    assert (state.iterations_done, state.has_checkpoint, state.finished) == (5, False, True)
    assert state.last_row is not None and state.last_row["iteration"] == "4"


def test_an_unfinished_run_without_checkpoint_has_nothing_done(tmp_path):
    # Rows written after the last checkpoint (here: none) are dropped on resume, so they do not count.
    d = tmp_path / "trpo,seed=123"
    _metrics(d, 7)
    assert run_state(d) == (0, False, False, None)
