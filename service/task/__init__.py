"""The relocate task with the paper's cylinder constraint, and what acts in it.

- `batch`: the task's per-step math for K environments at once (observation, reward, success, the Eq. 1
  cost), and its sizes `OBS_DIM`, `ACT_DIM`, `NQ`: the one definition the project uses;
- `env`: `ConstrainedRelocateEnv`, the Gymnasium face (K = 1), registered as `dexsafe/ConstrainedRelocate-v0`;
- `batched_env`: `BatchedRelocateEnv`, K environments stepped as one, what a rollout worker steps;
- `kernels`: the batched step's per-step work compiled (numba), bit for bit `batch`'s numpy path;
- `plant`: the perturbed plant (masses, damping, servo gains, a command delay) for robustness studies;
- `shielded`: `ShieldedEnv`, the Gymnasium wrapper that puts the QP shield on the arm's actions;
- `expert`: the scripted expert that demonstrates the task.
"""

from service.task.batch import ACT_DIM, NQ, OBS_DIM

__all__ = ["ACT_DIM", "NQ", "OBS_DIM"]
