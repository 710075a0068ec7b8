# A limit that binds (issue 34), CPO whose infeasible recovery also learns the task (`configs/cpo_mixed.yaml`):
# cpo_binding's trials but for the recovery, which takes the most reward among the steps whose linearised cost falls
# by 0.8 times the pure cost step's, within KL 0.0625. binding_cpo keeps cpo_binding's pure cost recovery as its
# ablation. The seed 1 and 2 trials at r = 0.03 began as 40-iteration probes with their configs exactly
# (docs/learning.md, "A recovery that also learns").
name: binding_mixed
description: CPO whose infeasible recovery also learns the task (0.8 of the pure cost step's fall, KL 0.0625), otherwise cpo_binding, at r = 0.03, cl = 0.05 and r = 0.05, cl = 0.02 (c = 0.01), 200 iterations, seeds 123, 1, 2
base: cpo_mixed
set:
  # Appendix B: 200 iterations of 200 episodes of 200 steps; t in [-0.1, 1.1]
  - iterations=200
  - rollout.episodes_per_iteration=200
  - env.horizon=200
  - constraint.t_min=-0.1
  - constraint.t_max=1.1
  - constraint.penalty=0.01
grid:
  - preset: [cpo_mixed]
  - [constraint.radius=0.03 learner.cost_limit=0.05, constraint.radius=0.05 learner.cost_limit=0.02]
seeds: [123, 1, 2]
eval_episodes: 500
