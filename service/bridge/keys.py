"""The key expressions of one robot, named like ROS 2 topics.

zenoh-bridge-ros2dds maps the ROS 2 topic `/dexsafe/NAME/joint_states` to the Zenoh key
`dexsafe/NAME/joint_states` (the leading slash dropped), so a ROS 2 hand driver reaches these keys through
it with no code of ours. The policy keys carry dexsafe's own signed format (`wire.py`), not ROS messages.
"""

from __future__ import annotations

from typing import NamedTuple

from service.bridge.config import check_robot_name


class RobotKeys(NamedTuple):
    policy: str  # signed policy messages (wire.py)
    policy_latest: str  # queryable: the latest policy, for a bridge that joins late
    joint_states: str  # sensor_msgs/msg/JointState, robot -> bridge
    object_pose: str  # geometry_msgs/msg/PoseStamped, the ball
    target_pose: str  # geometry_msgs/msg/PoseStamped, the goal; a new stamp starts a new task
    command: str  # trajectory_msgs/msg/JointTrajectory, bridge -> robot
    command_status: str  # diagnostic_msgs/msg/DiagnosticStatus, one per command (the shield's decision)
    status: str  # diagnostic_msgs/msg/DiagnosticArray, once a second and on every policy event
    alive: str  # the bridge's liveliness token


def robot_keys(robot: str) -> RobotKeys:
    base = f"dexsafe/{check_robot_name(robot)}"
    return RobotKeys(
        policy=f"{base}/policy",
        policy_latest=f"{base}/policy/latest",
        joint_states=f"{base}/joint_states",
        object_pose=f"{base}/object_pose",
        target_pose=f"{base}/target_pose",
        command=f"{base}/command",
        command_status=f"{base}/command_status",
        status=f"{base}/status",
        alive=f"{base}/bridge/alive",
    )
