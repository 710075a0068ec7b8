"""ROS 2 messages on the robot keys, CDR-encoded by rosbags' type store (no ROS install needed).

The types are the ROS 2 Humble definitions shipped with rosbags; these messages are the same in every ROS 2
release since Foxy. Payloads are what a ROS 2 node puts on the wire (CDR with its 4-byte encapsulation
header), which is what zenoh-bridge-ros2dds forwards. The contract (which fields mean what) is in
docs/bridge.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
DIAGNOSTIC_STATUS = "diagnostic_msgs/msg/DiagnosticStatus"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"

_T = TYPESTORE.types
Time = _T["builtin_interfaces/msg/Time"]
Duration = _T["builtin_interfaces/msg/Duration"]
Header = _T["std_msgs/msg/Header"]
JointState = _T[JOINT_STATE]
PoseStamped = _T[POSE_STAMPED]
Pose = _T["geometry_msgs/msg/Pose"]
Point = _T["geometry_msgs/msg/Point"]
Quaternion = _T["geometry_msgs/msg/Quaternion"]
JointTrajectory = _T[JOINT_TRAJECTORY]
JointTrajectoryPoint = _T["trajectory_msgs/msg/JointTrajectoryPoint"]
DiagnosticStatus = _T[DIAGNOSTIC_STATUS]
DiagnosticArray = _T[DIAGNOSTIC_ARRAY]
KeyValue = _T["diagnostic_msgs/msg/KeyValue"]
OK, WARN, ERROR, STALE = 0, 1, 2, 3  # DiagnosticStatus levels
_EMPTY = np.zeros(0)


def to_time(t: float) -> Any:
    """Seconds (Unix time) as builtin_interfaces/Time."""
    sec = math.floor(t)
    nanosec = min(round((t - sec) * 1e9), 999_999_999)
    return Time(sec=int(sec), nanosec=int(nanosec))


def from_time(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_key(stamp: Any) -> tuple[int, int]:
    """An exact, hashable form of a stamp (floats would round)."""
    return (int(stamp.sec), int(stamp.nanosec))


def serialize(msg: Any) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes | bytearray | memoryview, typename: str) -> Any:
    return TYPESTORE.deserialize_cdr(bytes(data), typename)


# -- robot -> bridge -----------------------------------------------------------------------------------------
def joint_state(stamp: Any, names: Sequence[str], position: NDArray, velocity: NDArray) -> bytes:
    return serialize(
        JointState(
            header=Header(stamp=stamp, frame_id=""),
            name=list(names),
            position=np.asarray(position, dtype=np.float64),
            velocity=np.asarray(velocity, dtype=np.float64),
            effort=_EMPTY,
        )
    )


def pose_stamped(stamp: Any, position: NDArray, quat_wxyz: NDArray, frame_id: str = "world") -> bytes:
    w, x, y, z = (float(v) for v in quat_wxyz)
    px, py, pz = (float(v) for v in position)
    return serialize(
        PoseStamped(
            header=Header(stamp=stamp, frame_id=frame_id),
            pose=Pose(position=Point(x=px, y=py, z=pz), orientation=Quaternion(x=x, y=y, z=z, w=w)),
        )
    )


class PoseReading(NamedTuple):
    stamp: Any
    position: NDArray[np.float64]
    quat_wxyz: NDArray[np.float64]


def read_pose(data: bytes | bytearray | memoryview) -> PoseReading:
    m = deserialize(data, POSE_STAMPED)
    p, q = m.pose.position, m.pose.orientation
    return PoseReading(m.header.stamp, np.array([p.x, p.y, p.z]), np.array([q.w, q.x, q.y, q.z]))


# -- bridge -> robot -----------------------------------------------------------------------------------------
def command(stamp: Any, joints: Sequence[str], targets: NDArray | None, period_s: float) -> bytes:
    """A JointTrajectory with one point (joint position targets, reached after one control period), or with
    no point at all: hold. An empty trajectory is what ros2_controllers' joint trajectory controller takes
    as "stop and hold the current position"."""
    points = []
    if targets is not None:
        points.append(
            JointTrajectoryPoint(
                positions=np.asarray(targets, dtype=np.float64),
                velocities=_EMPTY,
                accelerations=_EMPTY,
                effort=_EMPTY,
                time_from_start=Duration(sec=0, nanosec=round(period_s * 1e9)),
            )
        )
    return serialize(JointTrajectory(header=Header(stamp=stamp, frame_id=""), joint_names=list(joints), points=points))


class CommandReading(NamedTuple):
    stamp: Any
    joints: list[str]
    targets: NDArray[np.float64] | None  # None: hold


def read_command(data: bytes | bytearray | memoryview) -> CommandReading:
    m = deserialize(data, JOINT_TRAJECTORY)
    targets = np.asarray(m.points[0].positions, dtype=np.float64) if m.points else None
    return CommandReading(m.header.stamp, list(m.joint_names), targets)


def diagnostic(level: int, name: str, message: str, hardware_id: str, values: Mapping[str, Any]) -> Any:
    return DiagnosticStatus(
        level=level,
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=str(k), value=_text(v)) for k, v in values.items()],
    )


def diagnostic_array(stamp: Any, statuses: Sequence[Any]) -> bytes:
    return serialize(DiagnosticArray(header=Header(stamp=stamp, frame_id=""), status=list(statuses)))


def read_values(status: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def warm_up() -> None:
    """Encode and decode each message type once: rosbags generates its codecs on first use (tens of ms),
    which must not fall on the first control step."""
    stamp = to_time(0.0)
    read_command(command(stamp, ["j"], np.zeros(1), 0.01))
    read_pose(pose_stamped(stamp, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])))
    deserialize(joint_state(stamp, ["j"], np.zeros(1), np.zeros(1)), JOINT_STATE)
    status = diagnostic(OK, "n", "m", "h", {"k": 1})
    deserialize(serialize(status), DIAGNOSTIC_STATUS)
    deserialize(diagnostic_array(stamp, [status]), DIAGNOSTIC_ARRAY)


def _text(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)  # round-trips exactly
    return str(v)
