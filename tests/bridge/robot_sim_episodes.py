"""Seeded `dexsafe robot-sim` episodes in process, answered by a scripted stand-in for the bridge (no Zenoh, no
policy, no shield: only MuJoCo's arithmetic and the robot's own code). `fixtures/robot_sim_episodes.json` holds
what robot-sim gave before the plant option (robot_sim.py of 67d3ea9, run at 028d682), and
`test_robot_sim_plant.py` checks that it still gives exactly that with the option off.

    python tests/bridge/robot_sim_episodes.py > tests/bridge/fixtures/robot_sim_episodes.json
"""

from __future__ import annotations

import hashlib
import json
import threading
from typing import Any

import numpy as np

from service.bridge import ros
from service.bridge.config import RobotSimConfig
from service.bridge.robot_sim import RobotSim

EPISODES = 2
HORIZON = 30
HOLD_STEPS = (7,)  # the scripted bridge answers these steps of an episode with the hold command
MISSED_STEPS = (12, 13)  # and these not at all (robot-sim keeps the previous setpoint)


class ScriptedBridge:
    """Answers each joint state at once (from inside the robot's put): the normalised action
    clip(u_i + 0.05 · qvel, -1, 1), u_i uniform in [-0.6, 0.6] from numpy seed (episode, step) and qvel the state's
    joint velocities (so the actions follow the states), as servo targets; the hold or no answer on the scripted
    steps. Keeps the SHA-256 of every joint state's positions and velocities and every ball pose's position."""

    def __init__(self, sim: RobotSim) -> None:
        self.sim = sim
        self.states = hashlib.sha256()
        self.episode, self.step = 0, 0
        self.sent: list[np.ndarray | None] = []  # the normalised action of each answer (None: hold or none)
        self.joint_states = self._publisher(self._on_state)
        self.object_pose = self._publisher(self._on_ball)
        self.target_pose = self._publisher(lambda payload: None)

    @staticmethod
    def _publisher(callback: Any) -> Any:
        class Pub:
            put = staticmethod(callback)

        return Pub()

    def start_episode(self, episode: int) -> None:
        self.episode, self.step = episode, 0

    def _on_ball(self, payload: bytes) -> None:
        self.states.update(np.asarray(ros.read_pose(payload).position, dtype=np.float64).tobytes())

    def _on_state(self, payload: bytes) -> None:
        msg = ros.deserialize(payload, ros.JOINT_STATE)
        qpos, qvel = (np.asarray(v, dtype=np.float64) for v in (msg.position, msg.velocity))
        self.states.update(qpos.tobytes() + qvel.tobytes())
        i = self.step
        self.step += 1
        if i in MISSED_STEPS:
            self.sent.append(None)
            return
        env = self.sim.env
        if i in HOLD_STEPS:
            action, targets = None, None
        else:
            u = np.random.default_rng((self.episode, i)).uniform(-0.6, 0.6, 30)
            action = np.clip(u + 0.05 * qvel, -1.0, 1.0)
            targets = self.sim.hand.servo.targets(env.act_mean + action * env.act_rng)
        self.sent.append(action)
        self.sim.on_command(ros.command(msg.header.stamp, self.sim.command_joints, targets, 0.01))


def run(**settings: Any) -> tuple[RobotSim, ScriptedBridge, list[dict[str, Any]]]:
    """`EPISODES` episodes of robot-sim (run seed 123, `HORIZON` steps, on the clock at 10 kHz: every answer is in
    before the robot waits for it) with `settings` added to its config."""
    config = RobotSimConfig(robot="t", horizon=HORIZON, seed=123, rate_hz=10_000, lockstep=False, **settings)
    sim = RobotSim(config)
    bridge = ScriptedBridge(sim)
    results = []
    for k in range(EPISODES):
        bridge.start_episode(k)
        result = sim.run_episode(k, bridge, threading.Event())
        assert result is not None
        results.append(result._asdict())
    return sim, bridge, results


def record(results: list[dict[str, Any]], bridge: ScriptedBridge) -> dict[str, Any]:
    """What the fixture keeps: each episode's result (the fields robot-sim had before the plant option) and the
    digest of every state the robot published."""
    fields = ("index", "seed", "success", "violations", "violating_steps", "constrained_steps", "cost", "holds",
              "missed", "actions_sha256")  # fmt: skip
    return {"episodes": [{f: r[f] for f in fields} for r in results], "states_sha256": bridge.states.hexdigest()}


if __name__ == "__main__":
    sim, bridge, results = run()
    print(json.dumps(record(results, bridge), indent=2))
