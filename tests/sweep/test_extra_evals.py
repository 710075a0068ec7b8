"""A sweep file's `extra_evals` in a trial: the payload carries them, `evaluate_run` runs them after the usual
evaluations on fresh workers and writes evaluation.json once, last; a trial finished without them is kept.
Without Ray: the roll-outs are replaced by a recorder (the end-to-end test is in test_extra_evals_ray.py)."""

import json

import numpy as np
import pytest

from service.sweep import evaluate
from service.sweep.spec import expand, parse_sweep
from service.sweep.trial import execute_trial
from service.sweep.tune import payload

EVALS = {"plant_p0.2": ["env.plant_scale=0.2"], "plant_off": ["env.plant_scale=0.2", "shield.enabled=false"]}


def _trial(base="smoke", **fields):
    spec = parse_sweep({"name": "x", "base": base, "seeds": [7], **fields})
    (trial,) = expand(spec)
    return spec, trial


def test_the_trial_payload_carries_the_extra_evaluations(tmp_path):
    spec, trial = _trial(extra_evals=EVALS)
    p = payload(trial, tmp_path, spec)
    assert p["extra_evals"] == EVALS and list(p["extra_evals"]) == ["plant_p0.2", "plant_off"]
    assert json.loads(json.dumps(p)) == p  # Tune's param space: plain JSON
    spec, trial = _trial()
    assert payload(trial, tmp_path, spec)["extra_evals"] == {}


class _Pool:
    def __init__(self, calls):
        self.calls = calls

    def shutdown(self):
        self.calls.append("shutdown")


@pytest.fixture
def recorded(monkeypatch):
    """`evaluate_policy` replaced: each call is logged as (shield on?, plant scale, given the trial's pool?) and
    returns a summary holding those, so the test sees which config each evaluation ran under, and in what order."""
    calls = []

    def fake_evaluate_policy(config, params, episodes, pool=None):
        calls.append((config.shield.enabled, config.env.plant_scale, pool is not None))
        if config.env.plant_scale > 0 and not config.shield.enabled and calls[0] == "fail":
            raise RuntimeError("interrupted")
        return {"episodes": episodes, "shield": config.shield.enabled, "seed": config.seed}

    monkeypatch.setattr(evaluate, "evaluate_policy", fake_evaluate_policy)
    monkeypatch.setattr(evaluate.runs, "load_final_policy", lambda run_dir: ({"w": np.zeros(1)}, {}))
    return calls


def test_extra_evaluations_run_after_the_usual_ones_on_fresh_workers(recorded, tmp_path):
    spec, trial = _trial(base="cpo_shield", extra_evals=EVALS)
    out = evaluate.evaluate_run(trial.config, tmp_path, 3, _Pool(recorded), spec.extra_evals)
    # as trained on the trial's pool, then its CPUs given back once; every other evaluation starts its own workers
    assert recorded == [(True, 0.0, True), "shutdown", (False, 0.0, False), "shutdown", (True, 0.2, False),
                        "shutdown", (False, 0.2, False)]  # fmt: skip
    assert list(out["evaluations"]) == ["as_trained", "shield_off", "plant_p0.2", "plant_off"]
    assert out["evaluations"]["plant_p0.2"] == {
        "episodes": 3,
        "shield": True,
        "seed": 7,  # the run's seed: the same resets as the evaluation as trained
        "overrides": ["env.plant_scale=0.2"],
        "plant": {"scale": 0.2, "delay": 0, "seed": 0},
    }
    assert out["evaluations"]["plant_off"]["overrides"] == EVALS["plant_off"]
    assert json.loads((tmp_path / "evaluation.json").read_text()) == out
    assert not (tmp_path / "evaluation.json.tmp").exists()


def test_without_extra_evaluations_the_evaluation_is_as_before(recorded, tmp_path):
    spec, trial = _trial()
    out = evaluate.evaluate_run(trial.config, tmp_path, 3, _Pool(recorded), spec.extra_evals)
    assert recorded == [(False, 0.0, True)]  # unshielded: one evaluation, on the trial's pool (shut down by its owner)
    assert out == {"episodes": 3, "seed": 7, "evaluations": {"as_trained": {"episodes": 3, "shield": False, "seed": 7}}}
    assert evaluate.evaluate_run(trial.config, tmp_path, 3, None) == out  # the signature of before


def test_an_interrupted_extra_evaluation_leaves_the_trial_unfinished(recorded, tmp_path):
    recorded.append("fail")  # the last evaluation (shield off on the perturbed plant) raises
    _, trial = _trial(base="cpo_shield", extra_evals=EVALS)
    with pytest.raises(RuntimeError, match="interrupted"):
        evaluate.evaluate_run(trial.config, tmp_path, 3, None, EVALS)
    assert recorded[1:] == [(True, 0.0, False), (False, 0.0, False), (True, 0.2, False), (False, 0.2, False)]
    assert not (tmp_path / "evaluation.json").exists()  # so --resume evaluates it again, whole


def test_a_trial_finished_before_the_field_is_not_evaluated_again(tmp_path, monkeypatch):
    spec, trial = _trial(extra_evals=EVALS)
    p = payload(trial, tmp_path, spec)
    run_dir = tmp_path / "trials" / trial.id
    run_dir.mkdir(parents=True)
    done = {"episodes": 2, "seed": 7, "evaluations": {"as_trained": {"success_rate": 50.0, "violations": {
        "eq1": {"per_episode": 1.5}, "authors": {"per_episode": 0.5}}}}}  # fmt: skip
    (run_dir / "evaluation.json").write_text(json.dumps(done))
    monkeypatch.setenv("DEXSAFE_CACHE", p["demo_cache"])  # execute_trial sets it: restored after the test
    reports = []
    assert execute_trial(p, reports.append) == done
    assert reports == [
        {"eval/success_rate": 50.0, "eval/violations_eq1": 1.5, "eval/violations_authors": 0.5, "sweep/finished": 1.0}
    ]
    assert json.loads((run_dir / "evaluation.json").read_text()) == done
