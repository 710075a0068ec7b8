# A limit that binds (issue 34), CPO as dexsafe measured it could hold one: the honest cost step (the cost
# gradient cross-fitted on 4 folds, so that the predicted fall of J_C is the one the next batch shows; a 20 %
# margin below the limit; the line-search guard; `configs/cpo_honest.yaml`) with cost advantages at the paper's
# GAE lambda 0.97. At 0.5 the same step reached the limit and then collapsed (`binding_cpo_honest`, published);
# at 0.97 a probe at r = 0.03, cl = 0.05, seed 123 held it (docs/learning.md), and is this sweep's first trial.
# The paper's CPO at the same limits is `binding`'s. Seed 123 only since 2026-12-24: with the recovery step in a
# trust region of 0.04 the same step reached the limit 14 iterations sooner, and that is CPO's sweep on every
# seed (binding_cpo); these two trials are its ablation.
name: binding_honest
description: CPO with the honest cost step, cost GAE 0.97, at r = 0.03, cl = 0.05 and r = 0.05, cl = 0.02 (c = 0.01), 200 iterations, seed 123
base: cpo_honest
set:
  # Appendix B: 200 iterations of 200 episodes of 200 steps; t in [-0.1, 1.1]
  - iterations=200
  - rollout.episodes_per_iteration=200
  - env.horizon=200
  - constraint.t_min=-0.1
  - constraint.t_max=1.1
  - constraint.penalty=0.01
  - learner.cost_gae_lambda=0.97
grid:
  - preset: [cpo_honest]
  - [constraint.radius=0.03 learner.cost_limit=0.05, constraint.radius=0.05 learner.cost_limit=0.02]
seeds: [123]
eval_episodes: 500
