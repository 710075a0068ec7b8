"""dexsafe's task and shield for RLlib users (`pip install 'dexsafe[rllib]'`; docs/rllib.md).

- `env`: the constrained task registered for RLlib (`register`, `make_env`), its `env_config` dexsafe's
  constraint, shield and horizon, the shield as the Gymnasium wrapper it is;
- `callbacks`: `DexsafeMetrics`, the task's cost, violations and the shield's intervention rate in RLlib's results;
- `module`: dexsafe's policy (the behaviour-cloned start) as the initial weights of RLlib's default PPO module;
- `bc`: that behaviour-cloned start, made as a dexsafe run makes it.

Only `env` imports without Ray's RLlib extra; the rest needs `ray[rllib]`.
"""

from service.rllib.env import ENV_NAME, TaskConfig, make_env, register

__all__ = ["ENV_NAME", "TaskConfig", "make_env", "register"]
