"""The bridge's behaviour without a network: policy ordering, input checks, the control step against oracles."""

from __future__ import annotations

import hashlib
import hmac
import json
import struct
import time

import numpy as np
import pytest
from bridge_helpers import KEY, make_policy

from learner.networks import NumpyPolicy
from learner.policy_io import policy_to_bytes
from service.bridge import ros, wire
from service.bridge.bridge import BridgeCore
from service.bridge.config import BridgeConfig
from service.bridge.hand import HandModel
from service.task.env import ConstrainedRelocateEnv
from service.task.shielded import ShieldedEnv
from shield.config import ShieldConfig

pytestmark = pytest.mark.mujoco
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def _message(core: BridgeCore, version: int, seed: int = 0, shift: float = 0.0, key: bytes | None = KEY) -> bytes:
    params, meta = make_policy(seed=seed, shift=shift)
    return wire.encode_policy(
        params, meta, key, robot=core.config.robot, version=version, run="t", joints=core.joints,
        act_mean=core.spec.act_mean, act_rng=core.spec.act_rng,
    )  # fmt: skip


def _send_state(
    core: BridgeCore, robot: ConstrainedRelocateEnv, goal, stamp_t: float | None = None
) -> ros.CommandReading:
    """The robot's current state on the three keys (poses first); returns the decoded command."""
    s = HandModel(robot).measure()
    stamp = ros.to_time(time.time() if stamp_t is None else stamp_t)
    core.on_object_pose(ros.pose_stamped(stamp, s.ball_pos, s.ball_quat))
    core.on_target_pose(ros.pose_stamped(goal, s.target_pos, IDENTITY))
    [out] = core.on_joint_state(ros.joint_state(stamp, HandModel(robot).joints, s.qpos, s.qvel))
    return ros.read_command(out.command), ros.deserialize(out.status, ros.DIAGNOSTIC_STATUS)


def _the_answer(core: BridgeCore, outs: list) -> ros.CommandReading:
    """The one answer: at once, or (a state waiting for its ball pose) once the wait has run out."""
    if not outs:
        time.sleep(core.config.pose_wait_s)
        outs = core.expire()
    [out] = outs
    return out


@pytest.fixture(scope="module")
def core_off():
    return BridgeCore(BridgeConfig(robot="t", shield=ShieldConfig(enabled=False), max_state_age_s=1.0), KEY)


def test_no_key_needs_insecure():
    with pytest.raises(ValueError, match="--insecure"):
        BridgeCore(BridgeConfig(robot="t"), None)


def test_first_command_of_a_task_is_the_policy_mean_worked_out_independently(core_off):
    """Shield off: the command is -gain/bias1 · (act_mean + clip(mu(obs)) · act_rng), with obs the reset
    observation gymnasium-robotics computes itself."""
    assert core_off.offer_policy(_message(core_off, 1, seed=5), "put") == ("accepted", 1)
    robot = ConstrainedRelocateEnv()
    obs, _ = robot.reset(seed=11)
    cmd, status = _send_state(core_off, robot, ros.to_time(time.time()))
    params, _ = make_policy(seed=5)
    mu = NumpyPolicy(params).mean(obs)
    ctrl = robot.act_mean + np.clip(mu, -1, 1) * robot.act_rng
    m = robot.model
    expected = ctrl * -m.actuator_gainprm[:, 0] / m.actuator_biasprm[:, 1]
    np.testing.assert_allclose(cmd.targets, expected, rtol=1e-12, atol=1e-12)
    assert status.level == ros.OK and ros.read_values(status)["policy_version"] == "1"


def test_shielded_command_equals_dexsafe_evals_shield():
    """Shield on: at a reset the bridge's action is what `ShieldedEnv` (training's and eval's shield) executes."""
    core = BridgeCore(BridgeConfig(robot="t", max_state_age_s=1.0), KEY)
    core.offer_policy(_message(core, 1, seed=2, shift=0.8), "put")  # pushes the arm: the shield must act
    reference = ShieldedEnv(ConstrainedRelocateEnv(), ShieldConfig(enabled=True))
    robot = ConstrainedRelocateEnv()
    for seed in (3, 4, 5):
        obs, _ = robot.reset(seed=seed)
        ref_obs, _ = reference.reset(seed=seed)
        np.testing.assert_array_equal(obs, ref_obs)
        mu = NumpyPolicy(make_policy(seed=2, shift=0.8)[0]).mean(obs)
        executed, projection = reference.shield_action(mu)
        cmd, status = _send_state(core, robot, ros.to_time(time.time() + seed))
        ctrl = robot.act_mean + np.clip(executed, -1, 1) * robot.act_rng
        np.testing.assert_allclose(cmd.targets, HandModel(robot).servo.targets(ctrl), atol=1e-9)
        assert status.message == projection.status.label
    assert core.shield_counts["projected"] + core.shield_counts["recovering"] >= 1


def test_versions_only_go_forward(core_off):
    core = BridgeCore(BridgeConfig(robot="t", shield=ShieldConfig(enabled=False), max_state_age_s=1.0), KEY)
    v1, v2 = _message(core, 1), _message(core, 2, seed=1)
    assert core.offer_policy(v1, "put") == ("accepted", 1)
    assert core.offer_policy(v2, "put") == ("accepted", 2)
    assert core.offer_policy(v1, "put") == ("stale_version", 1)  # a replay of an older, validly signed message
    assert core.offer_policy(v2, "query") == ("duplicate", 2)  # the same policy again: not an error
    assert core.offer_policy(_message(core, 2, seed=9), "put") == ("stale_version", 2)  # same number, other policy
    assert core.offer_policy(_message(core, 3, key=None), "put") == ("unsigned", -1)
    assert core.running.header.version == 2
    values = ros.read_values(ros.deserialize(core.status(), ros.DIAGNOSTIC_ARRAY).status[0])
    assert values["rejects_stale_version"] == "2" and values["rejects_unsigned"] == "1"
    assert values["policy_duplicates"] == "1" and values["rejects_total"] == "3"


def _signed_with(core: BridgeCore, version: int, seed: int = 0, spoil: dict | None = None) -> bytes:
    """A message signed with the key around a header with some fields replaced (JSON and HMAC by hand)."""
    params, meta = make_policy(seed=seed)
    blob = policy_to_bytes(params, meta)
    header = wire.make_header(
        params, meta, robot=core.config.robot, version=version, run="t", joints=core.joints,
        act_mean=core.spec.act_mean, act_rng=core.spec.act_rng, policy_sha256=hashlib.sha256(blob).hexdigest(),
    ).model_dump() | (spoil or {})  # fmt: skip
    head = json.dumps(header).encode()
    body = struct.pack("<8sBBII", wire.MAGIC, 1, wire.AUTH_HMAC, len(head), len(blob)) + head + blob
    return body + hmac.new(KEY, body, hashlib.sha256).digest()


def _values(status: bytes) -> dict[str, str]:
    return ros.read_values(ros.deserialize(status, ros.DIAGNOSTIC_ARRAY).status[0])


def test_a_signed_version_given_as_a_string_cannot_wedge_the_bridge():
    """Issue 37's sequence: on a fresh bridge a signed header with version "7" was accepted, and every
    correctly typed newer policy after it raised TypeError (comparing 8 <= "7") until a restart. Now "7" is
    refused as malformed, counted, answered with a status, and the good v8 after it runs."""
    core = BridgeCore(BridgeConfig(robot="t", shield=ShieldConfig(enabled=False), max_state_age_s=1.0), KEY)
    status = _values(core.policy_event(_signed_with(core, 7, spoil={"version": "7"}), "put"))
    assert core.running is None
    assert status["rejects_malformed"] == "1" and status["rejects_total"] == "1" and status["policy_version"] == "none"
    assert "version" in status["last_reject"]
    assert core.offer_policy(_message(core, 8, seed=1), "put") == ("accepted", 8)
    assert core.running.header.version == 8 and type(core.running.header.version) is int


@pytest.mark.parametrize(
    "spoil",
    [
        {"version": "8"},
        {"version": 8.0},
        {"published_at": "now"},
        {"obs_clip": "10"},
        {"iteration": None},
        {"joints": "all"},
        {"act_rng": [1.0] * 29},
        {"constraint": {"radius": float("nan")}},
        {"shield": []},
        {"published_at": float("inf")},
        {"extra": True},
    ],
    ids=str,
)
def test_wrongly_typed_signed_headers_are_refused_and_the_running_policy_kept(core_off, spoil):
    """`offer_policy` never raises: each is counted as malformed, a status goes out, v1 keeps running."""
    if core_off.running is None:
        core_off.offer_policy(_message(core_off, 1, seed=5), "put")
    running, before = core_off.running, core_off.rejects["malformed"]
    status = _values(core_off.policy_event(_signed_with(core_off, 8, spoil=spoil), "put"))
    assert core_off.rejects["malformed"] == before + 1 and status["rejects_malformed"] == str(before + 1)
    assert core_off.running is running


def test_a_duplicate_gets_its_status_at_once(core_off):
    """ "At every policy event": the duplicate's status is the answer to the event itself, not the next 1 Hz one."""
    core = BridgeCore(BridgeConfig(robot="t", shield=ShieldConfig(enabled=False)), KEY)
    v1 = _message(core, 1)
    assert _values(core.policy_event(v1, "put"))["policies_accepted"] == "1"
    status = _values(core.policy_event(v1, "query"))
    assert status["policy_duplicates"] == "1" and status["policy_version"] == "1" and status["rejects_total"] == "0"


def test_swap_takes_effect_at_the_next_step(core_off):
    core = BridgeCore(BridgeConfig(robot="t", shield=ShieldConfig(enabled=False), max_state_age_s=1.0), KEY)
    core.offer_policy(_message(core, 1, shift=0.0), "put")
    robot = ConstrainedRelocateEnv()
    robot.reset(seed=1)
    goal = ros.to_time(time.time())
    first, s1 = _send_state(core, robot, goal)
    core.offer_policy(_message(core, 2, shift=0.5), "put")
    second, s2 = _send_state(core, robot, goal)  # same state, new policy
    assert ros.read_values(s1)["policy_version"] == "1" and ros.read_values(s2)["policy_version"] == "2"
    assert not np.allclose(first.targets, second.targets)


def _malformed(core, robot, **change):
    hand = HandModel(robot)
    s = hand.measure()
    now = time.time()
    stamp = ros.to_time(now + change.pop("stamp_dt", 0.0))
    core.on_object_pose(ros.pose_stamped(ros.to_time(now + change.pop("pose_dt", 0.0)), s.ball_pos, s.ball_quat))
    core.on_target_pose(ros.pose_stamped(ros.to_time(0.0), s.target_pos, IDENTITY))
    names = change.pop("names", hand.joints)
    qpos = change.pop("qpos", s.qpos)
    out = _the_answer(core, core.on_joint_state(ros.joint_state(stamp, names, qpos, change.pop("qvel", s.qvel))))
    status = ros.deserialize(out.status, ros.DIAGNOSTIC_STATUS)
    return ros.read_command(out.command), status


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"names": [f"J{i}" for i in range(30)]}, "wrong_joints"),
        ({"names": ["ARTx"] * 30}, "wrong_joints"),
        ({"qpos": np.zeros(29)}, "wrong_count"),
        ({"qpos": np.full(30, np.nan)}, "nonfinite"),
        ({"qvel": np.full(30, np.inf)}, "nonfinite"),
        ({"stamp_dt": -5.0, "pose_dt": -5.0}, "stale_stamp"),
        ({"stamp_dt": 5.0, "pose_dt": 5.0}, "stale_stamp"),
        ({"pose_dt": -0.5}, "stale_pose"),
    ],
)
def test_malformed_joint_states_get_hold_and_an_error(change, reason):
    # A bridge of its own: a ball pose another case sent a few ms earlier would be the nearest one within the
    # skew, and rightly paired, on a fast machine.
    core = BridgeCore(BridgeConfig(robot="t", shield=ShieldConfig(enabled=False), max_state_age_s=1.0), KEY)
    robot = ConstrainedRelocateEnv()
    robot.reset(seed=0)
    core.offer_policy(_message(core, 1, seed=5), "put")
    cmd, status = _malformed(core, robot, **change)
    assert cmd.targets is None  # the hold command: a trajectory without points
    assert status.level == ros.ERROR and status.message == f"hold: {reason}"
    assert core.errors[reason] == 1


def test_watchdog_trips_once_per_silence():
    core = BridgeCore(
        BridgeConfig(robot="t", shield=ShieldConfig(enabled=False), watchdog_s=0.05, max_state_age_s=1.0), KEY
    )
    assert core.watchdog() is None  # no robot yet: nothing to watch
    robot = ConstrainedRelocateEnv()
    robot.reset(seed=0)
    _send_state(core, robot, ros.to_time(time.time()))  # no policy: a hold, but the robot is alive
    assert core.watchdog() is None
    time.sleep(0.1)
    out = core.watchdog()
    assert out is not None and ros.read_command(out.command).targets is None
    assert ros.deserialize(out.status, ros.DIAGNOSTIC_STATUS).level == ros.STALE
    assert core.watchdog() is None and core.watchdog_trips == 1


def _closed_loop(core: BridgeCore, seed: int, steps: int) -> int:
    """A robot stepped in lockstep by the bridge's commands (in process); returns its violating steps."""
    robot = ConstrainedRelocateEnv()
    hand = HandModel(robot)
    robot.reset(seed=seed)
    goal = ros.to_time(time.time() + seed)
    violating = 0
    for _ in range(steps):
        cmd, _ = _send_state(core, robot, goal)
        assert cmd.targets is not None
        action = (hand.servo.ctrl(cmd.targets) - robot.act_mean) / robot.act_rng
        violating += robot.step(action)[4]["violations"] > 0
    return violating


def test_the_shield_keeps_the_palm_inside_through_the_bridge():
    """A policy that drives the arm out of the cylinder: off, the palm leaves it; through the bridge with the
    shield on, it stays inside, as `ShieldedEnv` keeps it in `dexsafe eval` for this policy and seed. (The
    shield's prediction needs the model run forward with the command being executed: with ctrl left at zero
    this test saw a violating step, and the BC policy 65 of 200.)"""
    cores = {}
    for on in (False, True):
        core = BridgeCore(BridgeConfig(robot="t", shield=ShieldConfig(enabled=on), max_state_age_s=5.0), KEY)
        core.offer_policy(_message(core, 1, seed=2, shift=0.3), "put")
        cores[on] = core
    off, on = (_closed_loop(cores[s], seed=6, steps=60) for s in (False, True))
    assert off >= 10, off
    assert on == 0, on


# -- pairing poses with joint states by stamp (issue 37, item 3) ---------------------------------------------
def _core(**settings) -> BridgeCore:
    core = BridgeCore(BridgeConfig(robot="t", shield=ShieldConfig(enabled=False), max_state_age_s=5.0, **settings), KEY)
    core.offer_policy(_message(core, 1, seed=5), "put")
    return core


def _inputs(robot: ConstrainedRelocateEnv, t: float, goal: float, ball_shift: float = 0.0) -> dict[str, bytes]:
    s = HandModel(robot).measure()
    stamp = ros.to_time(t)
    return {
        "ball": ros.pose_stamped(stamp, s.ball_pos + ball_shift, s.ball_quat),
        "target": ros.pose_stamped(ros.to_time(goal), s.target_pos, IDENTITY),
        "state": ros.joint_state(stamp, HandModel(robot).joints, s.qpos, s.qvel),
    }


def test_a_joint_state_that_arrives_before_its_pose_waits_for_it():
    """The state of tick 2 arrives before tick 2's ball pose (Zenoh delivers each key on its own thread):
    it is answered when that pose arrives, with the command the in-order delivery gives, not from tick 1's
    pose (which is 10 ms older and 5 cm away, and which the old bridge used)."""
    robot = ConstrainedRelocateEnv()
    robot.reset(seed=1)
    now = time.time()
    tick1, tick2 = _inputs(robot, now - 0.01, now - 1, ball_shift=0.05), _inputs(robot, now, now - 1)
    in_order = _core()
    for msg in (tick1["target"], tick1["ball"], tick2["ball"]):
        in_order.on_target_pose(msg) if msg is tick1["target"] else in_order.on_object_pose(msg)
    [expected] = in_order.on_joint_state(tick2["state"])
    late = _core(pose_wait_s=5.0)
    late.on_target_pose(tick1["target"])
    late.on_object_pose(tick1["ball"])
    assert late.on_joint_state(tick2["state"]) == []  # waiting for its own pose
    assert late.on_joint_state(tick2["state"]) == []  # asked again while waiting: still waiting, once
    [answer] = late.on_object_pose(tick2["ball"])
    np.testing.assert_array_equal(ros.read_command(answer.command).targets, ros.read_command(expected.command).targets)
    assert late.pose_pairs == {"exact": 1} and late.commands == 1


def test_a_pose_that_never_comes_pairs_with_the_nearest_within_the_skew_and_is_counted():
    robot = ConstrainedRelocateEnv()
    robot.reset(seed=1)
    core = _core(pose_wait_s=0.02)
    now = time.time()
    core.on_target_pose(_inputs(robot, now, now - 1)["target"])
    core.on_object_pose(_inputs(robot, now - 0.03, now - 1)["ball"])  # 30 ms before the state: within 50
    assert core.on_joint_state(_inputs(robot, now, now - 1)["state"]) == []
    assert core.expire() == []  # the wait has not run out
    cmd = ros.read_command(_the_answer(core, []).command)
    assert cmd.targets is not None and core.pose_pairs == {"within_skew": 1}
    core.on_object_pose(_inputs(robot, now - 0.2, now - 1)["ball"])  # the only poses: 210 and 230 ms old
    core._balls.pop(ros.stamp_key(ros.to_time(now - 0.03)))
    assert _the_answer(core, core.on_joint_state(_inputs(robot, now + 0.01, now - 1)["state"])).command
    assert core.pose_pairs == {"within_skew": 1, "outside_skew": 1} and core.errors["stale_pose"] == 1
    values = _values(core.status())
    assert values["pose_pairs_within_skew"] == "1" and values["pose_pairs_outside_skew"] == "1"
    assert values["pose_pairs_exact"] == "0"
    assert float(values["pose_skew_ms_max_last_period"]) == pytest.approx(30, rel=0.01)


def test_a_repeated_joint_state_gets_the_same_answer():
    """A lockstep robot whose answer was lost puts the same state again: the same command, not recomputed."""
    robot = ConstrainedRelocateEnv()
    robot.reset(seed=1)
    core = _core()
    tick = _inputs(robot, time.time(), 0.0)
    core.on_target_pose(tick["target"])
    core.on_object_pose(tick["ball"])
    [first] = core.on_joint_state(tick["state"])
    assert core.on_joint_state(tick["state"]) == [first]
    assert core.commands == 1 and core.repeated_states == 1 and core.errors["stale_stamp"] == 0


def test_a_new_goal_is_acknowledged_until_a_state_uses_it():
    robot = ConstrainedRelocateEnv()
    robot.reset(seed=1)
    core = _core()
    now = time.time()
    tick = _inputs(robot, now, now - 0.5)
    for _ in range(2):  # the robot puts it again until it sees the acknowledgement
        assert _values(core.on_target_pose(tick["target"]))["task_stamp"] == _stamp(now - 0.5)
    core.on_object_pose(tick["ball"])
    [out] = core.on_joint_state(tick["state"])
    assert ros.read_values(ros.deserialize(out.status, ros.DIAGNOSTIC_STATUS))["task_stamp"] == _stamp(now - 0.5)
    assert core.on_target_pose(tick["target"]) is None  # in use: not acknowledged at every tick


def _stamp(t: float) -> str:
    s = ros.to_time(t)
    return f"{s.sec}.{s.nanosec:09d}"


class _ShuffledNetwork:
    """Stands in for Zenoh between a `RobotSim` and a `BridgeCore`: each tick's three inputs are delivered in
    an order drawn from `rng` (the joint state first as often as not), the bridge's answers straight back."""

    def __init__(self, sim, core: BridgeCore, rng: np.random.Generator) -> None:
        self.sim, self.core, self.rng = sim, core, rng
        self.queue: list[tuple[str, bytes]] = []
        self.commands: list[np.ndarray | None] = []
        self.object_pose, self.target_pose = self._publisher("ball"), self._publisher("target")
        self.joint_states = self._publisher("state")

    def _publisher(self, kind: str):
        class Pub:
            put = staticmethod(lambda payload: self._put(kind, payload))

        return Pub()

    def _put(self, kind: str, payload: bytes) -> None:
        self.queue.append((kind, payload))
        if kind == "target" and len(self.queue) == 1:  # the goal announced before a task: nothing to reorder
            self._deliver()
        elif kind == "state":
            self.rng.shuffle(self.queue)
            self._deliver()

    def _deliver(self) -> None:
        queue, self.queue = self.queue, []
        for kind, payload in queue:
            if kind == "target":
                ack = self.core.on_target_pose(payload)
                if ack is not None:
                    self.sim.on_status(ack)
                continue
            for out in (self.core.on_object_pose if kind == "ball" else self.core.on_joint_state)(payload):
                self.commands.append(ros.read_command(out.command).targets)
                self.sim.on_command_status(out.status)
                self.sim.on_command(out.command)


def _seeded_run(order_seed: int) -> tuple[list, list]:
    import threading

    from service.bridge.config import RobotSimConfig
    from service.bridge.robot_sim import RobotSim

    core = BridgeCore(BridgeConfig(robot="t", max_state_age_s=60.0, pose_wait_s=5.0), KEY)
    core.offer_policy(_message(core, 1, seed=2, shift=0.3), "put")  # drives the arm out: the shield acts
    sim = RobotSim(RobotSimConfig(robot="t", lockstep=True, horizon=25, seed=123))
    net = _ShuffledNetwork(sim, core, np.random.default_rng(order_seed))
    results = [sim.run_episode(i, net, threading.Event()) for i in range(2)]
    return results, net.commands


def test_a_seeded_run_through_the_bridge_repeats_exactly_whatever_the_arrival_order():
    """Two runs of the same seeded episodes, their inputs delivered in two different random orders: the same
    commands, bit for bit, and the same episodes. (Before the pairing, a state that arrived before its ball
    pose was computed from the previous tick's, and the first state of an episode had none within 50 ms.)"""
    (first, commands_a), (second, commands_b) = _seeded_run(1), _seeded_run(2)
    assert len(commands_a) == len(commands_b) == 50 and all(c is not None for c in commands_a)
    for a, b in zip(commands_a, commands_b, strict=True):
        np.testing.assert_array_equal(a, b)
    assert [r.actions_sha256 for r in first] == [r.actions_sha256 for r in second]
    assert [r._replace(index=0) for r in first] == [r._replace(index=0) for r in second]
    assert first[0].holds == first[0].missed == 0
