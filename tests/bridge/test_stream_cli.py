"""The publisher's sources (a run's checkpoints and final policy) and the command line's refusals."""

from __future__ import annotations

import numpy as np
import pytest
from bridge_helpers import make_policy, write_run

from service.bridge.publisher import RunFollower, VersionStore
from service.cli.main import main


def test_follower_finds_each_checkpoint_then_the_final_policy(tmp_path):
    """A run trained for 0 iterations on given demonstrations: checkpoint 0 (the cloned policy) and the final
    policy are the same policy; each file is reported once, and again only when it is rewritten."""
    from service.config import load_config
    from service.training.driver import train

    config = load_config("smoke", ["iterations=0", "bc.epochs=1"])
    rng = np.random.default_rng(0)
    demos = (rng.normal(size=(64, 39)), rng.uniform(-1, 1, size=(64, 30)))
    run_dir = tmp_path / "run"
    train(config, run_dir, demos=demos, progress=False)
    follower = RunFollower(run_dir)
    found = follower.new_policies()
    assert [s.origin.rsplit("/", 1)[-1] for s in found] == ["ckpt_000000.safetensors", "policy.safetensors"]
    checkpoint, final = found
    assert checkpoint.metadata["iteration"] == final.metadata["iteration"] == 0
    assert checkpoint.metadata["constraint"] == final.metadata["constraint"]
    for name, value in final.params.items():
        np.testing.assert_array_equal(checkpoint.params[name], value)
    assert follower.new_policies() == []
    write_run(run_dir, *make_policy(seed=1))
    again = follower.new_policies()
    assert len(again) == 1 and again[0].origin.endswith("policy.safetensors")


def test_version_store_round_trip_and_refusal(tmp_path):
    store = VersionStore(tmp_path / "s" / "robot.json")
    assert store.load() == (0, "")
    store.save(4, "ab")
    assert store.load() == (4, "ab")
    store.path.write_text("{not json")
    with pytest.raises(ValueError, match="move it away"):
        store.load()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["bridge", "--robot", "r1"], "no HMAC key"),
        (["bridge", "--robot", "bad/name", "--insecure"], "robot"),
        (["bridge", "--robot", "r1", "--insecure", "--set", "watchdog_s=-1"], "watchdog_s"),
        (["bridge", "--robot", "r1", "--insecure", "--set", "nonsense=1"], "unknown key 'nonsense'"),
        (["stream", "/nonexistent/run", "--robot", "r1", "--insecure"], "not a dexsafe run directory"),
        (["robot-sim", "--robot", "r1", "--set", "rate_hz=0"], "rate_hz"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, message, capsys, monkeypatch):
    monkeypatch.delenv("DEXSAFE_BRIDGE_KEY", raising=False)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("dexsafe: ") and message in err, err
