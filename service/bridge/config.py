"""Typed settings of the policy stream, the robot bridge and the simulated robot (frozen, validated).

The bridge's constraint and shield are its own (`BridgeConfig.constraint`, `.shield`), not the policy's: the
robot side decides how safe it is, and a message from the network can never loosen the shield. The settings a
policy was trained with travel in its message and are reported when they differ.

The simulated robot can be a hand that differs from the model the bridge predicts with (issue 35, item 1):
`RobotSimConfig.plant_*` are `EnvConfig.plant_*` (service/task/plant.py), drawn per episode as in training and
`dexsafe eval`. The bridge's shield can be told the robot's latency (`BridgeConfig.control_delay` with
`shield.knows_delay`), as training's is told `env.plant_delay`.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

from pydantic import AfterValidator, Field, field_validator

from shield.config import ConstraintConfig, Frozen, ShieldConfig

if TYPE_CHECKING:
    from service.task.plant import PlantSpec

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
    control_delay: int = Field(
        0,
        ge=0,
        description="k: the robot applies each command k control steps after the state it answers (a known "
        "latency, a model input); with shield.knows_delay the shield decides for the state its command will act "
        "on (the model stepped through the k commands sent before it, as training's with env.plant_delay), "
        "else (and at 0) the shield is today's. `bridge --sim --plant-delay K` sets it to K",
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
    plant_scale: float = Field(
        0.0,
        description="p: the simulated hand differs from the model the bridge predicts with: every body's mass and "
        "inertia, every dof's damping and armature, every servo's kp each scaled by its own factor in "
        "[1 - p, 1 + p], drawn per episode as env.plant_scale's (service/task/plant.py); 0: the model (default)",
    )
    plant_delay: int = Field(
        0, description="k: each command received is applied k control steps late (0: at the next step, as before)"
    )
    plant_seed: int = Field(
        0, ge=0, description="seed of the plants: episode k's is drawn from (plant_seed, its reset seed), as env's"
    )

    @field_validator("plant_scale")
    @classmethod
    def _scale(cls, value: float) -> float:
        if not 0 <= value < 1:
            raise ValueError(
                f"p must be in [0, 1) (each parameter is scaled by a factor in [1 - p, 1 + p]), got {value}"
            )
        return value

    @field_validator("plant_delay")
    @classmethod
    def _delay(cls, value: int) -> int:
        if value < 0:
            raise ValueError(f"k must be an integer >= 0 (control steps between a command and its use), got {value}")
        return value

    @property
    def plant(self) -> PlantSpec:
        """The simulated plant's `service.task.plant.PlantSpec` (inactive when p = 0 and k = 0)."""
        from service.task.plant import PlantSpec

        return PlantSpec(self.plant_scale, self.plant_delay, self.plant_seed)
