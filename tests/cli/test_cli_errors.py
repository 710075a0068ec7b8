"""Every command on bad input: one line `dexsafe: ...` on stderr and exit code 2, never a traceback.

No test here starts Ray or steps MuJoCo: each input is refused before any work starts.
"""

import os
import pickle

import numpy as np
import pytest

from service.cli.main import main
from service.config import config_to_yaml, load_config
from service.training import runs


def _refused(capsys, argv, *fragments):  # type: ignore[no-untyped-def]
    assert main([str(a) for a in argv]) == 2
    captured = capsys.readouterr()
    err = captured.err
    assert err.startswith("dexsafe: ") and err.count("\n") == 1, err  # one line
    assert "Traceback" not in err + captured.out
    for fragment in fragments:
        assert fragment in err, err
    return err


class _Evil:
    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, ("echo pwned",))


@pytest.fixture
def run_dir(tmp_path):  # type: ignore[no-untyped-def]
    """A run directory with a valid config.yaml (and nothing else)."""
    d = tmp_path / "run"
    d.mkdir()
    (d / runs.CONFIG_FILE).write_text(config_to_yaml(load_config("smoke")))
    return d


def test_demo_pickles_that_are_refused_or_broken(tmp_path, capsys):  # type: ignore[no-untyped-def]
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps([{"observations": _Evil()}], protocol=4))
    err = _refused(capsys, ["train", "smoke", "--demos", evil, "--run-dir", tmp_path / "a"], "refusing to unpickle")
    assert "system" in err and str(evil) in err
    truncated = tmp_path / "cut.pickle"
    truncated.write_bytes(pickle.dumps([{"observations": np.zeros((3, 39))}], protocol=4)[:40])
    _refused(capsys, ["train", "smoke", "--demos", truncated, "--run-dir", tmp_path / "b"], "not a readable pickle")
    wrong = tmp_path / "ints.pkl"
    wrong.write_bytes(pickle.dumps([1, 2, 3], protocol=4))
    _refused(capsys, ["train", "smoke", "--demos", wrong, "--run-dir", tmp_path / "c"], "a list of dicts")
    assert not any((tmp_path / x).exists() for x in "abc")  # nothing written


def test_a_broken_npz_demo_file(tmp_path, capsys):  # type: ignore[no-untyped-def]
    bad = tmp_path / "cut.npz"
    bad.write_bytes(b"PK\x03\x04" + b"\x00" * 40)
    _refused(capsys, ["train", "smoke", "--demos", bad, "--run-dir", tmp_path / "r"], "unreadable npz", str(bad))


def test_yaml_files_with_syntax_errors_missing_or_folders(tmp_path, capsys):  # type: ignore[no-untyped-def]
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: x\nlearner:\n  algorithm: [cpo\n")
    for command in ("config", "train", "rollout"):
        _refused(capsys, [command, broken], "not valid YAML", "line ")
    _refused(capsys, ["config", tmp_path / "missing.yaml"], "does not exist")
    _refused(capsys, ["config", tmp_path], "is a directory")
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    _refused(capsys, ["config", binary], "not UTF-8")
    _refused(capsys, ["config", "cpo", "--set", "learner.policy_hidden=[1,"], "cannot parse value")


def test_eval_on_bad_run_directories(tmp_path, run_dir, capsys):  # type: ignore[no-untyped-def]
    _refused(capsys, ["eval", tmp_path / "does-not-exist"], "does not exist")
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    _refused(capsys, ["eval", a_file], "is a file")
    empty = tmp_path / "empty"
    empty.mkdir()
    _refused(capsys, ["eval", empty], "not a dexsafe run directory")
    _refused(capsys, ["eval", run_dir], "no final policy")
    (run_dir / runs.CONFIG_FILE).write_text("seed: [1\n")
    _refused(capsys, ["eval", run_dir], "not valid YAML")


def test_eval_with_a_policy_file_of_the_wrong_kind(run_dir, capsys):  # type: ignore[no-untyped-def]
    """A learner checkpoint where the final policy should be: refused by its header, naming the file."""
    from learner.config import LearnerConfig
    from learner.learner import Learner

    arrays, meta = Learner(39, 30, LearnerConfig(), seed=0).state_dict()
    ckpt = runs.save_checkpoint(run_dir, 1, arrays, meta, {"iteration": 1, "samples": 0})
    (run_dir / runs.POLICY_FILE).write_bytes(ckpt.read_bytes())
    _refused(capsys, ["eval", run_dir], "unreadable", runs.POLICY_FILE)
    (run_dir / runs.POLICY_FILE).write_bytes(b"\x00" * 5)
    _refused(capsys, ["eval", run_dir], "unreadable")


def test_resume_on_bad_run_directories(tmp_path, run_dir, capsys):  # type: ignore[no-untyped-def]
    _refused(capsys, ["train", "--resume", tmp_path / "nope"], "does not exist")
    before = (run_dir / runs.CONFIG_FILE).read_text()
    _refused(capsys, ["train", "--resume", run_dir, "--set", "iterations=5"], "no checkpoint")
    assert (run_dir / runs.CONFIG_FILE).read_text() == before  # refused before config.yaml was rewritten
    _refused(capsys, ["train", "smoke", "--resume", run_dir], "give no CONFIG")


def test_train_into_a_file_or_a_used_directory(tmp_path, run_dir, capsys):  # type: ignore[no-untyped-def]
    a_file = tmp_path / "file"
    a_file.write_text("x")
    _refused(capsys, ["train", "smoke", "--run-dir", a_file], "is a file")
    _refused(capsys, ["train", "smoke", "--run-dir", run_dir], "not empty", "--resume")


def test_plot_on_bad_inputs(tmp_path, run_dir, capsys):  # type: ignore[no-untyped-def]
    _refused(capsys, ["plot", tmp_path / "nope"], "does not exist")
    _refused(capsys, ["plot", run_dir], "no metrics.csv")
    (run_dir / runs.METRICS_FILE).write_text("a,b\n1,2\n")
    _refused(capsys, ["plot", run_dir], "no column", "rollout/success_rate")
    (run_dir / runs.METRICS_FILE).write_text("samples,rollout/success_rate,rollout/violations_per_episode\n1,0,0\n")
    _refused(capsys, ["plot", run_dir, "--paper-log", tmp_path / "missing.csv"], "no such file")
    wrong_log = tmp_path / "log.csv"
    wrong_log.write_text("x,y\n1,2\n")
    _refused(capsys, ["plot", run_dir, "--paper-log", wrong_log], "no column", "num_samples")


def test_demos_refuses_an_output_it_cannot_write_before_generating(tmp_path, capsys):  # type: ignore[no-untyped-def]
    _refused(capsys, ["demos", "--out", tmp_path / "no" / "such" / "demos.npz"], "does not exist")
    _refused(capsys, ["demos", "--out", tmp_path / "demos.pkl"], ".npz or .safetensors")


def test_eval_writes_one_file_per_setting():
    """The shield on and off and each perturbed plant get their own eval file (issue 35: they overwrote one another)."""
    from service.cli.main import eval_suffix
    from service.config import load_config

    assert eval_suffix(load_config("cpo")) == ""
    assert eval_suffix(load_config("cpo", ["shield.enabled=true"])) == "_shield"
    perturbed = ["env.plant_scale=0.2", "env.plant_delay=1", "env.plant_seed=3"]
    assert eval_suffix(load_config("cpo", perturbed)) == "_plant_p0.2_k1_s3"
    assert eval_suffix(load_config("cpo", [*perturbed, "shield.enabled=true"])) == "_shield_plant_p0.2_k1_s3"


def test_a_reader_that_stops_reading_is_no_error():
    """`dexsafe config cpo | head -1`: the pipe's reader is gone before dexsafe writes. No message, no traceback,
    and the shell's status for a command cut off by its pipe (141)."""
    import subprocess
    import sys

    read_end, write_end = os.pipe()
    os.close(read_end)  # every write to the pipe now fails with EPIPE
    try:
        r = subprocess.run(
            [sys.executable, "-m", "service.cli", "config", "cpo"],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=120,
        )
    finally:
        os.close(write_end)
    assert r.returncode == 141 and r.stderr == "", r.stderr
