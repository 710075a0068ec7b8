"""`dexsafe bridge`: the robot-side process that runs streamed policies with the shield at the control rate.

`BridgeCore` is the whole behaviour with no network: it takes payloads (policy messages, ROS 2 joint states
and poses) and returns payloads to publish (commands, statuses). `run_bridge` wires it to Zenoh:
subscribers call into the core, whose answers are put on the robot's keys; the main thread runs the
watchdog, the once-a-second status and, until a policy arrives, the query of `dexsafe/NAME/policy/latest`.

Threads: Zenoh delivers samples on its own threads. A joint state's whole step (decode, checks, model sync,
policy, shield, encode) runs under one lock, and reads the running policy once at its start, so a policy
swapped in by the policy subscriber takes effect between two control steps, never within one.
"""

from __future__ import annotations

import logging
import math
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from enum import StrEnum
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from learner.networks import NumpyPolicy
from service.bridge import ros, wire
from service.bridge.config import BridgeConfig
from service.bridge.controller import Controller
from service.bridge.hand import HAND_JOINTS, HandState, actuated_joints, robot_spec
from service.bridge.keys import robot_keys

log = logging.getLogger(__name__)


class StateError(StrEnum):
    """Why a joint state got the hold command instead of an action."""

    UNDECODABLE = "undecodable"  # not a CDR JointState
    WRONG_COUNT = "wrong_count"  # not 30 joints, or positions/velocities of another length
    WRONG_JOINTS = "wrong_joints"  # other joint names (or one twice)
    NONFINITE = "nonfinite"  # NaN or inf in positions, velocities or poses
    STALE_STAMP = "stale_stamp"  # stamped too long ago, in the future, or not after the last one
    NO_OBJECT_POSE = "no_object_pose"  # no ball pose received yet
    STALE_POSE = "stale_pose"  # the ball pose's stamp is too far from the joint state's
    NO_TARGET = "no_target"  # no target pose received yet
    NO_POLICY = "no_policy"  # no policy accepted yet
    POLICY_NONFINITE = "policy_nonfinite"  # the policy's output is not finite (and the shield is off or inactive)


class RunningPolicy(NamedTuple):
    policy: NumpyPolicy
    header: wire.PolicyHeader
    signed: bool
    source: str  # "put" or "query"
    delivery_ms: float  # publication to swap


class Outgoing(NamedTuple):
    command: bytes  # trajectory_msgs/JointTrajectory
    status: bytes  # diagnostic_msgs/DiagnosticStatus


class _Pose(NamedTuple):
    stamp: Any
    t: float
    position: NDArray[np.float64]
    quat: NDArray[np.float64]


class _Pending(NamedTuple):
    """A joint state that passed its own checks, in the model's joint order, waiting to be paired."""

    stamp: Any
    key: tuple[int, int]
    t: float
    qpos: NDArray[np.float64]
    qvel: NDArray[np.float64]
    arrived: float  # monotonic


_POSES_KEPT = 32  # ball poses kept by stamp: 0.3 s at 100 Hz, far beyond any wait
_TARGETS_KEPT = 4


def _stamp_text(key: tuple[int, int] | None) -> str:
    return "none" if key is None else f"{key[0]}.{key[1]:09d}"


class BridgeCore:
    """Policy verification and swapping, input checks, the control step and the statuses (no network)."""

    def __init__(self, config: BridgeConfig, key: bytes | None, *, insecure: bool = False) -> None:
        if key is None and not insecure:
            raise ValueError(
                "the bridge needs the policy stream's HMAC key: --key FILE or $DEXSAFE_BRIDGE_KEY "
                "(or --insecure to accept unauthenticated policies, never on a real robot)"
            )
        self.config = config
        self.key = key
        self.keys = robot_keys(config.robot)
        self.name = f"dexsafe/{config.robot}/bridge"
        self.controller = Controller(config.constraint, config.shield, config.control_delay)
        self.spec = robot_spec(self.controller.env, config.robot)
        self.joints = self.spec.joints
        self.command_joints = actuated_joints(self.controller.env.model)
        self.period_s = 0.01
        ros.warm_up()
        self._running: RunningPolicy | None = None
        self._policy_lock = threading.RLock()  # _reject takes it again inside offer_policy
        self._lock = threading.Lock()
        self._orders: dict[tuple[str, ...], NDArray[np.intp] | None] = {}
        self._balls: dict[tuple[int, int], _Pose] = {}  # by stamp, the last _POSES_KEPT received
        self._targets: dict[tuple[int, int], _Pose] = {}  # by stamp (a goal), the last _TARGETS_KEPT
        self._target_key: tuple[int, int] | None = None  # the goal of the last paired state
        self._pending: _Pending | None = None  # a checked joint state waiting for its ball pose
        self._last_answer: tuple[tuple[int, int], Outgoing] | None = None  # the last command, by its stamp
        self._task_stamp: tuple[int, int] | None = None
        self._last_stamp: tuple[int, int] | None = None
        self._last_state_mono: float | None = None
        self._last_stamp_t: float | None = None
        self.watchdog_tripped = False
        self.started = time.monotonic()
        # counters: cumulative, and per status period (rate, compute times, shield telemetry)
        self.rejects: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()
        self.duplicates = 0
        self.accepted = 0
        self.commands = 0
        self.holds = 0
        self.watchdog_trips = 0
        self.shield_counts: Counter[str] = Counter()
        self.last_reject = ""
        self.pose_pairs: Counter[str] = Counter()  # exact, within_skew, outside_skew (the last: stale_pose holds)
        self.repeated_states = 0
        self._period_skew_ms: list[float] = []
        self._period_commands = 0
        self._period_compute_us: list[float] = []
        self._period_start = time.monotonic()

    # -- policies -----------------------------------------------------------------------------------------
    @property
    def running(self) -> RunningPolicy | None:
        return self._running

    def offer_policy(self, data: bytes, source: str) -> tuple[str, int]:
        """Verify a policy message and swap it in if it is newer; returns (outcome, version): outcome is
        "accepted", "duplicate" or a `RejectReason` value. Never raises for a bad message."""
        received = time.time()
        try:
            msg = wire.decode(data, self.key)
            wire.check_compatible(msg, self.spec)
            policy = NumpyPolicy(msg.params)  # built before the lock: the swap itself is one assignment
        except wire.PolicyRejected as e:
            return self._reject(e.reason.value, e.detail, source), -1
        except (ValueError, KeyError) as e:  # a signed message whose arrays NumpyPolicy cannot use
            return self._reject(wire.RejectReason.WRONG_SHAPE.value, str(e), source), -1
        except Exception as e:  # a check that missed a case: refused and counted all the same, never raised
            log.exception("unexpected error verifying a policy message")
            detail = f"unexpected {type(e).__name__}: {e}"
            return self._reject(wire.RejectReason.MALFORMED.value, detail, source), -1
        h = msg.header
        with self._policy_lock:
            current = self._running
            if current is not None and h.version <= current.header.version:
                if h.version == current.header.version and h.policy_sha256 == current.header.policy_sha256:
                    self.duplicates += 1
                    return "duplicate", h.version
                detail = f"v{h.version} is not newer than the running v{current.header.version}"
                return self._reject(wire.RejectReason.STALE_VERSION.value, detail, source), h.version
            delivery_ms = (received - h.published_at) * 1e3
            self._running = RunningPolicy(policy, h, msg.signed, source, delivery_ms)
            self.accepted += 1
        mismatch = self._settings_mismatch(h)
        log.info(
            "policy v%d swapped in (run %s, iteration %d, %s, via %s, %.1f ms after publication)%s",
            h.version, h.run, h.iteration, "signed" if msg.signed else "UNSIGNED", source, delivery_ms,
            f"; trained with other settings: {mismatch}" if mismatch else "",
        )  # fmt: skip
        return "accepted", h.version

    def policy_event(self, data: bytes, source: str) -> bytes:
        """`offer_policy`, then the status that goes out at once for every policy event: accepted, refused or
        a duplicate (the contract says "at every policy event"; a duplicate's used to wait for the 1 Hz one)."""
        self.offer_policy(data, source)
        return self.status(period=False)

    def _reject(self, reason: str, detail: str, source: str) -> str:
        with self._policy_lock:
            self.rejects[reason] += 1
            self.last_reject = f"{reason}: {detail}"
        log.warning("policy message refused (%s, via %s): %s", reason, source, detail)
        return reason

    def _settings_mismatch(self, h: wire.PolicyHeader) -> str:
        """Which of the policy's training settings differ from the bridge's own (reported, not enforced)."""
        ours = self.config.constraint.model_dump(mode="json")
        diffs = [
            f"constraint.{k}={h.constraint[k]!r} (bridge: {v!r})"
            for k, v in ours.items()
            if k in h.constraint and h.constraint[k] != v
        ]
        if h.shield.get("enabled") and not self.config.shield.enabled:
            diffs.append("trained with the shield on, the bridge's is off")
        return ", ".join(diffs)

    # -- robot inputs -------------------------------------------------------------------------------------
    # Zenoh delivers each key's samples on its own thread, so a joint state may arrive before the ball pose
    # published just before it (a probe here: 883 of 3,000 with Zenoh's default QoS). The bridge therefore
    # pairs by stamp, not by arrival: a joint state waits (up to `pose_wait_s`) for the ball pose of its own
    # stamp, and the step runs on whichever of the two arrives second. The target is the newest one stamped
    # at or before the joint state.
    def on_object_pose(self, payload: bytes) -> list[Outgoing]:
        """Keep the ball pose; if a joint state is waiting for this very stamp, its answer."""
        pose = self._pose(payload)
        if pose is None:
            return []
        with self._lock:
            self._balls[ros.stamp_key(pose.stamp)] = pose
            while len(self._balls) > _POSES_KEPT:
                del self._balls[next(iter(self._balls))]
            pending = self._pending
            if pending is not None and pending.key == ros.stamp_key(pose.stamp):
                self._pending = None
                return [self._answer(pending)]
        return []

    def on_target_pose(self, payload: bytes) -> bytes | None:
        """Keep the target pose; a goal not seen before is acknowledged at once with the status (whose
        `task_stamp` names it), so a robot can wait for it before the first joint state of the task."""
        pose = self._pose(payload)
        if pose is None:
            return None
        key = ros.stamp_key(pose.stamp)
        with self._lock:
            # acknowledged when new, and again while no joint state has been paired with it (the robot is
            # waiting for the acknowledgement and puts it again: the first status may have been dropped)
            ack = key not in self._targets or key != self._target_key
            self._targets[key] = pose
            while len(self._targets) > _TARGETS_KEPT:
                del self._targets[min(self._targets)]
        return self.status(period=False) if ack else None

    @staticmethod
    def _pose(payload: bytes) -> _Pose | None:
        try:
            p = ros.read_pose(payload)
        except Exception:  # rosbags raises several types for garbage; a bad pose is simply absent
            return None
        return _Pose(p.stamp, ros.from_time(p.stamp), p.position, p.quat_wxyz)

    def on_joint_state(self, payload: bytes) -> list[Outgoing]:
        """The answers (commands or holds, each with its status) that this joint state completes: its own if
        its ball pose is in (or it is refused), none while it waits for its pose, and first the answer of an
        earlier state it supersedes in that wait."""
        now = time.time()
        with self._lock:
            self._last_state_mono = time.monotonic()
            self.watchdog_tripped = False
            try:
                msg = ros.deserialize(payload, ros.JOINT_STATE)
            except Exception:
                return [self._hold(None, StateError.UNDECODABLE, "not a CDR sensor_msgs/JointState")]
            stamp = msg.header.stamp
            key = ros.stamp_key(stamp)
            if self._last_answer is not None and key == self._last_answer[0]:
                self.repeated_states += 1  # the robot asks again (its answer was lost): the same answer
                return [self._last_answer[1]]
            if self._pending is not None and key == self._pending.key:
                return []  # already waiting for this one's pose
            out = []
            if self._pending is not None:  # superseded while waiting: answered with the poses there are
                out.append(self._answer(self._pending))
                self._pending = None
            checked = self._check(msg, now)
            if not isinstance(checked, _Pending):
                return [*out, self._hold(stamp, *checked)]
            if key in self._balls or self.config.pose_wait_s == 0:
                return [*out, self._answer(checked)]
            self._pending = checked
            return out

    def expire(self) -> list[Outgoing]:
        """The answer of a joint state whose ball pose has not come within `pose_wait_s` (main thread)."""
        with self._lock:
            pending = self._pending
            if pending is None or time.monotonic() - pending.arrived < self.config.pose_wait_s:
                return []
            self._pending = None
            return [self._answer(pending)]

    def _answer(self, state: _Pending) -> Outgoing:
        """Pair a checked joint state with its poses and run the control step (under the lock)."""
        start = time.perf_counter()
        stamp = state.stamp
        paired = self._pair(state)
        if not isinstance(paired, HandState):
            return self._hold(stamp, *paired)
        target_key = self._target_key
        if target_key != self._task_stamp:
            self.controller.start_task(paired)
            self._task_stamp = target_key
        running = self._running  # read once: a swap lands between steps
        if running is None:
            return self._hold(stamp, StateError.NO_POLICY, "no policy received yet")
        decision = self.controller.step(running.policy, paired)
        if decision is None:
            return self._hold(stamp, StateError.POLICY_NONFINITE, "the policy's action is not finite")
        self._last_stamp = state.key
        command = ros.command(stamp, self.command_joints, decision.targets, self.period_s)
        self.commands += 1
        self._period_commands += 1
        if decision.constraint_active and self.config.shield.enabled:
            self.shield_counts[decision.status] += 1
        self._period_compute_us.append((time.perf_counter() - start) * 1e6)
        level = ros.OK if decision.status == "inactive" else ros.WARN
        status = ros.serialize(
            ros.diagnostic(
                level,
                self.name,
                decision.status,
                self.config.robot,
                {
                    "stamp": f"{stamp.sec}.{stamp.nanosec:09d}",
                    "policy_version": running.header.version,
                    "task_stamp": _stamp_text(target_key),
                    "shield_status": decision.status,
                    "shield_correction": decision.correction,
                    "constraint_active": decision.constraint_active,
                },
            )
        )
        out = Outgoing(command, status)
        self._last_answer = (state.key, out)
        return out

    def _check(self, msg: Any, now: float) -> _Pending | tuple[StateError, str]:
        """The joint state's own checks (names, count, finite, stamp)."""
        names = tuple(msg.name)
        n = len(names)
        if n != HAND_JOINTS or len(msg.position) != n or len(msg.velocity) != n:
            return StateError.WRONG_COUNT, (
                f"{n} names, {len(msg.position)} positions, {len(msg.velocity)} velocities (want {HAND_JOINTS} each)"
            )
        order = self._order(names)
        if order is None:
            unknown = sorted(set(names) - set(self.joints))
            return StateError.WRONG_JOINTS, f"unknown or repeated joint names {unknown[:5]}"
        qpos = np.asarray(msg.position, dtype=np.float64)[order]
        qvel = np.asarray(msg.velocity, dtype=np.float64)[order]
        if not (math.isfinite(float(qpos.sum())) and math.isfinite(float(qvel.sum()))):
            return StateError.NONFINITE, "NaN or inf in the joint state"
        t = ros.from_time(msg.header.stamp)
        age = now - t
        if abs(age) > self.config.max_state_age_s:
            return StateError.STALE_STAMP, f"stamped {age * 1e3:.1f} ms {'ago' if age > 0 else 'ahead'}"
        key = ros.stamp_key(msg.header.stamp)
        if self._last_stamp is not None and key <= self._last_stamp:
            return StateError.STALE_STAMP, "not after the previous joint state's stamp"
        return _Pending(msg.header.stamp, key, t, qpos, qvel, time.monotonic())

    def _pair(self, state: _Pending) -> HandState | tuple[StateError, str]:
        """The ball pose of the state's own stamp (else the nearest in time) and the newest target stamped at
        or before it (else the newest), checked."""
        ball = self._balls.get(state.key)
        if ball is None and self._balls:
            ball = min(self._balls.values(), key=lambda p: abs(p.t - state.t))
        if ball is None:
            return StateError.NO_OBJECT_POSE, "no object pose received yet"
        if not self._targets:
            return StateError.NO_TARGET, "no target pose received yet"
        earlier = [k for k in self._targets if k <= state.key]
        self._target_key = max(earlier) if earlier else max(self._targets)
        target = self._targets[self._target_key]
        skew = abs(ball.t - state.t)
        if skew > self.config.max_pose_skew_s:
            self.pose_pairs["outside_skew"] += 1
            return StateError.STALE_POSE, f"the object pose is {skew * 1e3:.1f} ms from the joint state"
        self.pose_pairs["exact" if ros.stamp_key(ball.stamp) == state.key else "within_skew"] += 1
        self._period_skew_ms.append(skew * 1e3)
        poses = np.concatenate([ball.position, ball.quat, target.position])
        if not math.isfinite(float(poses.sum())) or not np.linalg.norm(ball.quat) > 0.5:
            return StateError.NONFINITE, "NaN, inf or a zero quaternion in the poses"
        quat = ball.quat / np.linalg.norm(ball.quat)
        if self._last_stamp_t is not None:
            self.period_s = min(max(state.t - self._last_stamp_t, 1e-3), 0.1)
        self._last_stamp_t = state.t
        return HandState(state.qpos, state.qvel, ball.position, quat, target.position)

    def _order(self, names: tuple[str, ...]) -> NDArray[np.intp] | None:
        """Indices that put a message's joints in the model's order (None: not exactly the model's joints)."""
        if names not in self._orders:
            index = {name: i for i, name in enumerate(names)}
            ok = len(index) == len(names) and set(index) == set(self.joints)
            self._orders[names] = np.array([index[j] for j in self.joints], dtype=np.intp) if ok else None
        return self._orders[names]

    def _hold(self, stamp: Any, error: StateError, detail: str) -> Outgoing:
        self.errors[error.value] += 1
        return self.hold_message(
            stamp, ros.ERROR if error is not StateError.NO_POLICY else ros.WARN, error.value, detail
        )

    def _latest_target_text(self) -> str:
        return _stamp_text(max(self._targets) if self._targets else None)

    def hold_message(self, stamp: Any, level: int, reason: str, detail: str) -> Outgoing:
        self.holds += 1
        stamp = stamp if stamp is not None else ros.to_time(time.time())
        command = ros.command(stamp, self.command_joints, None, self.period_s)
        running = self._running
        values = {
            "stamp": f"{stamp.sec}.{stamp.nanosec:09d}",
            "policy_version": running.header.version if running else "none",
            "reason": reason,
            "detail": detail,
        }
        return Outgoing(
            command, ros.serialize(ros.diagnostic(level, self.name, f"hold: {reason}", self.config.robot, values))
        )

    # -- the main thread's duties -------------------------------------------------------------------------
    def watchdog(self) -> Outgoing | None:
        """The hold command when joint states have stopped for longer than the watchdog time (once per trip)."""
        with self._lock:
            last = self._last_state_mono
            if last is None or self.watchdog_tripped:
                return None
            silent = time.monotonic() - last
            if silent <= self.config.watchdog_s:
                return None
            self.watchdog_tripped = True
            self.watchdog_trips += 1
            log.warning("no joint state for %.0f ms: commanding hold", silent * 1e3)
            return self.hold_message(None, ros.STALE, "watchdog", f"no joint state for {silent * 1e3:.0f} ms")

    def status(self, period: bool = True) -> bytes:
        """diagnostic_msgs/DiagnosticArray: policy, rejects, input errors, shield statistics, control rate.

        `period`: the once-a-second status, which closes the period of its rates, percentiles and telemetry;
        an event's status (a policy, a goal) reports the period so far and leaves it open."""
        with self._lock:
            now = time.monotonic()
            rate = self._period_commands / max(now - self._period_start, 1e-9)
            compute = np.asarray(self._period_compute_us) if self._period_compute_us else np.full(1, math.nan)
            skew = np.asarray(self._period_skew_ms) if self._period_skew_ms else np.zeros(1)
            if period:
                self._period_start, self._period_commands, self._period_compute_us = now, 0, []
                self._period_skew_ms = []
                telemetry = self.controller.reset_telemetry().metrics()
            else:
                telemetry = self.controller.telemetry.metrics()
            errors = dict(self.errors)
            counts = dict(self.shield_counts)
            commands, holds, trips, tripped = self.commands, self.holds, self.watchdog_trips, self.watchdog_tripped
            pairs, repeated, task = dict(self.pose_pairs), self.repeated_states, self._latest_target_text()
        with self._policy_lock:
            running = self._running
            rejects = dict(self.rejects)
            duplicates, accepted, last_reject = self.duplicates, self.accepted, self.last_reject
        values: dict[str, Any] = {
            "policy_version": running.header.version if running else "none",
            "policy_run": running.header.run if running else "",
            "policy_iteration": running.header.iteration if running else "",
            "policy_sha256": running.header.policy_sha256[:16] if running else "",
            "policy_signed": running.signed if running else "",
            "policy_source": running.source if running else "",
            "policy_delivery_ms": round(running.delivery_ms, 3) if running else "",
            "policies_accepted": accepted,
            "policy_duplicates": duplicates,
            "rejects_total": sum(rejects.values()),
            **{f"rejects_{r.value}": rejects.get(r.value, 0) for r in wire.RejectReason},
            "last_reject": last_reject,
            "commands": commands,
            "holds": holds,
            **{f"errors_{e.value}": errors.get(e.value, 0) for e in StateError},
            **{f"pose_pairs_{k}": pairs.get(k, 0) for k in ("exact", "within_skew", "outside_skew")},
            "pose_skew_ms_max_last_period": round(float(skew.max()), 3),
            "repeated_states": repeated,
            "task_stamp": task,
            "watchdog_trips": trips,
            "watchdog_tripped": tripped,
            "control_rate_hz": round(rate, 2),
            "compute_us_p50": round(float(np.percentile(compute, 50)), 1),
            "compute_us_p99": round(float(np.percentile(compute, 99)), 1),
            "shield_enabled": self.config.shield.enabled,
            "shield_knows_delay": self.controller.plant is not None,  # told the robot's latency and using it
            "control_delay": self.config.control_delay,
            **{f"shield_{k}": v for k, v in counts.items()},
            **{k.replace("/", "_") + "_last_period": v for k, v in telemetry.items()},
            "uptime_s": round(now - self.started, 1),
        }
        if tripped:
            level, message = ros.STALE, "watchdog: no joint states, holding"
        elif running is None:
            level, message = ros.WARN, "waiting for a policy"
        else:
            level, message = ros.OK, f"running policy v{running.header.version}"
        status = ros.diagnostic(level, self.name, message, self.config.robot, values)
        return ros.diagnostic_array(ros.to_time(time.time()), [status])


# -- Zenoh wiring -------------------------------------------------------------------------------------------
def run_bridge(core: BridgeCore, stop: threading.Event, ready: Callable[[], None] | None = None) -> None:
    """Serve `core` on the robot's keys until `stop` is set. Opens and closes its own session."""
    import zenoh

    from service.bridge.session import CONTROL_QOS, open_session

    k = core.keys
    session = open_session(core.config.zenoh)
    declared: list[Any] = []
    try:
        command_pub = session.declare_publisher(k.command, **CONTROL_QOS)
        command_status_pub = session.declare_publisher(k.command_status, **CONTROL_QOS)
        status_pub = session.declare_publisher(k.status, congestion_control=zenoh.CongestionControl.DROP)
        declared += [command_pub, command_status_pub, status_pub]

        def put(out: Outgoing | None) -> None:
            if out is not None:
                command_pub.put(out.command)  # the command first: the status is not on the latency path
                command_status_pub.put(out.status)

        def put_all(outs: list[Outgoing]) -> None:
            for out in outs:
                put(out)

        def on_target(payload: bytes) -> None:
            ack = core.on_target_pose(payload)
            if ack is not None:
                status_pub.put(ack)

        def on_policy(sample: zenoh.Sample, source: str = "put") -> None:
            status_pub.put(core.policy_event(sample.payload.to_bytes(), source))

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                on_policy(reply.ok, "query")

        declared += [
            session.declare_subscriber(k.object_pose, lambda s: put_all(core.on_object_pose(s.payload.to_bytes()))),
            session.declare_subscriber(k.target_pose, lambda s: on_target(s.payload.to_bytes())),
            session.declare_subscriber(k.joint_states, lambda s: put_all(core.on_joint_state(s.payload.to_bytes()))),
            session.declare_subscriber(k.policy, on_policy),
            session.liveliness().declare_token(k.alive),
        ]
        next_status = next_query = time.monotonic()
        if ready is not None:
            ready()
        while not stop.wait(0.001 if core.config.pose_wait_s < 0.01 else 0.005):
            now = time.monotonic()
            put_all(core.expire())
            put(core.watchdog())
            if core.running is None and now >= next_query:
                session.get(k.policy_latest, on_reply, timeout=core.config.query_period_s)
                next_query = now + core.config.query_period_s
            if now >= next_status:
                status_pub.put(core.status())
                if core.watchdog_tripped:  # repeated while silent, for a driver that reconnects
                    put(core.hold_message(None, ros.STALE, "watchdog", "no joint states"))
                next_status = now + core.config.status_period_s
    finally:
        for entity in reversed(declared):
            try:
                entity.undeclare()
            except Exception:  # already gone with a closing session
                pass
        session.close()


def bridge_main(config: BridgeConfig, key: bytes | None, *, insecure: bool) -> int:
    """`dexsafe bridge`: build the core (model, shield), serve until SIGINT/SIGTERM."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s", stream=sys.stderr)
    if insecure:
        print(
            "dexsafe: WARNING: --insecure: policy messages are NOT authenticated; anyone who can reach this "
            "bridge's Zenoh network can make this robot run any policy",
            file=sys.stderr,
            flush=True,
        )
    core = BridgeCore(config, key, insecure=insecure)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    k = core.keys

    def ready() -> None:
        print(
            f"dexsafe: bridge for robot {config.robot} ready: listening {list(config.zenoh.listen)}, connecting "
            f"{list(config.zenoh.connect)}; policies on {k.policy}, joint states on {k.joint_states}, commands "
            f"on {k.command}; shield {'on' if config.shield.enabled else 'OFF'}"
            + (f", told a delay of {config.control_delay} steps" if core.controller.plant is not None else ""),
            flush=True,
        )

    run_bridge(core, stop, ready)
    print(f"dexsafe: bridge stopped after {core.commands} commands ({core.holds} holds)", flush=True)
    return 0
