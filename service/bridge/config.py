"""Typed settings of the policy stream, the robot bridge and the simulated robot (frozen, validated).

The bridge's constraint and shield are its own (`BridgeConfig.constraint`, `.shield`), not the policy's: the
robot side decides how safe it is, and a message from the network can never loosen the shield. The settings a
policy was trained with travel in its message and are reported when they differ.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

from pydantic import AfterValidator, Field, field_validator

from shield.config import ConstraintConfig, Frozen, ShieldConfig

ZENOH_DIR = Path(__file__).resolve().parent.parent.parent / "deploy" / "zenoh"
#: Peer mode on loopback, multicast scouting off: the default of every command here.
PEER_CONFIG = ZENOH_DIR / "peer.json5"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
KEY_ENV = "DEXSAFE_BRIDGE_KEY"
_ROBOT_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_robot_name(name: str) -> str:
    """A robot name is one key-expression chunk (and one ROS 2 namespace): letters, digits, '_' and '-'."""
    if not _ROBOT_NAME.match(name):
        raise ValueError(f"robot name {name!r}: use letters, digits, '_' and '-' only (it becomes a key chunk)")
    return name


#: A robot name, checked by `check_robot_name`.
RobotName = Annotated[str, AfterValidator(check_robot_name)]


class ZenohSettings(Frozen):
    """How a process joins the Zenoh network (the file holds everything but the endpoints)."""

    config_file: Path = Field(
        PEER_CONFIG,
        strict=False,
        description="Zenoh JSON5 config: deploy/zenoh/peer.json5 (peer, loopback, no multicast) or client-tls.json5",
    )
    listen: tuple[str, ...] = Field((), strict=False, description="endpoints to listen on, e.g. tcp/127.0.0.1:7447")
    connect: tuple[str, ...] = Field(
        (), strict=False, description="endpoints to connect to (retried until they answer)"
    )

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for e in value:
            if "/" not in e:
                raise ValueError(f"endpoint {e!r} must look like tcp/127.0.0.1:7447")
        return value


class StreamConfig(Frozen):
    """`dexsafe stream`: the publisher of one robot's policies."""

    robot: RobotName = Field(description="robot name: policies go to dexsafe/ROBOT/policy")
    zenoh: ZenohSettings = Field(
        default_factory=lambda: ZenohSettings(connect=(DEFAULT_ENDPOINT,)),
        description="the publisher connects to the bridge by default",
    )
    state_file: Path | None = Field(
        None,
        strict=False,
        description="where the last version published to this robot is kept (default: cache dir/stream/ROBOT.json)",
    )
    poll_s: float = Field(0.5, gt=0, description="with --follow: how often the run directory is checked, seconds")
    match_timeout_s: float = Field(
        3.0, ge=0, description="before the first put, wait this long for the bridge's subscription, seconds"
    )


class BridgeConfig(Frozen):
    """`dexsafe bridge`: the robot-side process that runs the policy and the shield at the control rate."""

    robot: RobotName = Field(description="robot name: the bridge's keys are dexsafe/ROBOT/...")
    zenoh: ZenohSettings = Field(
        default_factory=lambda: ZenohSettings(listen=(DEFAULT_ENDPOINT,)),
        description="the bridge listens by default; publisher and robot connect to it",
    )
    constraint: ConstraintConfig = Field(
        default_factory=ConstraintConfig,
        description="the cylinder the shield keeps the palm in (the robot's, not the policy's)",
    )
    shield: ShieldConfig = Field(
        default_factory=lambda: ShieldConfig(enabled=True),
        description="the shield's settings; on by default: it is the last line of defence",
    )
    watchdog_s: float = Field(0.1, gt=0, description="no joint state for this long: command hold, seconds")
    max_state_age_s: float = Field(
        0.05, gt=0, description="a joint state stamped longer ago than this (or as far ahead) is stale, seconds"
    )
    max_pose_skew_s: float = Field(
        0.05, gt=0, description="ball/target poses stamped further than this from the joint state are stale, seconds"
    )
    pose_wait_s: float = Field(
        0.01,
        ge=0,
        le=5.0,
        description="a joint state waits this long for the ball pose of its own stamp (then takes the nearest "
        "within max_pose_skew_s), seconds; 0 for a robot whose pose stamps never equal its joint states'",
    )
    status_period_s: float = Field(1.0, gt=0, description="how often the bridge's status is published, seconds")
    query_period_s: float = Field(
        0.5, gt=0, description="until a policy arrives, ask dexsafe/ROBOT/policy/latest this often, seconds"
    )


class RobotSimConfig(Frozen):
    """`dexsafe robot-sim`: the MuJoCo relocate hand standing in for the robot."""

    robot: RobotName = Field(description="robot name: joint states go to dexsafe/ROBOT/joint_states")
    zenoh: ZenohSettings = Field(
        default_factory=lambda: ZenohSettings(connect=(DEFAULT_ENDPOINT,)),
        description="the robot connects to the bridge by default",
    )
    constraint: ConstraintConfig = Field(
        default_factory=ConstraintConfig,
        description="the constraint whose violations the robot counts per episode (as `dexsafe eval`)",
    )
    rate_hz: float = Field(100.0, gt=0, le=10_000, description="control rate: joint states published per second")
    horizon: int = Field(200, ge=1, description="steps per episode")
    episodes: int = Field(0, ge=0, description="episodes to run, then exit (0: until stopped)")
    seed: int = Field(123, ge=0, description="episode k resets with `dexsafe eval`'s seed k of this run seed")
    lockstep: bool = Field(
        False,
        description="wait (up to command_timeout_s) for the command answering each state before stepping, "
        "instead of stepping on the clock",
    )
    command_timeout_s: float = Field(1.0, gt=0, description="lockstep: longest wait for a command, seconds")
    wait_for_policy: bool = Field(
        True, description="start the first episode only once the bridge reports a running policy"
    )
    start_timeout_s: float = Field(120.0, gt=0, description="longest wait for the bridge's first policy, seconds")
