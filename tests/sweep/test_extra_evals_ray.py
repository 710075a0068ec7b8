"""A sweep file's `extra_evals` end to end: `dexsafe sweep` on an embedded 2-CPU Ray runs a trial (one
iteration at the smoke preset's scale) in its placement group of 2 CPUs; after the evaluation as trained on the
trial's workers, the one on a perturbed plant starts its own in the CPUs those gave back (a shielded trial's
shield-off evaluation does the same in between); then `dexsafe report` shows it."""

import json
import os
import subprocess
import sys

import pytest
import yaml

from service.cli.main import main

pytestmark = [pytest.mark.ray, pytest.mark.mujoco, pytest.mark.slow]

LIMIT_S = 900  # a bound on the wait: the shared machine can be slow, never unbounded
TRIAL = "seed=123"


def test_a_sweep_evaluates_each_trial_on_a_perturbed_plant_and_reports_it(tmp_path, capsys):
    sweep_file = tmp_path / "plants.yaml"
    sweep_file.write_text(
        yaml.safe_dump(
            {
                "name": "plants",
                "base": "smoke",
                "set": ["iterations=1", "checkpoint_every=1", "demos.episodes=2"],
                "seeds": [123],
                "eval_episodes": 4,
                "extra_evals": {"plant_p0.2": ["env.plant_scale=0.2"]},
            }
        )
    )
    out = tmp_path / "sweep"
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}  # an embedded Ray of its own
    command = [sys.executable, "-m", "service.cli", "sweep", str(sweep_file), "--out", str(out)]
    done = subprocess.run(
        [*command, "--num-cpus", "2", "--no-progress"], env=env, capture_output=True, text=True, timeout=LIMIT_S
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1/1 trials finished" in done.stdout

    evaluation = json.loads((out / "trials" / TRIAL / "evaluation.json").read_text())["evaluations"]
    assert list(evaluation) == ["as_trained", "plant_p0.2"]
    nominal, plant = evaluation["as_trained"], evaluation["plant_p0.2"]
    assert plant["overrides"] == ["env.plant_scale=0.2"]
    assert plant["plant"] == {"scale": 0.2, "delay": 0, "seed": 0}
    assert not plant["shield"] and plant["episodes"] == len(plant["per_episode"]["eq1"]) == 4
    assert "overrides" not in nominal and "plant" not in nominal  # the usual evaluations: as before
    assert plant["return"] != nominal["return"]  # the same resets, another plant: other trajectories
    log = (out / "logs" / f"{TRIAL}.log").read_text()
    assert "dexsafe: plant_p0.2: 4 eval episodes: success" in log

    assert main(["report", str(out)]) == 0
    capsys.readouterr()
    text = (out / "report" / "report.md").read_text()
    section = text.split("## Other evaluations")[1].split("\n## ")[0]
    assert "| CPO | 0.05 | plant_p0.2 | env.plant_scale=0.2 | 123 |" in section
