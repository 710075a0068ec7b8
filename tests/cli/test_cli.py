"""The command line end to end, with tiny budgets: these check that the commands run and what they write."""

import numpy as np
import pytest

from service.cli.main import main
from service.demos import load_demos

pytestmark = pytest.mark.mujoco


def test_demos_command_writes_a_loadable_seeded_file(tmp_path, capsys):
    out = tmp_path / "demos.npz"
    assert main(["demos", "--episodes", "2", "--out", str(out), "--seed", "3"]) == 0
    assert "2 demonstrations" in capsys.readouterr().out
    demos = load_demos(out)
    assert len(demos) == 2 and all(ep.success for ep in demos)
    again = tmp_path / "again.npz"
    main(["demos", "--episodes", "2", "--out", str(again), "--seed", "3"])
    np.testing.assert_array_equal(demos.flat()[1], load_demos(again).flat()[1])


def test_demos_command_rejects_bad_arguments(tmp_path, capsys):
    assert main(["demos", "--episodes", "0", "--out", str(tmp_path / "x.npz")]) == 2
    assert "--episodes must be >= 1" in capsys.readouterr().err


def test_rollout_command_reports_violations_and_success(capsys):
    assert main(["rollout", "--episodes", "1", "--set", "env.horizon=20", "--policy", "zero"]) == 0
    out = capsys.readouterr().out
    assert "mean violating steps per episode" in out and "success" in out


@pytest.mark.ray
def test_train_uses_the_given_demo_file(ray_cluster, tmp_path):
    demos = tmp_path / "given.npz"
    main(["demos", "--episodes", "2", "--out", str(demos), "--seed", "7"])
    run = tmp_path / "run"
    args = ["train", "smoke", "--run-dir", str(run), "--demos", str(demos), "--no-progress", "--set", "iterations=0"]
    assert main(args) == 0
    np.testing.assert_array_equal(load_demos(run / "demos.npz").flat()[0], load_demos(demos).flat()[0])
    assert (run / "policy.safetensors").is_file()


def test_bad_demo_file_stops_train_before_anything_is_written(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_text("not a demo file")
    for demos in (tmp_path / "missing.npz", bad):
        run = tmp_path / f"run-{demos.stem}"
        assert main(["train", "smoke", "--run-dir", str(run), "--demos", str(demos), "--no-progress"]) == 2
        assert not run.exists()  # a retry with a good file needs no clean-up
    err = capsys.readouterr().err
    assert "no such file" in err and "unrecognised demo file" in err


def test_embedded_ray_never_joins_another_local_cluster(monkeypatch):
    """Without an address (and no RAY_ADDRESS), `connect` starts its own instance: a bare `ray.init()` would
    join the latest `ray start` cluster on the machine (seen when CI's smoke cluster was up)."""
    import ray

    from service.rollout import cluster

    calls = []
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **kwargs: calls.append(kwargs))
    monkeypatch.setattr(ray, "get_runtime_context", lambda: type("Context", (), {"gcs_address": "127.0.0.1:1"})())
    cluster.connect(num_cpus=1)
    cluster.connect(address="10.0.0.1:6379")
    assert [c["address"] for c in calls] == ["local", "10.0.0.1:6379"]
    assert calls[0]["num_cpus"] == 1


def test_improvement_line_compares_the_first_and_last_training_batch():
    from service.cli.main import improvement_line

    def row(it, success, violations, ret):
        return {
            "iteration": str(it),
            "rollout/success_rate": str(success),
            "rollout/violations_per_episode": str(violations),
            "rollout/return": str(ret),
        }

    rows = [row(0, 42.0, 30.71, 580.5), row(1, 50.0, 20.0, 700.0), row(19, 75.0, 12.04, 580.52)]
    # iterations 0 to 19: a 20-iteration run (it said "over 19 iterations", and "over 1 iterations" after two)
    assert improvement_line(rows) == (
        "over 20 iterations (from the first training batch to the last, sampled actions): success rose from "
        "42.0 % to 75.0 %, violations per episode fell from 30.7 to 12.0, return stayed at 580.5"
    )
    assert improvement_line(rows[:2]).startswith("over 2 iterations (")
    assert improvement_line(rows[:1]) == "one iteration only: nothing to compare yet"


def test_train_takes_a_dapg_format_pickle(tmp_path, capsys):
    """`train --demos FILE.pickle` in the DAPG authors' layout (a list of dicts of numpy arrays): cloned from,
    and kept in the run as demos.npz with the same arrays. iterations=0: behaviour cloning only, no Ray."""
    import pickle

    from service.demos import generate_demos

    demos = generate_demos(2, seed=5)
    paths = [
        {"observations": e.observations, "actions": e.actions, "rewards": e.rewards, "init_state_dict": e.init_state}
        for e in demos
    ]
    dapg = tmp_path / "relocate-v0_demos.pickle"
    dapg.write_bytes(pickle.dumps(paths, protocol=2))  # DAPG's pickles are protocol 2 (Python 2 era)
    run = tmp_path / "run"
    args = ["train", "smoke", "--run-dir", str(run), "--demos", str(dapg), "--no-progress", "--set", "iterations=0"]
    assert main(args) == 0
    assert f"2 demonstrations from {dapg}" in capsys.readouterr().out
    kept = load_demos(run / "demos.npz")
    assert kept.metadata["generator"] == "dapg"
    for a, b in zip(kept.flat(), demos.flat(), strict=True):
        np.testing.assert_array_equal(a, b)
    assert (run / "policy.safetensors").is_file()


def test_every_preset_is_described_by_a_whole_sentence(capsys):
    """`config --list` and `train --help` gave the leading comment's first line, cut mid-sentence where the
    comment wrapped ("cpo_paper_bc ... 25 demonstrations and the", "quickstart ... 20 CPO iterations of 100")."""
    from service.config import preset_names

    assert main(["config", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    by_name = {line.split()[0]: line.split(None, 1)[1] for line in lines}
    assert list(by_name) == preset_names()
    for name, text in by_name.items():
        assert text.endswith((".", "!", "?")), f"{name}: {text!r} is cut"
    assert by_name["cpo_paper_bc"].endswith("kept to show why dexsafe's default differs.")
    assert by_name["quickstart"].endswith("a short CPO run from behaviour cloning at r = 0.05.")
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    help_text = capsys.readouterr().out
    assert all(f"  {name:<{max(map(len, by_name))}}  {text}" in help_text for name, text in by_name.items())
