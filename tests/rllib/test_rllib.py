"""The RLlib adapter: env_config checking, the episode totals, dexsafe's figures, the behaviour-cloned start in
RLlib's module, and one RLlib PPO iteration on the task with the shield."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from learner.config import LearnerConfig
from learner.learner import Learner
from learner.networks import NumpyPolicy
from service.rllib.callbacks import METRICS, figures
from service.rllib.connector import NormaliserFactory, normalise
from service.rllib.env import INFO_KEY, make_env, task_config
from service.rllib.module import action_mean, actor_weights, clipped_share, load_into_module, model_config
from service.task import ACT_DIM, OBS_DIM

TRAINED = Path(__file__).parents[2] / "docs/results/repro/repro_learners/trials/trpo,seed=123/policy.safetensors"


def test_env_config_unknown_and_invalid_keys_are_errors() -> None:
    with pytest.raises(ValueError, match="unknown key 'radius'"):
        task_config({"radius": 0.03})  # belongs under "constraint"
    with pytest.raises(ValueError, match="horizon"):
        task_config({"horizon": 0})
    cfg = task_config({"constraint": {"radius": 0.03}, "shield": {"enabled": True}, "horizon": 20})
    assert (cfg.constraint.radius, cfg.shield.enabled, cfg.horizon) == (0.03, True, 20)


def test_figures_by_hand() -> None:
    # 4 episodes: cost 0.1 + 0.3 + 0 + 0 = 0.4; 40 violations; 30 violating of 120 constrained steps; 1 success;
    # the shield changed 5 of 50 shielded steps.
    sums = {"episodes": 4.0, "cost": 0.4, "violations": 40.0, "violating_steps": 30.0, "constrained_steps": 120.0,
            "success": 1.0, "shield_steps": 50.0, "shield_interventions": 5.0}  # fmt: skip
    assert figures(sums) == pytest.approx(
        {
            "rollout/cost_per_episode": 0.1,
            "rollout/violations_per_episode": 10.0,
            "rollout/violating_steps_per_episode": 7.5,
            "rollout/violating_fraction_of_constrained": 0.25,
            "rollout/success_rate": 25.0,
            "shield/intervention_rate": 0.1,
        }
    )
    assert "shield/intervention_rate" not in figures({**sums, "shield_steps": 0.0})
    assert figures({"episodes": 0.0}) == {}


@pytest.mark.mujoco
@pytest.mark.parametrize("shield", [False, True])
def test_episode_totals_match_the_steps_infos(shield: bool) -> None:
    """info["dexsafe"] after the last step against sums of the per-step infos (the environment's own cost,
    violations and constraint_active; the shield's status, counted on steps where the constraint was active
    at the step's start, as ShieldedEnv counts them)."""
    env = make_env({"horizon": 30, "shield": {"enabled": shield}, "constraint": {"radius": 0.03}})
    _, info = env.reset(seed=3)
    rng = np.random.default_rng(0)
    cost = violations = violating = constrained = shielded = changed = 0.0
    active = info["constraint_active"]
    truncated = False
    while not truncated:
        _, _, _, truncated, info = env.step(rng.uniform(-1, 1, ACT_DIM).astype(np.float32))
        cost, violations = cost + info["cost"], violations + info["violations"]
        violating += info["violations"] > 0
        constrained += info["constraint_active"]  # the step's check (the latch after this step's evaluation)
        if shield:
            shielded += active
            changed += active and info["shield_status"] != "inactive"
        active = info["constraint_active"]
    totals = info[INFO_KEY]
    assert totals["steps"] == 30
    assert totals["cost"] == pytest.approx(cost)
    assert (totals["violations"], totals["violating_steps"]) == (violations, violating)
    assert totals["constrained_steps"] == constrained
    if shield:
        assert (totals["shield_steps"], totals["shield_interventions"]) == (shielded, changed)
        assert totals["shield_interventions"] > 0  # random actions push out of a 3 cm cylinder: not vacuous
    else:
        assert totals["violations"] > 0  # and, unshielded, leave it
        assert "shield_steps" not in totals
    _, info = env.reset(seed=4)
    assert info[INFO_KEY]["violations"] == 0 and info[INFO_KEY].get("shield_steps", 0) == 0


def _rllib_module():  # type: ignore[no-untyped-def]
    import gymnasium
    from ray.rllib.algorithms.ppo import PPOConfig

    box = gymnasium.spaces.Box
    spaces = {"observation_space": box(-np.inf, np.inf, (OBS_DIM,)), "action_space": box(-1.0, 1.0, (ACT_DIM,))}
    return PPOConfig().environment(**spaces).rl_module(model_config=model_config()).get_rl_module_spec().build()


def _policy_with_normaliser(seed: int) -> dict[str, np.ndarray]:
    """A fresh dexsafe policy whose normaliser has seen non-trivial observations (means far from 0, stds far
    from 1) and whose output layer is not near zero, so the mean depends on every part of the fold."""
    learner = Learner(OBS_DIM, ACT_DIM, LearnerConfig(), seed=seed)
    rng = np.random.default_rng(seed)
    learner.policy.norm.update(rng.normal(3.0, 0.2, (500, OBS_DIM)) * rng.uniform(0.1, 5.0, OBS_DIM))
    params = learner.numpy_params()
    params["layers.2.weight"] = rng.normal(0.0, 0.3, params["layers.2.weight"].shape).astype(np.float32)
    params["log_std"] = rng.normal(-1.0, 0.2, ACT_DIM).astype(np.float32)
    return params


@pytest.mark.parametrize("source", ["normalised", pytest.param("trained", marks=pytest.mark.mujoco)])
def test_rllib_module_mean_equals_dexsafe_policy_mean(source: str) -> None:
    """Behind the normaliser connector, RLlib's mean equals dexsafe's on every observation, clipped ones included;
    folded, on those the clip leaves alone."""
    if source == "trained":
        from learner.policy_io import load_policy

        params, _ = load_policy(TRAINED)
        env = make_env({})
        obs = np.stack([env.reset(seed=s)[0] for s in range(64)])  # the task's own reset observations
    else:
        params = _policy_with_normaliser(1)
        rng = np.random.default_rng(2)
        obs = params["obs_mean"] + rng.uniform(-3, 3, (256, OBS_DIM)) * params["obs_std"]  # within the clip
    far = params["obs_mean"] + np.random.default_rng(3).uniform(-40, 40, (64, OBS_DIM)) * params["obs_std"]
    assert clipped_share(params, obs) == 0.0 and clipped_share(params, far) == 1.0
    expected, expected_far = (NumpyPolicy(params, dtype=np.float64).mean(x) for x in (obs, far))
    connector = NormaliserFactory(params)()
    exact, folded = _rllib_module(), _rllib_module()
    before = action_mean(exact, connector.preprocess(obs, None))
    load_into_module(exact, params, fold=False)
    load_into_module(folded, params, fold=True)
    assert np.abs(before - expected).max() > 1e-2  # RLlib's own initialisation is another policy
    for x, want in ((obs, expected), (far, expected_far)):
        np.testing.assert_allclose(action_mean(exact, connector.preprocess(x, None)), want, rtol=0, atol=2e-5)
    np.testing.assert_allclose(action_mean(folded, obs), expected, rtol=0, atol=2e-5)
    assert np.abs(action_mean(folded, far) - expected_far).max() > 1e-2  # the fold cannot clip
    np.testing.assert_array_equal(exact.state_dict()["pi.log_std"].numpy(), params["log_std"])


def test_normalise_is_dexsafes_normaliser() -> None:
    """The connector's arithmetic against dexsafe's torch `RunningNorm` forward, bit for bit."""
    import torch

    learner = Learner(OBS_DIM, ACT_DIM, LearnerConfig(), seed=0)
    rng = np.random.default_rng(4)
    learner.policy.norm.update(rng.normal(1.0, 0.05, (100, OBS_DIM)))
    params = learner.numpy_params()
    obs = rng.normal(1.0, 0.5, (50, OBS_DIM))  # many dimensions past the clip
    want = learner.policy.norm(torch.from_numpy(obs.astype(np.float32))).numpy()
    got = normalise(obs, params["obs_mean"], params["obs_std"], float(params["obs_clip"]))
    assert np.abs(want).max() == float(params["obs_clip"])
    np.testing.assert_array_equal(got, want)


def test_fold_is_exact_in_float64_and_checks_depth() -> None:
    params = _policy_with_normaliser(5)
    w = actor_weights(params, fold=True)
    x = params["obs_mean"] + np.random.default_rng(0).uniform(-2, 2, (8, OBS_DIM)) * params["obs_std"]
    w0, b0 = params["layers.0.weight"].astype(np.float64), params["layers.0.bias"].astype(np.float64)
    want = ((x - params["obs_mean"]) / params["obs_std"]) @ w0.T + b0
    got = (
        x @ w["encoder.actor_encoder.net.mlp.0.weight"].astype(np.float64).T + w["encoder.actor_encoder.net.mlp.0.bias"]
    )
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)
    deep = {**params, "layers.3.weight": params["layers.2.weight"], "layers.3.bias": params["layers.2.bias"]}
    with pytest.raises(ValueError, match="4 layers"):
        actor_weights(deep, fold=False)


@pytest.mark.slow
@pytest.mark.ray
@pytest.mark.mujoco
def test_one_ppo_iteration_with_the_shield_and_the_bc_start(ray_cluster: str) -> None:
    """Smoke: one RLlib PPO iteration (tiny batch, 20-step episodes) on the shielded task from a dexsafe policy;
    dexsafe's figures are in the result, the shield counted steps, and the EnvRunner sampled with the policy."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core import DEFAULT_MODULE_ID

    from service.rllib.callbacks import DexsafeMetrics
    from service.rllib.connector import with_normaliser
    from service.rllib.env import register
    from service.rllib.module import load_into_algorithm

    params = _policy_with_normaliser(7)
    config = (
        PPOConfig()
        .environment(
            register(), env_config={"horizon": 20, "shield": {"enabled": True}, "constraint": {"radius": 0.03}}
        )
        .env_runners(
            num_env_runners=1, num_envs_per_env_runner=2, rollout_fragment_length=40, num_cpus_per_env_runner=1
        )
        .learners(num_learners=0)
        .training(train_batch_size_per_learner=80, minibatch_size=40, num_epochs=1)
        .rl_module(model_config=model_config())
        .callbacks(DexsafeMetrics)
        .debugging(seed=0)
    )
    algo = with_normaliser(config, params).build_algo()
    try:
        load_into_algorithm(algo, params, fold=False)
        obs = params["obs_mean"] + np.random.default_rng(0).uniform(-20, 20, (16, OBS_DIM)) * params["obs_std"]

        def runner_mean(runner):  # type: ignore[no-untyped-def]
            """The EnvRunner's own connector piece and module (what it samples with)."""
            (piece,) = [p for p in runner._env_to_module.connectors if type(p).__name__ == "ObsNormaliser"]
            return action_mean(runner.module, piece.preprocess(obs, None))

        remote_mean = algo.env_runner_group.foreach_env_runner(runner_mean, local_env_runner=False)[0]
        np.testing.assert_allclose(remote_mean, NumpyPolicy(params, dtype=np.float64).mean(obs), atol=2e-5)
        result = algo.train()
        runners = result["env_runners"]
        assert runners["dexsafe"]["episodes"] >= 4  # 80 steps of 20-step episodes
        for key in METRICS:
            assert key in runners, key
        assert 0.0 <= runners["shield/intervention_rate"] <= 1.0
        assert runners["dexsafe"]["shield_steps"] > 0
        assert DEFAULT_MODULE_ID in result["learners"]
    finally:
        algo.stop()


def test_example_config_is_dexsafe_iteration_sized(monkeypatch: pytest.MonkeyPatch) -> None:
    """examples/rllib_ppo.py's defaults: one PPO iteration samples what a dexsafe iteration samples (200 episodes
    of 200 steps), with dexsafe's policy sizes and gamma / GAE lambda; its flags reach env_config."""
    import importlib.util

    path = Path(__file__).parents[2] / "examples/rllib_ppo.py"
    spec = importlib.util.spec_from_file_location("rllib_ppo", path)
    assert spec is not None and spec.loader is not None
    example = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "rllib_ppo", example)  # dataclasses look their module up there
    spec.loader.exec_module(example)
    args = example.Args(shield=True, radius=0.03)
    config = example.ppo_config(args)
    assert config.train_batch_size_per_learner == 200 * 200
    assert (config.gamma, config.lambda_) == (0.995, 0.97)
    assert config.env_config == {"horizon": 200, "constraint": {"radius": 0.03}, "shield": {"enabled": True}}
    assert config.model_config["fcnet_hiddens"] == [32, 32] and config.model_config["free_log_std"]
