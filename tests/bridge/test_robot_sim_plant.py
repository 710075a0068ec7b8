"""`dexsafe robot-sim` and `bridge --sim` with a plant that differs from its model (issue 35, item 1): off they are
today's, bit for bit; on, robot-sim's hand is the plant the environment draws for the episode's seed and each
command lands k steps late (worked by hand); the bridge's shield told the delay decides as training's does; the
settings are validated and recorded. In process, no Zenoh."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
from bridge_helpers import make_policy
from robot_sim_episodes import HOLD_STEPS, MISSED_STEPS, record, run

from learner.networks import NumpyPolicy
from service.bridge import commands
from service.bridge.config import BridgeConfig, RobotSimConfig
from service.bridge.controller import Controller
from service.bridge.hand import HandModel
from service.bridge.robot_sim import summarize
from service.cli.main import main
from service.config import ConfigError
from service.rollout.runner import EVAL_STREAM, episode_seeds
from service.task.batched_env import BatchedRelocateEnv
from service.task.env import ConstrainedRelocateEnv
from service.task.plant import NominalParameters, PlantSpec, draw_factors
from service.task.shielded import ShieldedEnv
from shield.config import ConstraintConfig, ShieldConfig

pytestmark = pytest.mark.mujoco

FIXTURE = Path(__file__).parent / "fixtures" / "robot_sim_episodes.json"
PARAMETERS = ("body_mass", "body_inertia", "dof_damping", "dof_armature", "actuator_gainprm", "actuator_biasprm",
              "body_subtreemass")  # fmt: skip


def test_off_is_todays_robot_sim_bit_for_bit():
    """The episodes robot-sim gave before the option (the fixture: results, action and state digests), exactly,
    with the option absent and with p = 0, k = 0 (any plant seed)."""
    recorded = json.loads(FIXTURE.read_text())
    for settings in ({}, {"plant_scale": 0.0, "plant_delay": 0, "plant_seed": 7}):
        sim, bridge, results = run(**settings)
        assert sim.env.plant is None
        assert record(results, bridge) == recorded
        assert [r["plant_seed"] for r in results] == [None, None]
        assert summarize(sim.config, sim, [])["plant"] == {
            "scale": 0.0,
            "delay": 0,
            "seed": settings.get("plant_seed", 0),
        }


def _parameters(model) -> dict[str, np.ndarray]:
    return {name: getattr(model, name).copy() for name in PARAMETERS}


def test_on_each_episode_is_the_plant_the_environment_draws_for_its_seed():
    """p = 0.2, plant seed 5: episode k's hand has the parameters nominal x draw_factors(p, (5, eval's reset seed k))
    (PlantSpec's draw, independently of the environment's reset), the same as the environment of `dexsafe eval`
    (BatchedRelocateEnv) and the Gymnasium environment draw for that reset seed; the --out summary says so."""
    import service.bridge.robot_sim as robot_sim

    drawn: list[dict[str, np.ndarray]] = []
    original = robot_sim.ConstrainedRelocateEnv.reset

    def reset(self, **kwargs):
        out = original(self, **kwargs)
        drawn.append(_parameters(self.model))
        return out

    spec = PlantSpec(0.2, 0, 5)
    robot_sim.ConstrainedRelocateEnv.reset = reset
    try:
        sim, bridge, results = run(plant_scale=0.2, plant_seed=5)
    finally:
        robot_sim.ConstrainedRelocateEnv.reset = original
    nominal_model = ConstrainedRelocateEnv().model
    nominal = NominalParameters.of(nominal_model)
    evaluation = BatchedRelocateEnv(1, ConstraintConfig(), ShieldConfig(), plant=spec)
    gym = ConstrainedRelocateEnv(plant=spec)
    assert len(drawn) == 2
    for k, (params, result) in enumerate(zip(drawn, results, strict=True)):
        seed = episode_seeds(123, EVAL_STREAM, k)[0]
        assert result["seed"] == seed and result["plant_seed"] == [5, seed]
        f = draw_factors(nominal_model, 0.2, (5, seed))
        np.testing.assert_array_equal(params["body_mass"], nominal.body_mass * f.body_mass)
        np.testing.assert_array_equal(params["body_inertia"], nominal.body_inertia * f.body_inertia[:, None])
        np.testing.assert_array_equal(params["dof_damping"], nominal.dof_damping * f.dof_damping)
        np.testing.assert_array_equal(params["dof_armature"], nominal.dof_armature * f.dof_armature)
        np.testing.assert_array_equal(params["actuator_gainprm"][:, 0], nominal.actuator_gain * f.actuator_kp)
        np.testing.assert_array_equal(params["actuator_biasprm"][:, 1], nominal.actuator_bias * f.actuator_kp)
        assert np.abs(params["body_mass"][1:] / nominal.body_mass[1:] - 1).max() > 0.05  # really perturbed
        evaluation.reset(0, seed)
        gym.reset(seed=seed)
        for env in (evaluation.envs[0], gym):
            for name, value in _parameters(env.model).items():
                np.testing.assert_array_equal(params[name], value, err_msg=name)
    assert not np.array_equal(drawn[0]["body_mass"], drawn[1]["body_mass"])  # a plant per episode
    recorded = json.loads(FIXTURE.read_text())
    assert record(results, bridge)["states_sha256"] != recorded["states_sha256"]  # the plant changed the run
    summary = summarize(sim.config, sim, [sim_result(r) for r in results])
    assert summary["plant"] == {"scale": 0.2, "delay": 0, "seed": 5}
    assert [r["plant_seed"] for r in summary["results"]] == [[5, r["seed"]] for r in results]
    json.dumps(summary)  # what --out writes


def sim_result(r: dict):
    from service.bridge.robot_sim import EpisodeResult

    return EpisodeResult(**r)


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_each_command_lands_k_steps_late_through_robot_sim(delay):
    """Command i (the action robot-sim steps at tick i: the bridge's, the hold, or the previous kept for a missed
    answer) is the control applied at tick i + k; ticks 0..k-1 apply the reset's control (zeros)."""
    import service.bridge.robot_sim as robot_sim

    stepped: list[np.ndarray] = []
    applied: list[np.ndarray] = []
    original = robot_sim.ConstrainedRelocateEnv.step

    def step(self, action):
        stepped.append(np.array(action, dtype=np.float64))
        out = original(self, action)
        applied.append(self.data.ctrl.copy())
        return out

    robot_sim.ConstrainedRelocateEnv.step = step
    try:
        sim, bridge, _ = run(plant_delay=delay)
    finally:
        robot_sim.ConstrainedRelocateEnv.step = original
    env = sim.env
    horizon = len(stepped) // 2
    x, ctrl, sent = stepped[:horizon], applied[:horizon], bridge.sent[:horizon]  # episode 0
    # What robot-sim stepped: the bridge's action (round trip through servo targets), the previous for a missed one.
    for i in (0, 1, 2, 11, 14):
        np.testing.assert_allclose(x[i], sent[i], rtol=0, atol=1e-12)
    assert sent[12] is None and sent[13] is None and (12, 13) == MISSED_STEPS and HOLD_STEPS == (7,)
    np.testing.assert_array_equal(x[12], x[11])
    np.testing.assert_array_equal(x[13], x[11])

    def ctrl_of(a):
        return env.act_mean + a * env.act_rng

    for i in range(delay):
        np.testing.assert_array_equal(ctrl[i], np.zeros(30))
    # By hand, k = 2: tick 2 applies a_0, tick 9 the hold computed at tick 7, ticks 14 and 15 the setpoint a_11
    # kept through the missed ticks 12 and 13, tick 16 a_14.
    for i in (2, 9, 14, 15, 16, 29):
        np.testing.assert_allclose(ctrl[i], ctrl_of(x[i - delay]), rtol=0, atol=1e-12)
    for i in (12, 13):
        np.testing.assert_allclose(ctrl[i + delay], ctrl_of(sent[11]), rtol=0, atol=1e-12)
    assert sent[7] is None and not np.array_equal(x[7], x[6])  # the hold robot-sim computed at tick 7
    np.testing.assert_allclose(ctrl[2], ctrl_of(sent[2 - delay]), rtol=0, atol=1e-12)
    if delay > 0:
        assert not np.allclose(ctrl[2], ctrl_of(x[2]))  # the test can tell a late command from a prompt one


def _told_loop(k: int, told_bridge: bool, steps: int = 25) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Training's shield told a delay of k (ShieldedEnv on a plant with delay k) stepped by a policy that drives
    the arm out; beside it, the bridge's controller fed each measured state. Returns both executed actions of
    the steps before the hand hits the ball, at least 5.

    The bridge measures no ball velocity (a pose has none) and steps its model through the queued commands with
    the ball at rest; once the hand hits the ball the two differ (by up to 0.1 action units from step 16 with the
    shield of 2026-12-23; given the ball's velocity they agreed to 7e-7-5e-6 on all 25 steps). So a decision is
    compared only if the ball was still at rest k + 1 steps after it (the end of the view's prediction)."""
    config = ShieldConfig(enabled=True, knows_delay=True)
    reference = ShieldedEnv(ConstrainedRelocateEnv(plant=PlantSpec(0.0, k, 0)), config)
    bridge_shield = config if told_bridge else config.model_copy(update={"knows_delay": False})
    controller = Controller(ConstraintConfig(), bridge_shield, control_delay=k)
    policy = NumpyPolicy(make_policy(seed=2, shift=0.3)[0])
    hand = HandModel(reference.base)
    obs, _ = reference.reset(seed=6)
    controller.start_task(hand.measure())
    ours, theirs, ball_speed = [], [], []
    for _ in range(steps):
        decision = controller.step(policy, hand.measure())
        assert decision is not None
        obs, *_, info = reference.step(policy.mean(obs))
        ours.append(decision.action)
        theirs.append(info["executed_action"])
        ball_speed.append(float(np.abs(reference.base.data.qvel[30:]).max()))  # it settles at 0.01 m/s
    at_rest = next((i for i, v in enumerate(np.maximum.accumulate(ball_speed)) if v > 0.1), steps)
    compared = max(at_rest - k, 0)
    assert compared >= 5, ball_speed
    return ours[:compared], theirs[:compared]


@pytest.mark.parametrize("k", [1, 2])
def test_the_bridges_shield_told_the_delay_decides_as_trainings(k):
    """With control_delay k and shield.knows_delay the bridge's shield executes what training's told shield does
    on the same states (the nominal model stepped through the k commands on their way) to OSQP's accuracy
    (shield.osqp_eps 1e-5: within ~5e-5 action units); not told, it does not."""
    ours, theirs = _told_loop(k, told_bridge=True)
    for i, (a, b) in enumerate(zip(ours, theirs, strict=True)):
        np.testing.assert_allclose(a, b, rtol=0, atol=5e-5, err_msg=f"step {i}")
    untold, theirs = _told_loop(k, told_bridge=False)
    assert max(float(np.abs(a - b).max()) for a, b in zip(untold, theirs, strict=True)) > 1e-3


def test_settings_are_validated():
    for p in (1.0, 1.5, -0.1):
        with pytest.raises(ValueError, match=r"p must be in \[0, 1\)"):
            RobotSimConfig(robot="r", plant_scale=p)
    with pytest.raises(ValueError, match="k must be an integer >= 0"):
        RobotSimConfig(robot="r", plant_delay=-1)
    with pytest.raises(ValueError, match="plant_seed"):
        RobotSimConfig(robot="r", plant_seed=-1)
    assert not RobotSimConfig(robot="r").plant.active
    assert RobotSimConfig(robot="r", plant_scale=0.3, plant_delay=2, plant_seed=4).plant == PlantSpec(0.3, 2, 4)
    with pytest.raises(ValueError, match="control_delay"):
        BridgeConfig(robot="r", control_delay=-1)
    assert Controller(ConstraintConfig(), ShieldConfig(enabled=True, knows_delay=True), 0).plant is None  # no delay
    told = BridgeConfig(robot="r", shield=ShieldConfig(enabled=True, knows_delay=True), control_delay=1)
    assert Controller(told.constraint, told.shield, told.control_delay).plant is not None
    assert Controller(told.constraint, ShieldConfig(enabled=True, knows_delay=False), 1).plant is None  # not told


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["robot-sim", "--robot", "r1", "--plant-scale", "1"], "p must be in [0, 1)"),
        (["robot-sim", "--robot", "r1", "--plant-delay", "-1"], "k must be an integer >= 0"),
        (["bridge", "--robot", "r1", "--insecure", "--plant-delay", "1"], "go with --sim"),
        (["bridge", "--robot", "r1", "--insecure", "--sim", "--plant-scale", "2"], "p must be in [0, 1)"),
    ],
)
def test_bad_plant_options_are_one_line_and_exit_2(argv, message, capsys, monkeypatch):
    monkeypatch.setattr(commands, "_start_demo", lambda *a: pytest.fail("started the demo with a bad plant"))
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("dexsafe: ") and message in err, err


def test_bridge_sim_passes_the_plant_and_tells_the_shield(monkeypatch):
    """`bridge --sim --plant-scale 0.2 --plant-delay 2 --plant-seed 9 --shield-knows-delay`: the robot-sim child
    gets the plant, the bridge's shield (still on) the delay."""
    import service.bridge.bridge as bridge

    seen: dict = {}
    monkeypatch.setattr(bridge, "bridge_main", lambda config, key, insecure: seen.setdefault("config", config) and 0)

    class Child:
        def __init__(self, argv):
            seen["argv"] = argv

        def terminate(self):
            pass

        def wait(self, timeout):
            return 0

    monkeypatch.setattr(commands.subprocess, "Popen", Child)
    argv = ["bridge", "--robot", "r1", "--insecure", "--listen", "tcp/127.0.0.1:7999", "--sim", "--plant-scale", "0.2",
            "--plant-delay", "2", "--plant-seed", "9", "--shield-knows-delay"]  # fmt: skip
    assert main(argv) == 0
    config = seen["config"]
    assert config.shield.enabled and config.shield.knows_delay and config.control_delay == 2
    child = seen["argv"]
    parser = argparse.ArgumentParser()
    commands.add_parsers(parser.add_subparsers(dest="command"))
    args = parser.parse_args(child[child.index("robot-sim") :])
    sim = commands.build(RobotSimConfig, {"robot": args.robot, **commands._plant_settings(args)}, args)
    assert sim.plant == PlantSpec(0.2, 2, 9) and sim.constraint == config.constraint


def test_a_nested_override_keeps_the_bridges_shield_on():
    """`--set shield.lead_time=0.1` used to build ShieldConfig(lead_time=0.1), whose default is off."""
    args = argparse.Namespace(listen=None, connect=None, zenoh_config=None, overrides=["shield.lead_time=0.1"])
    config = commands.build(BridgeConfig, {"robot": "r"}, args)
    assert config.shield.enabled and config.shield.lead_time == 0.1
    off = argparse.Namespace(listen=None, connect=None, zenoh_config=None, overrides=["shield.enabled=false"])
    assert not commands.build(BridgeConfig, {"robot": "r"}, off).shield.enabled
    with pytest.raises(ConfigError):
        commands.build(BridgeConfig, {"robot": "r"}, argparse.Namespace(**{**vars(args), "overrides": ["x=1"]}))
