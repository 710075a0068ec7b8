"""deploy/reproduce.sh: `publish` copies what a report and a reader need, and nothing heavy."""

import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "deploy" / "reproduce.sh"


def _touch(root: Path, *paths: str) -> None:
    for rel in paths:
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(rel)


def test_publish_copies_results_and_leaves_state_behind(tmp_path):
    sweeps, out = tmp_path / "sweeps", tmp_path / "out"
    kept = [
        "repro_learners/sweep.yaml",
        "repro_learners/trials.csv",
        "repro_learners/logs/cpo,seed=123.log",
        "repro_learners/trials/cpo,seed=123/config.yaml",
        "repro_learners/trials/cpo,seed=123/metrics.csv",
        "repro_learners/trials/cpo,seed=123/evaluation.json",
        "repro_learners/trials/cpo,seed=123/policy.safetensors",
        "repro_learners/trials/cpo,seed=123/policy.json",
        "repro_shield/trials/cpo_shield,seed=1/metrics.csv",
    ]
    left = [
        "repro_learners/tune/run-1/experiment_state.json",
        "repro_learners/trials/cpo,seed=123/checkpoints/ckpt_000010.safetensors",
        "repro_learners/trials/cpo,seed=123/tb/events.out",
        "repro_learners/trials/cpo,seed=123/demos.npz",
        "repro_learners/trials/cpo,seed=123/curves.png",
        "other_sweep/trials.csv",  # not one of the reproduction's sweeps
    ]
    _touch(sweeps, *kept, *left)
    # Paths relative to the caller's directory, as a user types them.
    subprocess.run(["bash", str(SCRIPT), "publish", "sweeps", "out"], check=True, timeout=60, cwd=tmp_path)
    copied = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert copied == sorted(kept)
    assert all((out / rel).read_text() == rel for rel in kept)


@pytest.mark.parametrize("args", [[], ["publish", "only-one"], ["report"], ["nonsense"]])
def test_bad_usage_exits_2_with_the_usage(args):
    r = subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "usage:" in r.stderr


def test_report_without_sweeps_says_so(tmp_path):
    r = subprocess.run(["bash", str(SCRIPT), "report", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no sweep of repro_learners repro_shield repro_radii" in r.stderr
