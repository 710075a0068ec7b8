"""End to end over Zenoh on loopback: `dexsafe stream`, `dexsafe bridge` and `dexsafe robot-sim` as processes.

Every wait is bounded; each test picks its own free port and stops only the processes it started. The test
process itself joins the network to watch the bridge's output, to inject bad policies and, in the second
test, to play the robot with rosbags' own ROS 2 types (not dexsafe's code), so the wire format is checked
independently.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from bridge_helpers import KEY, Child, free_port, make_policy, wait_until, write_run
from rosbags.typesys import Stores, get_typestore

pytestmark = [pytest.mark.zenoh, pytest.mark.mujoco, pytest.mark.slow]
STARTUP_S = 300  # a cold numba cache compiles the shield on first use; warm, the processes start in seconds
WAIT_S = 60
ROS = get_typestore(Stores.ROS2_JAZZY)  # another distribution's definitions than the bridge's: same CDR


class Observer:
    """The test's own Zenoh session: records the bridge's statuses and commands, and can put anything."""

    def __init__(self, robot: str, port: int) -> None:
        config = zenoh.Config.from_file("deploy/zenoh/peer.json5")
        config.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
        self.session = zenoh.open(config)
        self.base = f"dexsafe/{robot}"
        self.lock = threading.Lock()
        self.status: list[dict[str, str]] = []
        self.command_status: list[Any] = []
        self.commands: list[Any] = []
        self._subs = [
            self.session.declare_subscriber(f"{self.base}/status", self._on_status),
            self.session.declare_subscriber(f"{self.base}/command_status", self._on_command_status),
            self.session.declare_subscriber(f"{self.base}/command", self._on_command),
        ]

    def _on_status(self, s: zenoh.Sample) -> None:
        msg = ROS.deserialize_cdr(s.payload.to_bytes(), "diagnostic_msgs/msg/DiagnosticArray")
        with self.lock:
            self.status.append({kv.key: kv.value for kv in msg.status[0].values} | {"_level": msg.status[0].level})

    def _on_command_status(self, s: zenoh.Sample) -> None:
        msg = ROS.deserialize_cdr(s.payload.to_bytes(), "diagnostic_msgs/msg/DiagnosticStatus")
        with self.lock:
            self.command_status.append(msg)

    def _on_command(self, s: zenoh.Sample) -> None:
        msg = ROS.deserialize_cdr(s.payload.to_bytes(), "trajectory_msgs/msg/JointTrajectory")
        with self.lock:
            self.commands.append(msg)

    def last_status(self) -> dict[str, str]:
        with self.lock:
            return self.status[-1] if self.status else {}

    def versions_since(self, start: int) -> list[str]:
        with self.lock:
            return [
                {kv.key: kv.value for kv in m.values}.get("policy_version", "") for m in self.command_status[start:]
            ]

    def put(self, key: str, payload: bytes) -> None:
        # Blocking, as a publisher of policies must be: Zenoh's default for a put is to drop a sample when the
        # send queue stays full for a moment, which a busy 2-core machine can cause when five policies are put
        # back to back; the bridge would then never count that attack (a CI run failed so).
        self.session.put(f"{self.base}/{key}", payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


@pytest.fixture
def net(tmp_path: Path) -> Iterator[dict[str, Any]]:
    key = tmp_path / "key"
    key.write_bytes(KEY)
    children: list[Child] = []
    observers: list[Observer] = []
    port = free_port()

    def start(args: list[str], name: str) -> Child:
        child = Child(args, tmp_path / f"{name}-{len(children)}.log")
        children.append(child)
        return child

    def observe(robot: str) -> Observer:
        observers.append(Observer(robot, port))
        return observers[-1]

    yield {"port": port, "key": str(key), "tmp": tmp_path, "start": start, "observe": observe}
    for o in observers:
        o.close()
    for child in reversed(children):
        child.stop()


def _endpoint(net: dict[str, Any]) -> str:
    return f"tcp/127.0.0.1:{net['port']}"


def _publisher(net: dict[str, Any], run_dir: Path, robot: str, follow: bool = True) -> Child:
    args = ["stream", str(run_dir), "--robot", robot, "--key", net["key"], "--connect", _endpoint(net)]
    args += ["--set", f"state_file={net['tmp'] / 'stream-state.json'}", "--set", "poll_s=0.1"]
    args += ["--set", "match_timeout_s=0.5"]
    return net["start"]([*args, "--follow"] if follow else args, "stream")


def _bridge(net: dict[str, Any], robot: str, *extra: str) -> Child:
    args = ["bridge", "--robot", robot, "--key", net["key"], "--listen", _endpoint(net)]
    args += ["--set", "max_state_age_s=0.5", "--set", "max_pose_skew_s=0.5", "--set", "watchdog_s=0.3", *extra]
    return net["start"](args, "bridge")


def _signed(robot: str, version: int, *, seed: int = 0, shift: float = 0.0, obs_dim: int = 39) -> bytes:
    from service.bridge import wire
    from service.bridge.hand import joint_names
    from service.task.env import ConstrainedRelocateEnv

    env = ConstrainedRelocateEnv()
    params, meta = make_policy(seed=seed, shift=shift, obs_dim=obs_dim)
    return wire.encode_policy(
        params, meta, KEY, robot=robot, version=version, run="attacker", joints=joint_names(env.model),
        act_mean=env.act_mean, act_rng=env.act_rng,
    )  # fmt: skip


def test_policy_stream_end_to_end(net: dict[str, Any]) -> None:
    """Late join via the queryable, v1 then v2, refused attacks, publisher restart, robot silence."""
    robot = "e2e"
    run_dir = net["tmp"] / "run"
    write_run(run_dir, *make_policy(seed=0, shift=0.0))
    publisher = _publisher(net, run_dir, robot)
    publisher.wait_for_line("published v1", STARTUP_S)  # before any bridge exists: nobody hears the put

    bridge = _bridge(net, robot)
    bridge.wait_for_line("ready", STARTUP_S)
    obs = net["observe"](robot)
    status = wait_until(lambda: obs.last_status().get("policy_version") == "1" and obs.last_status(), WAIT_S, "v1")
    assert status["policy_source"] == "query" and status["policy_signed"] == "True"

    sim = net["start"](["robot-sim", "--robot", robot, "--connect", _endpoint(net)], "sim")
    wait_until(lambda: "1" in obs.versions_since(0), STARTUP_S, "commands made by v1")
    wait_until(lambda: any(len(c.points) == 1 and len(c.points[0].positions) == 30 for c in obs.commands), 5, "one")

    # v2: the run directory gains a new policy, the publisher follows it, the bridge swaps it in.
    write_run(run_dir, *make_policy(seed=1, shift=0.3))
    publisher.wait_for_line("published v2", WAIT_S)
    mark = len(obs.command_status)
    wait_until(lambda: "2" in obs.versions_since(mark), WAIT_S, "commands made by v2")
    v2_first = mark + obs.versions_since(mark).index("2")
    assert set(obs.versions_since(v2_first)) == {"2"}  # once swapped, never back

    # Refused: each counted with its reason, v2 keeps running.
    good = bytearray(_signed(robot, 3, seed=2))
    tampered = good.copy()
    tampered[-200] ^= 0x10
    from service.bridge import wire

    unsigned = wire.encode_policy(*make_policy(seed=2), None, **_header_fields(robot, 3))
    attacks = {
        "bad_signature": bytes(tampered),
        "unsigned": unsigned,
        "truncated": bytes(good[: len(good) // 2]),
        "stale_version": _signed(robot, 1, seed=0),  # a validly signed replay of an older version
        "wrong_shape": _signed(robot, 3, seed=2, obs_dim=40),
    }
    for payload in attacks.values():
        obs.put("policy", payload)

    def refused() -> dict[str, str] | None:
        s = obs.last_status()
        return s if all(s.get(f"rejects_{reason}") == "1" for reason in attacks) else None

    try:
        status = wait_until(refused, WAIT_S, "all five rejects counted")
    except AssertionError as e:  # say which were not counted once
        counts = {r: obs.last_status().get(f"rejects_{r}") for r in attacks}
        raise AssertionError(f"{e}; counted {counts}") from None
    assert status["policy_version"] == "2" and status["rejects_total"] == "5"
    mark = len(obs.command_status)
    wait_until(lambda: len(obs.versions_since(mark)) >= 20, WAIT_S, "commands after the attacks")
    assert set(obs.versions_since(mark)) == {"2"}

    # The publisher goes away and comes back: the bridge carries on, then takes v3 from the new publisher.
    publisher.stop()
    mark = len(obs.command_status)
    wait_until(lambda: len(obs.versions_since(mark)) >= 50, WAIT_S, "commands while the publisher is down")
    assert set(obs.versions_since(mark)) == {"2"}
    publisher = _publisher(net, run_dir, robot)
    publisher.wait_for_line("published v2", STARTUP_S)  # the same policy keeps its version: a duplicate
    wait_until(lambda: int(obs.last_status().get("policy_duplicates", 0)) >= 1, WAIT_S, "the duplicate")
    write_run(run_dir, *make_policy(seed=3, shift=-0.3))
    publisher.wait_for_line("published v3", WAIT_S)
    mark = len(obs.command_status)
    wait_until(lambda: "3" in obs.versions_since(mark), WAIT_S, "commands made by v3")

    # The robot goes silent: the watchdog commands hold.
    sim.stop()
    mark_cmd = len(obs.commands)

    def held() -> bool:
        with obs.lock:
            return any(not c.points for c in obs.commands[mark_cmd:])

    wait_until(held, WAIT_S, "the hold command")
    wait_until(lambda: obs.last_status().get("watchdog_tripped") == "True", WAIT_S, "the watchdog in the status")
    with obs.lock:
        stale = [m for m in obs.command_status if m.message == "hold: watchdog"]
    assert stale and stale[-1].level == 3  # DiagnosticStatus.STALE
    bridge_rc = bridge.stop()
    assert bridge_rc == 0, bridge.tail()


def _header_fields(robot: str, version: int) -> dict[str, Any]:
    from service.bridge.hand import joint_names
    from service.task.env import ConstrainedRelocateEnv

    env = ConstrainedRelocateEnv()
    return {
        "robot": robot, "version": version, "run": "attacker", "joints": joint_names(env.model),
        "act_mean": env.act_mean, "act_rng": env.act_rng,
    }  # fmt: skip


def _ros_joint_state(stamp_s: float, names: list[str], position: np.ndarray, velocity: np.ndarray) -> bytes:
    t = ROS.types
    sec = int(stamp_s)
    msg = t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=int((stamp_s - sec) * 1e9)), frame_id=""
        ),
        name=names,
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.zeros(0),
    )
    return bytes(ROS.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def _ros_pose(stamp_s: float, position: np.ndarray, quat_wxyz: np.ndarray) -> bytes:
    t = ROS.types
    sec = int(stamp_s)
    w, x, y, z = (float(v) for v in quat_wxyz)
    msg = t["geometry_msgs/msg/PoseStamped"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=int((stamp_s - sec) * 1e9)), frame_id="world"
        ),
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(position[0]), y=float(position[1]), z=float(position[2])),
            orientation=t["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
        ),
    )
    return bytes(ROS.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def test_wire_format_with_rosbags_types_and_malformed_joint_states(net: dict[str, Any]) -> None:
    """The test plays the robot with rosbags' types: a valid state gets the policy's command (worked out
    here from gymnasium-robotics' observation), malformed ones get hold and an error status."""
    import mujoco

    from learner.networks import NumpyPolicy
    from service.task.env import ConstrainedRelocateEnv

    robot = "wire"
    run_dir = net["tmp"] / "run"
    params, meta = make_policy(seed=7, shift=0.2)
    write_run(run_dir, params, meta)
    # Generous clocks: on a loaded machine a state can take longer than _bridge's 0.5 s to arrive, and its pose
    # longer than the default 10 ms wait (then the state is answered without it); this test is about the wire
    # format, not latency. The stale stamp below is 30 s old, far past even these.
    clocks = ("--set", "max_state_age_s=5", "--set", "pose_wait_s=2")
    bridge = _bridge(net, robot, "--set", "shield.enabled=false", "--set", "watchdog_s=5", *clocks)
    bridge.wait_for_line("ready", STARTUP_S)
    _publisher(net, run_dir, robot, follow=False).wait_for_line("published v1", STARTUP_S)
    obs = net["observe"](robot)
    wait_until(lambda: obs.last_status().get("policy_version") == "1", WAIT_S, "v1 running")

    env = ConstrainedRelocateEnv()
    m, d = env.model, env.data
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(30)]
    ball = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "Object")
    target = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "target")

    def send(stamp_s: float, names_: list[str], qpos: np.ndarray, qvel: np.ndarray) -> Any:
        """One state on the wire (poses first); the bridge's answer (matched by stamp) and its status."""
        obs.put("object_pose", _ros_pose(stamp_s, d.xpos[ball], d.xquat[ball]))
        obs.put("target_pose", _ros_pose(1000.0, d.site_xpos[target], np.array([1.0, 0, 0, 0])))
        n = len(obs.commands)
        obs.put("joint_states", _ros_joint_state(stamp_s, names_, qpos, qvel))
        wait_until(lambda: len(obs.commands) > n and len(obs.command_status) > n, WAIT_S, "the bridge's answer")
        with obs.lock:
            return obs.commands[n], obs.command_status[n]

    reset_obs, _ = env.reset(seed=21)
    # Joints in reverse order: the bridge matches them by name.
    order = np.arange(30)[::-1]
    now = time.time()
    cmd, status = send(now, [names[i] for i in order], d.qpos[:30][order], d.qvel[:30][order])
    assert status.level == 0, (status.message, {kv.key: kv.value for kv in status.values})
    assert list(cmd.joint_names) == names and len(cmd.points) == 1
    assert (cmd.header.stamp.sec, cmd.header.stamp.nanosec) == (int(now), int((now - int(now)) * 1e9))
    mu = NumpyPolicy(params).mean(reset_obs)
    ctrl = env.act_mean + np.clip(mu, -1, 1) * env.act_rng
    expected = ctrl * -m.actuator_gainprm[:, 0] / m.actuator_biasprm[:, 1]
    np.testing.assert_allclose(cmd.points[0].positions, expected, rtol=1e-12, atol=1e-12)
    assert cmd.points[0].time_from_start.sec == 0 and cmd.points[0].time_from_start.nanosec > 0

    qpos, qvel = d.qpos[:30].copy(), d.qvel[:30].copy()
    cases = {
        "wrong_joints": (time.time() + 0.001, [*names[:29], "THJ9"], qpos, qvel),
        "wrong_count": (time.time() + 0.002, names[:29], qpos[:29], qvel[:29]),
        "nonfinite": (time.time() + 0.003, names, np.where(np.arange(30) == 4, np.nan, qpos), qvel),
        "stale_stamp": (time.time() - 30.0, names, qpos, qvel),
    }
    for reason, args in cases.items():
        cmd, status = send(*args)
        assert not cmd.points, reason  # hold: no action
        values = {kv.key: kv.value for kv in status.values}
        assert status.level == 2 and values["reason"] == reason, (reason, values)
    status = wait_until(
        lambda: all(obs.last_status().get(f"errors_{r}") == "1" for r in cases) and obs.last_status(),
        WAIT_S,
        "the errors in the status",
    )
    assert status["commands"] == "1" and int(status["holds"]) == len(cases)


def test_two_seeded_robot_sim_runs_through_the_bridge_repeat_exactly(net: dict[str, Any]) -> None:
    """The same seeded episodes, run twice by `dexsafe robot-sim` in lockstep through one bridge over Zenoh:
    the same executed actions bit for bit (their SHA-256 per episode), the same successes and violations.
    The bridge pairs each state with the ball pose of its stamp; the robot's inputs block instead of
    dropping, it waits for the bridge to acknowledge each new goal, and puts a state again if its answer
    was lost (the bridge answers a repeated stamp with the same command)."""
    import json

    robot = "repeat"
    run_dir = net["tmp"] / "run"
    write_run(run_dir, *make_policy(seed=2, shift=0.3))
    bridge = _bridge(net, robot, "--set", "max_state_age_s=5", "--set", "pose_wait_s=1", "--set", "watchdog_s=5")
    bridge.wait_for_line("ready", STARTUP_S)
    _publisher(net, run_dir, robot, follow=False).wait_for_line("published v1", STARTUP_S)
    runs = []
    for i in range(2):
        out = net["tmp"] / f"sim{i}.json"
        args = ["robot-sim", "--robot", robot, "--connect", _endpoint(net), "--episodes", "2", "--out", str(out)]
        sim = net["start"]([*args, "--set", "lockstep=true", "--set", "horizon=40"], f"sim{i}")
        assert sim.proc.wait(timeout=STARTUP_S) == 0, sim.tail()
        runs.append(json.loads(out.read_text()))
    first, second = ([{k: r[k] for k in r if k != "policy_versions"} for r in run["results"]] for run in runs)
    assert first == second, (first, second)
    assert all(r["holds"] == 0 and r["missed"] == 0 for r in first), first
    assert first[0]["actions_sha256"] != first[1]["actions_sha256"]  # two different episodes, not a constant
