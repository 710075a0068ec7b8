"""`dexsafe robot-sim`: the MuJoCo relocate hand in its own process, standing in for the robot.

Per tick it publishes the ball's pose, the target's pose (stamped with the time the goal was set: a new
stamp is a new task) and then the joint states, all stamped now; the command that answers those joint states
(its header carries their stamp) is applied at the next tick. A command that has not arrived by then
is counted as missed and the previous setpoint is kept, as a servo would; the hold command (a trajectory
with no point) applies the gravity-compensated hold. Episode k resets with `dexsafe eval`'s seed k, so
success and violations compare with `dexsafe eval` of the same policy and shield.

In lockstep (`lockstep=true`) the run does not depend on the machine's load: the inputs block rather than
drop, each new goal is put until the bridge's status acknowledges it (`task_stamp`), and a state whose
answer does not come within 0.2 s is put again (the bridge answers a repeated stamp with the same
command). Each episode records the SHA-256 of its executed actions, so two runs can be compared exactly.

The hand can differ from the model the bridge predicts with (`plant_scale` p, `plant_delay` k, `plant_seed`;
off by default): episode k's plant is the one `dexsafe eval` with the same `env.plant_*` draws for its episode k
(`ConstrainedRelocateEnv(plant=...)`, drawn from (plant_seed, the reset seed)), and each command received is
applied k steps late, whatever it is (a command, the hold, or the previous setpoint kept for a missed one).
The `--out` file records the plant (`plant`) and each episode's plant seed.
"""

from __future__ import annotations

import hashlib
import json
import signal
import threading
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from service.bridge import ros
from service.bridge.config import RobotSimConfig
from service.bridge.hand import HandModel, actuated_joints
from service.bridge.keys import robot_keys
from service.task.env import ConstrainedRelocateEnv


class EpisodeResult(NamedTuple):
    index: int  # type: ignore[assignment]  # shadows tuple.index, unused on these records
    seed: int
    success: bool
    violations: int  # sum over steps of violated constraints, as `dexsafe eval`
    violating_steps: int
    constrained_steps: int
    cost: float
    holds: int  # hold commands applied
    missed: int  # ticks without the answering command in time
    policy_versions: list[int]  # the versions that produced this episode's commands (from command_status)
    actions_sha256: str  # of every executed action's float64 bytes, in order: equal runs give equal digests
    plant_seed: list[int] | None = None  # the plant's draw_factors seed (plant_seed, reset seed); None: the model


#: The bridge's status values that say how its shield ran, recorded in the --out file.
_BRIDGE_SHIELD = ("shield_enabled", "shield_knows_delay", "control_delay")

#: Lockstep: how long to wait for an answer before putting the same joint state again.
_RESEND_S = 0.2


class _Answer(NamedTuple):
    targets: np.ndarray | None
    joints: list[str]
    received: float  # perf_counter


class RobotSim:
    """The simulated robot's state and Zenoh I/O (its session is opened in `run`)."""

    def __init__(self, config: RobotSimConfig) -> None:
        self.config = config
        self.keys = robot_keys(config.robot)
        self.env = ConstrainedRelocateEnv(
            constraint=config.constraint, horizon=config.horizon, nonfinite_action="hold", plant=config.plant
        )
        self.hand = HandModel(self.env)
        self.command_joints = list(actuated_joints(self.env.model))
        self._cond = threading.Condition()
        self._pending: tuple[int, int] | None = None
        self._answer: _Answer | None = None
        self._versions: set[int] = set()
        self._sent: dict[tuple[int, int], float] = {}  # stamp -> perf_counter at publication, the last few
        self.round_trips_us: list[float] = []
        self.late = 0
        self.bad_commands = 0
        self.bridge_policy: str = "none"
        self.bridge_task: str = "none"  # the newest goal the bridge has acknowledged (its status's task_stamp)
        self.bridge_shield: dict[str, str] = {}  # the bridge's shield as its status reports it (enabled, told delay)
        self.resent = 0  # lockstep: joint states put again because no answer came
        self.unacknowledged_goals = 0  # lockstep: goals the bridge did not acknowledge in time
        ros.warm_up()

    # -- inputs -------------------------------------------------------------------------------------------
    def on_command(self, payload: bytes) -> None:
        received = time.perf_counter()
        try:
            cmd = ros.read_command(payload)
        except Exception:
            self.bad_commands += 1
            return
        key = ros.stamp_key(cmd.stamp)
        with self._cond:
            sent = self._sent.get(key)
            if sent is not None:  # every answer's round trip, in time or late
                self.round_trips_us.append((received - sent) * 1e6)
            if key != self._pending:
                self.late += 1
                return
            self._answer = _Answer(cmd.targets, cmd.joints, received)
            self._cond.notify_all()

    def on_command_status(self, payload: bytes) -> None:
        try:
            values = ros.read_values(ros.deserialize(payload, ros.DIAGNOSTIC_STATUS))
        except Exception:
            return
        version = values.get("policy_version", "none")
        if version.isdigit():
            self._versions.add(int(version))

    def on_status(self, payload: bytes) -> None:
        try:
            msg = ros.deserialize(payload, ros.DIAGNOSTIC_ARRAY)
            values = ros.read_values(msg.status[0])
        except Exception:
            return
        with self._cond:
            self.bridge_policy = values.get("policy_version", "none")
            self.bridge_task = values.get("task_stamp", "none")
            self.bridge_shield = {k: values[k] for k in _BRIDGE_SHIELD if k in values}
            self._cond.notify_all()

    # -- the loop -----------------------------------------------------------------------------------------
    def _action(self, answer: _Answer | None, previous: np.ndarray) -> tuple[np.ndarray, str]:
        if answer is None:
            return previous, "missed"
        if answer.targets is None:
            return self.env.hold_action(), "hold"
        if answer.joints != self.command_joints or answer.targets.shape != (len(self.command_joints),):
            self.bad_commands += 1
            return previous, "missed"
        ctrl = self.hand.servo.ctrl(answer.targets)
        return (ctrl - self.env.act_mean) / self.env.act_rng, "command"

    def run_episode(self, index: int, pubs: Any, stop: threading.Event) -> EpisodeResult | None:
        from service.rollout.runner import EVAL_STREAM, episode_seeds

        c = self.config
        seed = episode_seeds(c.seed, EVAL_STREAM, index)[0]
        _, reset_info = self.env.reset(seed=seed)
        plant_seed = reset_info.get("plant_seed")
        goal = ros.to_time(time.time())
        period = 1.0 / c.rate_hz
        previous = self.env.hold_action()
        viol = viol_steps = constrained = holds = missed = 0
        cost = 0.0
        info: dict[str, Any] = {}
        self._versions = set()
        digest = hashlib.sha256()
        identity = np.array([1.0, 0.0, 0.0, 0.0])
        if c.lockstep:  # the bridge pairs a state with the newest goal it holds: let it hold this one first
            self._announce_goal(pubs, ros.pose_stamped(goal, self.hand.measure().target_pos, identity), goal)
        next_tick = time.perf_counter()
        for _ in range(c.horizon):
            if stop.is_set():
                return None
            s = self.hand.measure()
            stamp = ros.to_time(time.time())
            with self._cond:
                self._pending, self._answer = ros.stamp_key(stamp), None
            inputs = (
                (pubs.object_pose, ros.pose_stamped(stamp, s.ball_pos, s.ball_quat)),
                (pubs.target_pose, ros.pose_stamped(goal, s.target_pos, identity)),
                (pubs.joint_states, ros.joint_state(stamp, self.hand.joints, s.qpos, s.qvel)),
            )
            for pub, message in inputs[:2]:
                pub.put(message)
            with self._cond:
                self._sent[self._pending] = time.perf_counter()
                if len(self._sent) > 50:
                    del self._sent[next(iter(self._sent))]
            inputs[2][0].put(inputs[2][1])
            next_tick += period
            with self._cond:
                if c.lockstep:
                    self._wait_in_lockstep(inputs)
                else:
                    self._cond.wait_for(
                        lambda: self._answer is not None, timeout=max(next_tick - time.perf_counter(), 0)
                    )
                answer, self._pending = self._answer, None
            if not c.lockstep:
                delay = next_tick - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                else:
                    next_tick = time.perf_counter()  # overran: restart the clock rather than burst
            action, kind = self._action(answer, previous)
            holds += kind == "hold"
            missed += kind == "missed"
            previous = action
            digest.update(np.asarray(action, dtype=np.float64).tobytes())
            _, _, _, truncated, info = self.env.step(action)
            v = info["violations"]
            viol += v
            viol_steps += v > 0
            constrained += info["constraint_active"]
            cost += info["cost"]
            if truncated:
                break
        return EpisodeResult(
            index, seed, bool(info.get("episode_success", False)), viol, viol_steps, constrained, cost, holds, missed,
            sorted(self._versions), digest.hexdigest(), None if plant_seed is None else [int(x) for x in plant_seed],
        )  # fmt: skip

    def _announce_goal(self, pubs: Any, target: bytes, goal: Any) -> None:
        """Lockstep: put the new goal's target pose until the bridge's status names it (bounded)."""
        want = f"{goal.sec}.{goal.nanosec:09d}"
        deadline = time.monotonic() + self.config.command_timeout_s
        with self._cond:
            while self.bridge_task != want:
                if time.monotonic() > deadline:
                    self.unacknowledged_goals += 1
                    return
                self._cond.release()
                try:
                    pubs.target_pose.put(target)
                finally:
                    self._cond.acquire()
                self._cond.wait_for(lambda: self.bridge_task == want, timeout=0.05)

    def _wait_in_lockstep(self, inputs: tuple[tuple[Any, bytes], ...]) -> None:
        """Wait (under the condition) for the answer; if none comes, put the same inputs again: the bridge
        answers a repeated stamp with the same command, so a lost message costs time, never a different run."""
        deadline = time.monotonic() + self.config.command_timeout_s
        while not self._cond.wait_for(lambda: self._answer is not None, timeout=_RESEND_S):
            if time.monotonic() > deadline:
                return
            self.resent += 1
            self._cond.release()
            try:
                for pub, message in inputs:
                    pub.put(message)
            finally:
                self._cond.acquire()

    def wait_for_policy(self, stop: threading.Event) -> bool:
        deadline = time.monotonic() + self.config.start_timeout_s
        while self.bridge_policy == "none":
            if stop.wait(0.05) or time.monotonic() > deadline:
                return False
        return True


class _Pubs(NamedTuple):
    joint_states: Any
    object_pose: Any
    target_pose: Any


def robot_sim_main(config: RobotSimConfig, out: Path | None = None, stop: threading.Event | None = None) -> int:
    """Run episodes until `config.episodes` are done or SIGINT/SIGTERM; print one line per episode."""
    from service.bridge.session import CONTROL_QOS, LOCKSTEP_QOS, open_session

    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    sim = RobotSim(config)
    k = sim.keys
    session = open_session(config.zenoh)
    results: list[EpisodeResult] = []
    declared: list[Any] = []
    try:
        qos = LOCKSTEP_QOS if config.lockstep else CONTROL_QOS  # lockstep: what runs must not depend on the load
        pubs = _Pubs(*(session.declare_publisher(key, **qos) for key in (k.joint_states, k.object_pose, k.target_pose)))
        declared += list(pubs)
        declared += [
            session.declare_subscriber(k.command, lambda s: sim.on_command(s.payload.to_bytes())),
            session.declare_subscriber(k.command_status, lambda s: sim.on_command_status(s.payload.to_bytes())),
            session.declare_subscriber(k.status, lambda s: sim.on_status(s.payload.to_bytes())),
        ]
        plant = config.plant
        described = f"; plant p = {plant.scale:g}, delay {plant.delay}, seed {plant.seed}" if plant.active else ""
        print(
            f"dexsafe: robot-sim {config.robot}: {config.rate_hz:g} Hz, joint states on {k.joint_states}{described}",
            flush=True,
        )
        if config.wait_for_policy:
            print("dexsafe: robot-sim waiting for the bridge's first policy", flush=True)
            if not sim.wait_for_policy(stop):
                if not stop.is_set():
                    print(f"dexsafe: no bridge policy within {config.start_timeout_s:g} s", flush=True)
                    return 1
                return 0
        index = 0
        while not stop.is_set() and (config.episodes == 0 or index < config.episodes):
            r = sim.run_episode(index, pubs, stop)
            if r is None:
                break
            results.append(r)
            print(
                f"episode {index}: success {r.success}, violations {r.violations}, violating steps "
                f"{r.violating_steps}/{r.constrained_steps}, holds {r.holds}, missed {r.missed}, "
                f"policy {r.policy_versions}",
                flush=True,
            )
            index += 1
    finally:
        for entity in reversed(declared):
            try:
                entity.undeclare()
            except Exception:
                pass
        session.close()
    summary = summarize(config, sim, results)
    if results:
        lo, hi = summary["success_ci"]
        print(
            f"{len(results)} episodes: success {summary['success_rate']:.1f} % "
            f"[95 % CI {lo:.1f}-{hi:.1f}], "
            f"violations per episode {summary['violations_per_episode']:.2f} ± {summary['violations_ci']:.2f}; "
            f"round trip p50 {summary['round_trip_us_p50']:.0f} µs, "
            f"p99 {summary['round_trip_us_p99']:.0f} µs; missed {summary['missed']}, holds {summary['holds']}",
            flush=True,
        )
    if out is not None:
        out.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


def summarize(config: RobotSimConfig, sim: RobotSim, results: list[EpisodeResult]) -> dict[str, Any]:
    """What the --out file holds: the settings that ran (the plant among them), the round trips, the episodes."""
    from service.training.stats import mean_ci95, wilson_ci95

    rtt = np.asarray(sim.round_trips_us) if sim.round_trips_us else np.full(1, np.nan)
    summary: dict[str, Any] = {
        "episodes": len(results),
        "rate_hz": config.rate_hz,
        "lockstep": config.lockstep,
        # Which plant ran: p = 0 and delay 0 is the model itself; each episode's plant_seed draws its factors.
        "plant": {"scale": config.plant_scale, "delay": config.plant_delay, "seed": config.plant_seed},
        "bridge_shield": sim.bridge_shield,
        "round_trip_us_p50": float(np.percentile(rtt, 50)),
        "round_trip_us_p99": float(np.percentile(rtt, 99)),
        "round_trip_us_max": float(np.max(rtt)),
        "round_trips": len(sim.round_trips_us),
        "round_trips_us": [round(x, 1) for x in sim.round_trips_us],  # every one, for pooled percentiles
        "late_commands": sim.late,
        "bad_commands": sim.bad_commands,
        "resent_states": sim.resent,
        "unacknowledged_goals": sim.unacknowledged_goals,
        "results": [r._asdict() for r in results],
    }
    if results:
        n_success = sum(r.success for r in results)
        mean_v, ci_v = mean_ci95(np.array([r.violations for r in results], dtype=np.float64))
        lo, hi = wilson_ci95(n_success, len(results))
        summary |= {
            "success_rate": 100.0 * n_success / len(results),
            "success_ci": [100 * lo, 100 * hi],
            "violations_per_episode": mean_v,
            "violations_ci": ci_v,
            "missed": sum(r.missed for r in results),
            "holds": sum(r.holds for r in results),
        }
    return summary
