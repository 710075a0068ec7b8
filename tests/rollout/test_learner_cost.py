"""shield.learner_cost: the cost the learner trains on is Eq. 1's (default) or the shield's intervention.

With 'intervention' the learner's cost at a step is c (constraint.penalty) where the shield changed the action
(status not INACTIVE) and 0 elsewhere; what the records and metrics call violations and cost stay Eq. 1's.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from learner.config import LearnerConfig
from learner.learner import Learner
from learner.networks import NumpyPolicy
from service.config import ConfigError, load_config
from service.rollout.runner import RolloutRunner, episode_seeds
from service.task.env import ACT_DIM, OBS_DIM, ConstrainedRelocateEnv
from service.task.shielded import ShieldedEnv
from service.training import runs
from service.training.driver import _config_digest_for_resume, _digest_matches
from shield.status import ShieldStatus

INA, PRO, REC, FAL = ShieldStatus.INACTIVE, ShieldStatus.PROJECTED, ShieldStatus.RECOVERING, ShieldStatus.FALLBACK

#: Two scripted episodes of 5 steps: the shield's status and Eq. 1's violated constraints (0, 1 or 2) per step.
SCRIPTS = (
    ((INA, PRO, INA, REC, FAL), (0, 0, 1, 2, 2)),
    ((PRO, PRO, INA, INA, INA), (1, 0, 0, 0, 0)),
)


class ScriptedEnv:
    """A stand-in for `BatchedRelocateEnv` that plays a script per episode (chosen by its reset seed): the shield's
    status and the violations of each step, nothing else. A parked row's status is PROJECTED, which no episode may
    pick up."""

    def __init__(self, num_envs: int, shield_config, penalty: float, scripts: dict[int, tuple], horizon: int):
        K = num_envs
        self.shield_config, self.penalty, self.scripts, self.horizon = shield_config, penalty, scripts, horizon
        self.task = SimpleNamespace(
            steps=np.zeros(K, np.int64), reward=np.zeros(K), cost=np.zeros(K), truncated=np.zeros(K, np.bool_),
            episode_success=np.zeros(K, np.bool_), nonfinite=np.zeros(K, np.int64),
            violations_total=np.zeros(K, np.int64), violating_steps=np.zeros(K, np.int64),
            constrained_steps=np.zeros(K, np.int64),
        )  # fmt: skip
        self.obs = np.zeros((K, OBS_DIM))
        self.executed = np.zeros((K, ACT_DIM))
        self.live = np.zeros(K, np.bool_)
        self.shield_codes = np.zeros(K, np.int64)
        self.script: list[tuple] = [((), ())] * K

    def reset(self, k: int, seed: int) -> None:
        self.script[k] = self.scripts[seed]
        for name in ("steps", "violations_total", "violating_steps", "constrained_steps"):
            getattr(self.task, name)[k] = 0
        self.live[k] = True

    def park(self, k: int) -> None:
        self.live[k] = False
        self.shield_codes[k] = PRO

    def step(self, actions) -> None:
        task = self.task
        self.executed[:] = actions
        for k in np.flatnonzero(self.live).tolist():
            t = task.steps[k]
            codes, violations = self.script[k]
            self.shield_codes[k] = codes[t]
            task.cost[k] = self.penalty * violations[t]
            task.reward[k] = 1.0
            task.violations_total[k] += violations[t]
            task.violating_steps[k] += violations[t] > 0
            task.constrained_steps[k] += 1
            task.steps[k] = t + 1
            task.truncated[k] = t + 1 == self.horizon

    def take_physics_seconds(self) -> float:
        return 0.0

    def reset_telemetry(self) -> None:
        return None


def _scripted_run(learner_cost: str, penalty: float = 0.5):
    """Three episodes (scripts 0, 1, 0) on two scripted environments: the third refills environment 0 while
    environment 1 is parked."""
    overrides = ["env.horizon=5", f"constraint.penalty={penalty}"]
    shielded = load_config(None, [*overrides, "shield.enabled=true", f"shield.learner_cost={learner_cost}"])
    runner = RolloutRunner(load_config(None, overrides), num_envs=2)  # unshielded: no shield to build
    scripts = {episode_seeds(shielded.seed, 0, i)[0]: SCRIPTS[i % 2] for i in range(3)}
    runner.config, runner.env = shielded, ScriptedEnv(2, shielded.shield, penalty, scripts, 5)  # type: ignore[assignment]
    params = Learner(OBS_DIM, ACT_DIM, LearnerConfig(), seed=0).numpy_params()
    return runner.run(params, 0, [0, 1, 2]).records


def test_intervention_cost_by_hand():
    # c = 0.5. Script 0: statuses I P I R F -> learner's costs 0, .5, 0, .5, .5 (1.5 in all); violations
    # 0 0 1 2 2 -> Eq. 1's costs 0, 0, .5, 1, 1 (2.5). Script 1: P P I I I -> .5, .5, 0, 0, 0 (1.0); violations
    # 1 0 0 0 0 -> Eq. 1's .5 (0.5).
    records = _scripted_run("intervention")
    learned = [r.episode.costs.tolist() for r in records]
    assert learned == [[0, 0.5, 0, 0.5, 0.5], [0.5, 0.5, 0, 0, 0], [0, 0.5, 0, 0.5, 0.5]]
    assert [r.cost for r in records] == [2.5, 0.5, 2.5]  # Eq. 1's, as the metrics report it
    assert [(r.violations, r.violating_steps) for r in records] == [(5, 3), (1, 1), (5, 3)]


def test_violation_cost_by_hand_is_eq1():
    records = _scripted_run("violation")
    assert [r.episode.costs.tolist() for r in records] == [[0, 0, 0.5, 1, 1], [0.5, 0, 0, 0, 0], [0, 0, 0.5, 1, 1]]
    assert [r.cost for r in records] == [2.5, 0.5, 2.5]
    assert [(r.violations, r.violating_steps) for r in records] == [(5, 3), (1, 1), (5, 3)]


def test_the_default_is_eq1_and_an_unknown_value_is_a_config_error():
    assert load_config(None).shield.learner_cost == "violation"
    assert load_config("cpo_shield").shield.learner_cost == "violation"
    with pytest.raises(ConfigError, match="learner_cost"):
        load_config(None, ["shield.learner_cost=interventions"])


@pytest.mark.mujoco
def test_intervention_cost_on_the_physics_against_a_plain_loop():
    """The runner (2 environments, 3 episodes of 12 steps at r = 0.05, a fresh policy) against one shielded
    Gymnasium environment stepped alone: the learner's costs are c where its info["shield_status"] is not
    'inactive', 0 elsewhere; every other field is what learner_cost='violation' records, bit for bit."""
    overrides = ["env.horizon=12", "constraint.radius=0.05", "shield.enabled=true"]
    config = load_config(None, [*overrides, "shield.learner_cost=intervention"])
    params = Learner(OBS_DIM, ACT_DIM, LearnerConfig(init_log_std=-1.0), seed=1).numpy_params()
    indices = [3, 4, 5]
    records = RolloutRunner(config, num_envs=2).run(params, 2, indices).records
    today = RolloutRunner(load_config(None, overrides), num_envs=2).run(params, 2, indices).records
    policy, c = NumpyPolicy(params), config.constraint.penalty
    single = ShieldedEnv(ConstrainedRelocateEnv(constraint=config.constraint, horizon=12), config.shield)
    statuses = []
    for record, old, k in zip(records, today, indices, strict=True):
        env_seed, noise_seed = episode_seeds(config.seed, 2, k)
        noise = np.random.default_rng(noise_seed).standard_normal((12, ACT_DIM)).astype(np.float32)
        obs, _ = single.reset(seed=env_seed)
        expected, eq1 = [], []
        for t in range(12):
            obs, _, _, _, info = single.step(policy.mean(obs[None])[0] + noise[t] * policy.std)
            statuses.append(info["shield_status"])
            expected.append(c if info["shield_status"] != "inactive" else 0.0)
            eq1.append(info["cost"])
        np.testing.assert_array_equal(record.episode.costs, expected)
        np.testing.assert_array_equal(old.episode.costs, eq1)
        for field in ("obs", "actions", "rewards", "last_obs"):
            np.testing.assert_array_equal(getattr(record.episode, field), getattr(old.episode, field))
        assert record._replace(episode=None) == old._replace(episode=None)  # cost (Eq. 1), violations, ...
    assert "inactive" in statuses and {"projected", "recovering", "fallback"} & set(statuses)  # both kinds of step


def _intervention(config, value="intervention"):
    return config.model_copy(update={"shield": config.shield.model_copy(update={"learner_cost": value})})


def test_resume_keeps_the_learner_cost(tmp_path):
    """config.yaml keeps the setting; a checkpoint written with it does not match the run without it (so a resume
    cannot silently switch cost), except with the shield off, where it does nothing; a run from before the setting
    existed reads as 'violation' and its digest is unchanged."""
    shielded = load_config("cpo_shield")
    runs.write_config(tmp_path, _intervention(shielded))
    again = runs.read_config(tmp_path)
    assert again.shield.learner_cost == "intervention" and again == _intervention(shielded)
    digest = _config_digest_for_resume(again)
    assert _digest_matches(digest, again)
    assert not _digest_matches(digest, shielded)
    assert _config_digest_for_resume(shielded) == _config_digest_for_resume(_intervention(shielded, "violation"))
    off = load_config("cpo")
    assert _config_digest_for_resume(_intervention(off)) == _config_digest_for_resume(off)
    old = tmp_path / "old"
    old.mkdir()
    shutil.copy(
        Path(__file__).parents[1] / "training" / "data" / "trpo_shield_seed123_config.yaml", old / runs.CONFIG_FILE
    )
    assert runs.read_config(old).shield.learner_cost == "violation"


@pytest.mark.ray
@pytest.mark.mujoco
def test_training_on_the_intervention_cost_resumes_with_it(ray_cluster, tmp_path, capsys):
    """A shielded CPO run on the intervention cost: the learner's J_C is c x the shield's interventions per episode
    (its telemetry), the rollout's cost stays Eq. 1's (c x violations); resumed, it keeps the setting, and a
    --set that would change it on resume is refused."""
    from service.cli.main import main
    from service.training.driver import train
    from service.training.metrics import read_metrics

    overrides = [
        "iterations=1", "env.horizon=10", "rollout.episodes_per_iteration=4", "rollout.envs_per_worker=2",
        "demos.episodes=2", "constraint.radius=0.03", "shield.enabled=true", "shield.learner_cost=intervention",
    ]  # fmt: skip
    run = tmp_path / "run"
    train(load_config("cpo", overrides), run, progress=False)
    assert main(["train", "--resume", str(run), "--set", "iterations=2", "--no-progress"]) == 0
    assert runs.read_config(run).shield.learner_cost == "intervention"
    rows = read_metrics(run)
    assert [r["iteration"] for r in rows] == ["0", "1"]
    for row in rows:
        c, n = 0.01, float(row["rollout/episodes"])
        changed = sum(float(row[f"shield/status_{s}"]) for s in ("projected", "recovering", "fallback"))
        assert changed > 0
        assert float(row["cpo/j_c"]) == pytest.approx(c * changed / n, rel=1e-9)
        assert float(row["learner/mean_episode_cost"]) == pytest.approx(c * changed / n, rel=1e-9)
        assert float(row["rollout/cost_per_episode"]) == pytest.approx(c * float(row["rollout/violations_per_episode"]))
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--set", "shield.learner_cost=violation"]) == 2
    assert "shield.learner_cost cannot change on resume" in capsys.readouterr().err
