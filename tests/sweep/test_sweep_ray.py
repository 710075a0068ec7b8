"""The `ci` sweep end to end on Ray Tune, each run as its own `dexsafe sweep` process with an embedded 2-CPU Ray:
uninterrupted, and killed (SIGKILL of the driver and its Ray) mid-sweep then resumed with `--resume`."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from service import runs

pytestmark = [pytest.mark.ray, pytest.mark.mujoco, pytest.mark.slow]

TRIALS = ("algorithm=cpo,seed=123", "algorithm=trpo,seed=123")
TIMING = ("time/", "rollout/steps_per_s")  # wall-clock columns: the only ones allowed to differ
LIMIT_S = 900  # a bound on every wait: the shared machine can be slow, never unbounded


def _command(*args):
    return [sys.executable, "-m", "service.cli", "sweep", *args, "--num-cpus", "2", "--no-progress"]


def _env():
    env = dict(os.environ)
    env.pop("RAY_ADDRESS", None)  # an embedded Ray of its own, never a cluster that happens to run here
    return env


def _sweep(*args):
    done = subprocess.run(_command(*args), env=_env(), capture_output=True, text=True, timeout=LIMIT_S)
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweeps") / "straight"
    return out, _sweep("ci", "--out", str(out))


def _comparable(run_dir):
    rows = runs.read_metrics(run_dir)
    return [{k: v for k, v in r.items() if not k.startswith(TIMING)} for r in rows]


def test_ci_sweep_end_to_end(straight):
    out, stdout = straight
    with (out / "trials.csv").open(newline="") as f:
        index = list(csv.DictReader(f))
    assert [r["trial"] for r in index] == list(TRIALS)
    assert [r["learner.algorithm"] for r in index] == ["cpo", "trpo"]
    assert all(r["status"] == "finished" and r["iterations_done"] == "3" for r in index)
    for trial, row in zip(TRIALS, index, strict=True):
        run_dir = out / "trials" / trial
        assert len(runs.read_metrics(run_dir)) == 3
        assert (run_dir / "policy.safetensors").is_file() and (run_dir / "tb").is_dir()
        assert runs.read_config(run_dir).name == trial
        evaluation = json.loads((run_dir / "evaluation.json").read_text())["evaluations"]["as_trained"]
        assert evaluation["episodes"] == 8 and len(evaluation["per_episode"]["authors"]) == 8
        # the index shows the evaluation's numbers, and both counts are there
        assert float(row["eval_violations_eq1"]) == pytest.approx(evaluation["violations"]["eq1"]["per_episode"])
        assert float(row["eval_violations_authors"]) == pytest.approx(
            evaluation["violations"]["authors"]["per_episode"]
        )
        assert f"trial {trial} started from the start" in stdout and f"trial {trial} finished" in stdout
    assert "6/6 iterations (100 %)" in stdout and "2/2 trials finished" in stdout
    assert (out / "tune" / "run-1").is_dir()  # Tune's storage is inside the sweep directory
    assert (out / "logs" / f"{TRIALS[0]}.log").read_text().count("iteration 3/3") == 1
    # a second start of a finished sweep runs nothing
    again = _sweep("--resume", str(out))
    assert "started" not in again and "2/2 trials finished" in again


def _rows(path):
    try:
        return max(0, len(path.read_text().splitlines()) - 1)
    except OSError:
        return 0


def _session_processes(sid):
    """Processes still in the session the killed sweep ran in (only processes this test started)."""
    left = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid:  # after the command: state, ppid, pgrp, session
            left.append(int(stat.parent.name))
    return left


def _kill_session(proc):
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    deadline = time.monotonic() + 60
    while _session_processes(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.5)
    for pid in _session_processes(proc.pid):  # Ray workers in process groups of their own, if any outlived it
        os.kill(pid, signal.SIGKILL)


def test_killed_sweep_resumes_to_the_same_metrics_bit_for_bit(straight, tmp_path):
    reference, _ = straight
    out = tmp_path / "cut"
    dirs = [out / "trials" / t for t in TRIALS]
    log = (tmp_path / "driver.log").open("w")
    proc = subprocess.Popen(
        _command("ci", "--out", str(out)), env=_env(), stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )
    try:
        deadline = time.monotonic() + LIMIT_S
        while True:
            finished = [d for d in dirs if (d / "evaluation.json").is_file()]
            midway = [d for d in dirs if _rows(d / "metrics.csv") >= 1 and not (d / "evaluation.json").is_file()]
            if finished and midway:
                break
            assert proc.poll() is None, (
                f"the sweep ended before it was interrupted: {(tmp_path / 'driver.log').read_text()}"
            )
            assert time.monotonic() < deadline, "the sweep did not get to mid-way in time"
            time.sleep(0.05)
    finally:
        _kill_session(proc)
        log.close()
    (done,), (cut,) = finished, midway
    assert not (cut / "evaluation.json").is_file(), "interrupted too late: the second trial had finished"
    kept = {
        p: p.stat().st_mtime_ns for p in (done / "metrics.csv", done / "evaluation.json", done / "policy.safetensors")
    }

    stdout = _sweep("--resume", str(out))
    assert f"trial {cut.name} started from" in stdout and f"trial {done.name} started" not in stdout
    assert {p: p.stat().st_mtime_ns for p in kept} == kept  # the finished trial was kept, not run again
    for trial in TRIALS:
        a, b = reference / "trials" / trial, out / "trials" / trial
        assert _comparable(a) == _comparable(b), trial
        ea = json.loads((a / "evaluation.json").read_text())["evaluations"]["as_trained"]
        eb = json.loads((b / "evaluation.json").read_text())["evaluations"]["as_trained"]
        assert ea["per_episode"] == eb["per_episode"] and ea["violations"] == eb["violations"]
        pa, _ = runs.load_final_policy(a)
        pb, _ = runs.load_final_policy(b)
        for key in pa:
            np.testing.assert_array_equal(pa[key], pb[key])
    with (out / "trials.csv").open(newline="") as f:
        assert [r["status"] for r in csv.DictReader(f)] == ["finished", "finished"]
