"""The `ci` sweep end to end on Ray Tune, as `dexsafe sweep` processes with an embedded 2-CPU Ray: a trial's
process killed (Tune retries it), then the driver and its Ray killed mid-sweep, then `--resume`; the result
against the same trials run straight through, in this process."""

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
import torch

from service.sweep.spec import expand, load_sweep, parse_sweep
from service.sweep.trial import execute_trial
from service.sweep.tune import payload
from service.training import runs
from service.training.metrics import read_metrics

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
def reference(ray_cluster, tmp_path_factory):
    """The ci sweep's trials run straight through by the trial code itself, without Tune, in this process."""
    out = tmp_path_factory.mktemp("reference")
    spec = load_sweep("ci")
    threads = torch.get_num_threads()
    reports = []
    try:
        for trial in expand(spec):
            execute_trial(payload(trial, out, spec), reports.append)
    finally:
        torch.set_num_threads(threads)
    assert [r["sweep/iterations_done"] for r in reports if not r["sweep/finished"]] == [1, 2, 3, 1, 2, 3]
    return out


def _rows(path):
    try:
        return max(0, len(path.read_text().splitlines()) - 1)
    except OSError:
        return 0


def _session_processes(sid, cmdline=""):
    """Processes in the session the sweep runs in (only processes this test started), their command line
    starting with `cmdline`."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            command = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if int(fields[3]) == sid and command.startswith(cmdline):  # after the command: state, ppid, pgrp, session
            found.append(int(stat.parent.name))
    return found


def _wait_for(proc, log, condition, what):
    deadline = time.monotonic() + LIMIT_S
    while not condition():
        assert proc.poll() is None, f"the sweep ended before {what}: {log.read_text()}"
        assert time.monotonic() < deadline, f"the sweep did not get to {what} in time"
        time.sleep(0.02)


def _kill_session(proc):
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    deadline = time.monotonic() + 60
    while _session_processes(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.5)
    for pid in _session_processes(proc.pid):  # Ray workers in process groups of their own, if any outlived it
        os.kill(pid, signal.SIGKILL)


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """The first trial's process killed after its first iteration (Tune retries it), then the driver killed while
    a trial is mid-way, then `--resume`. Returns the sweep directory, both drivers' output and what was kept."""
    tmp = tmp_path_factory.mktemp("interrupted")
    out = tmp / "cut"
    dirs = [out / "trials" / t for t in TRIALS]
    log_path = tmp / "driver.log"
    log = log_path.open("w")
    proc = subprocess.Popen(
        _command("ci", "--out", str(out)), env=_env(), stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )

    def started():
        return any(_rows(d / "metrics.csv") >= 1 for d in dirs)

    def midway():
        finished = [d for d in dirs if (d / "evaluation.json").is_file()]
        going = [d for d in dirs if _rows(d / "metrics.csv") >= 1 and not (d / "evaluation.json").is_file()]
        return (finished, going) if finished and going else None

    try:
        _wait_for(proc, log_path, started, "its first iteration")
        trainables = _session_processes(proc.pid, "ray::ImplicitFunc")  # the trial's process (Tune's trainable)
        assert len(trainables) == 1, trainables
        os.kill(trainables[0], signal.SIGKILL)
        _wait_for(proc, log_path, lambda: "retrying from its last checkpoint" in log_path.read_text(), "a retry")
        _wait_for(proc, log_path, midway, "mid-way through a trial")
        (done,), (cut,) = midway()
    finally:
        _kill_session(proc)
        log.close()
    assert not (cut / "evaluation.json").is_file(), "interrupted too late: the second trial had finished"
    kept = {
        p: p.stat().st_mtime_ns for p in (done / "metrics.csv", done / "evaluation.json", done / "policy.safetensors")
    }
    resumed = _sweep("--resume", str(out))
    return out, log_path.read_text(), resumed, done.name, cut.name, kept


def test_ci_sweep_end_to_end_through_a_crash_and_a_resume(interrupted):
    out, crashed, resumed, done, cut, kept = interrupted
    assert f"trial {TRIALS[0]} failed (retry 1 of 2): " in crashed
    assert f"trial {cut} started from" in resumed and f"trial {done} started" not in resumed
    assert "6/6 iterations (100 %)" in resumed and "2/2 trials finished" in resumed
    assert {p: p.stat().st_mtime_ns for p in kept} == kept  # the finished trial was kept, not run again
    with (out / "trials.csv").open(newline="") as f:
        index = list(csv.DictReader(f))
    assert [r["trial"] for r in index] == list(TRIALS)
    assert [r["learner.algorithm"] for r in index] == ["cpo", "trpo"]
    assert all(r["status"] == "finished" and r["iterations_done"] == "3" for r in index)
    for trial, row in zip(TRIALS, index, strict=True):
        run_dir = out / "trials" / trial
        assert len(read_metrics(run_dir)) == 3  # cut back to the checkpoint on resume: no row twice
        assert (run_dir / "policy.safetensors").is_file() and (run_dir / "tb").is_dir()
        assert runs.read_config(run_dir).name == trial
        evaluation = json.loads((run_dir / "evaluation.json").read_text())["evaluations"]["as_trained"]
        assert evaluation["episodes"] == 8 and len(evaluation["per_episode"]["authors"]) == 8
        # the index shows the evaluation's numbers, both counts
        assert float(row["eval_violations_eq1"]) == pytest.approx(evaluation["violations"]["eq1"]["per_episode"])
        assert float(row["eval_violations_authors"]) == pytest.approx(
            evaluation["violations"]["authors"]["per_episode"]
        )
    assert (out / "tune" / "run-1").is_dir() and (out / "tune" / "run-2").is_dir()  # Tune's storage: in here
    # a finished sweep started again runs nothing
    again = _sweep("--resume", str(out))
    assert "started" not in again and "2/2 trials finished" in again


def _comparable(run_dir):
    rows = read_metrics(run_dir)
    return [{k: v for k, v in r.items() if not k.startswith(TIMING)} for r in rows]


def test_crashed_and_resumed_trials_end_as_if_run_straight_through(interrupted, reference):
    out = interrupted[0]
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


def test_shield_only_trial_is_evaluated_with_the_shield_on_and_off(ray_cluster, tmp_path):
    """The BC policy under the shield alone (no iteration): both evaluations from the same resets, the second
    on new workers in the CPUs the first ones gave back (the embedded Ray has 2, both workers need 1)."""
    spec = parse_sweep(
        {
            "name": "sh",
            "base": "shield_only",
            "set": ["env.horizon=30", "rollout.envs_per_worker=4", "demos.episodes=2"],
            "seeds": [5],
            "eval_episodes": 8,
        }
    )
    (trial,) = expand(spec)
    threads = torch.get_num_threads()
    try:
        evaluation = execute_trial(payload(trial, tmp_path, spec), lambda result: None)
    finally:
        torch.set_num_threads(threads)
    on, off = evaluation["evaluations"]["as_trained"], evaluation["evaluations"]["shield_off"]
    assert (on["shield"], off["shield"]) == (True, False)
    assert on["episodes"] == off["episodes"] == 8
    assert on["shield_metrics"] is not None and off["shield_metrics"] is None
    # the BC policy leaves the 5 cm cylinder without the shield; with it, (almost) never
    assert off["violations"]["eq1"]["per_episode"] > 5 * on["violations"]["eq1"]["per_episode"]
    assert not (tmp_path / "trials" / trial.id / "metrics.csv").exists()  # no iteration: no metrics row
