# A limit that binds (issue 34): the PID Lagrangian of Stooke, Achiam and Abbeel (2020), `configs/trpo_pid.yaml`
# (cost advantages at GAE lambda 0.97), at binding's two limits on three seeds. These six trials were binding's
# until 2026-12-24 (ids and configs unchanged); split off so that the queue runs them before the paper's CPO's
# other seeds (deploy/reproduce.sh).
name: binding_pid
description: TRPO-PID at r = 0.03, cl = 0.05 and r = 0.05, cl = 0.02 (c = 0.01), 200 iterations, seeds 123, 1, 2
base: trpo_pid
set:
  # Appendix B: 200 iterations of 200 episodes of 200 steps; t in [-0.1, 1.1]
  - iterations=200
  - rollout.episodes_per_iteration=200
  - env.horizon=200
  - constraint.t_min=-0.1
  - constraint.t_max=1.1
  - constraint.penalty=0.01
grid:
  - preset: [trpo_pid]
  - [constraint.radius=0.03 learner.cost_limit=0.05, constraint.radius=0.05 learner.cost_limit=0.02]
seeds: [123, 1, 2]
eval_episodes: 500
