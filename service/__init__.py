"""dexsafe's process layer: the task, demonstrations, distributed rollouts, the training driver, the CLI and the
robot bridge; each a sub-package (`task`, `demos`, `rollout`, `training`, `cli`, `bridge`, `sweep`).

Importing `service` registers `dexsafe/ConstrainedRelocate-v0` with gymnasium.
"""

from service.task.env import ENV_ID, ConstrainedRelocateEnv, register

register()

__all__ = ["ENV_ID", "ConstrainedRelocateEnv", "register"]
