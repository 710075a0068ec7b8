# A limit that binds (issue 34), CPO aiming 30 % below the limit (`configs/cpo_margin.yaml`): binding_mixed's trials
# but for the margin, 30 % instead of 20 %. Its three trials at r = 0.03 began as probes with their configs exactly
# (docs/learning.md, "cpo_mixed with a margin of 30 %"); which margin CPO runs with is chosen from them and
# binding_mixed's trials over all 200 iterations. Last in the queue, so that it delays nothing.
name: binding_margin
description: CPO aiming 30 % below the limit (cpo_mixed otherwise), at r = 0.03, cl = 0.05 and r = 0.05, cl = 0.02 (c = 0.01), 200 iterations, seeds 123, 1, 2
base: cpo_margin
set:
  # Appendix B: 200 iterations of 200 episodes of 200 steps; t in [-0.1, 1.1]
  - iterations=200
  - rollout.episodes_per_iteration=200
  - env.horizon=200
  - constraint.t_min=-0.1
  - constraint.t_max=1.1
  - constraint.penalty=0.01
grid:
  - preset: [cpo_margin]
  - [constraint.radius=0.03 learner.cost_limit=0.05, constraint.radius=0.05 learner.cost_limit=0.02]
seeds: [123, 1, 2]
eval_episodes: 500
