"""dexsafe's process layer: the environment, rollout workers, the training driver, the CLI and streaming.

Importing `service` registers `dexsafe/ConstrainedRelocate-v0` with gymnasium.
"""

from service.env import ENV_ID, ConstrainedRelocateEnv, register

register()

__all__ = ["ENV_ID", "ConstrainedRelocateEnv", "register"]
