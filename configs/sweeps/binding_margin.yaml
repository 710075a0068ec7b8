# A limit that binds (issue 34), CPO aiming 30 % below the limit (`configs/cpo_margin.yaml`): binding_mixed's trials
# but for the margin, 30 % instead of 20 %. Its three trials at r = 0.03 began as probes with their configs exactly
# (docs/learning.md, "cpo_mixed with a margin of 30 %"). CPO's binding sweep since 2026-12-25 12:00 (the margin
# chosen from seeds 1 and 2 against binding_mixed's trials), run before the Lagrangian learners; binding_mixed is
# its ablation.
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
