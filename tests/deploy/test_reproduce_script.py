"""deploy/reproduce.sh: `publish` copies what a report and a reader need, nothing heavy but an unfinished trial's
resume point."""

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
    assert _files(out) == sorted(kept)
    assert all((out / rel).read_text() == rel for rel in kept)


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def test_publish_keeps_only_the_newest_checkpoint_of_an_unfinished_trial_until_it_finishes(tmp_path):
    sweeps, out = tmp_path / "sweeps", tmp_path / "out"
    trial = "repro_learners/trials/trpo,seed=123"
    _touch(sweeps, f"{trial}/metrics.csv", f"{trial}/checkpoints/ckpt_000010.safetensors",
           f"{trial}/checkpoints/ckpt_000020.safetensors")  # fmt: skip
    publish = ["bash", str(SCRIPT), "publish", str(sweeps), str(out)]
    subprocess.run(publish, check=True, timeout=60)
    assert _files(out) == [f"{trial}/checkpoints/ckpt_000020.safetensors", f"{trial}/metrics.csv"]
    # Later: a newer checkpoint replaces the older one in OUT.
    _touch(sweeps, f"{trial}/checkpoints/ckpt_000030.safetensors")
    subprocess.run(publish, check=True, timeout=60)
    assert _files(out) == [f"{trial}/checkpoints/ckpt_000030.safetensors", f"{trial}/metrics.csv"]
    # Finished: the resume point goes, the results stay.
    _touch(sweeps, f"{trial}/evaluation.json", f"{trial}/policy.safetensors")
    subprocess.run(publish, check=True, timeout=60)
    assert _files(out) == [f"{trial}/{f}" for f in ("evaluation.json", "metrics.csv", "policy.safetensors")]


def test_restore_copies_the_published_sweeps_a_new_machine_lacks_and_keeps_those_it_has(tmp_path):
    """Published on one machine, restored on another: what `run` resumes from (an unfinished trial's checkpoint)."""
    sweeps, out, fresh = tmp_path / "sweeps", tmp_path / "out", tmp_path / "fresh"
    trial = "binding_pid/trials/trpo_pid,seed=1"
    _touch(sweeps, "binding_pid/trials.csv", f"{trial}/metrics.csv", f"{trial}/checkpoints/ckpt_000140.safetensors",
           "exp3/trials.csv", "exp3/trials/cpo,seed=123/evaluation.json")  # fmt: skip
    subprocess.run(["bash", str(SCRIPT), "publish", str(sweeps), str(out)], check=True, timeout=60)
    _touch(out, "robustness/cells.json", "report/report.md")  # not sweeps: not restored
    _touch(fresh, "exp3/trials.csv")  # newer here than the published copy
    (fresh / "exp3" / "trials.csv").write_text("newer")
    r = subprocess.run(["bash", str(SCRIPT), "restore", str(out), str(fresh)], capture_output=True, text=True,
                       check=True, timeout=60)  # fmt: skip
    restored = [f"{trial}/checkpoints/ckpt_000140.safetensors", f"{trial}/metrics.csv", "binding_pid/trials.csv"]
    assert _files(fresh) == sorted([*restored, "exp3/trials.csv"])
    assert (fresh / "exp3" / "trials.csv").read_text() == "newer"
    assert "binding_pid restored" in r.stdout and "exp3 exists: kept" in r.stdout


@pytest.mark.parametrize("args", [[], ["publish", "only-one"], ["restore", "only-one"], ["report"], ["nonsense"]])
def test_bad_usage_exits_2_with_the_usage(args):
    r = subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "usage:" in r.stderr


def test_report_without_sweeps_says_so(tmp_path):
    r = subprocess.run(["bash", str(SCRIPT), "report", str(tmp_path)], capture_output=True, text=True, timeout=60)
    sweeps = "repro_learners shield_learner_action repro_radii repro_shield shield_near"  # the reproduction's queue
    # issues 34 and 35's
    sweeps += " binding_honest shield_brake binding_trpo exp3 exp4 binding_margin binding_pid binding_lag binding_mixed"
    sweeps += " binding_cpo binding"
    assert r.returncode == 2 and f"no sweep of {sweeps} in" in r.stderr


def test_an_unknown_queue_is_refused_before_anything_runs(tmp_path):
    r = subprocess.run(
        ["bash", str(SCRIPT), "run", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
        env={"PATH": "/usr/bin:/bin", "DEXSAFE_QUEUE": "nope"},
    )
    assert r.returncode == 2 and "DEXSAFE_QUEUE must be repro or binding" in r.stderr
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("with_robustness", [False, True])
def test_report_adds_the_robustness_benchmark_when_out_has_its_files(tmp_path, with_robustness):
    out = tmp_path / "out"
    (out / "binding").mkdir(parents=True)
    if with_robustness:
        _touch(out, "robustness/cells.json")
    fake = tmp_path / "dexsafe"
    fake.write_text(f'#!/bin/sh\necho "$@" > {tmp_path / "args"}\n')
    fake.chmod(0o755)
    r = subprocess.run(["bash", str(SCRIPT), "report", str(out)], capture_output=True, text=True, timeout=60,
                       env={"PATH": "/usr/bin:/bin", "DEXSAFE": str(fake)})  # fmt: skip
    assert r.returncode == 0, r.stderr
    args = (tmp_path / "args").read_text().split()
    assert args[:2] == ["report", str(out / "binding")] and args[args.index("--out") + 1] == str(out / "report")
    assert (args[-2:] == ["--robustness", str(out / "robustness")]) == with_robustness
    assert ("--robustness" in args) == with_robustness
