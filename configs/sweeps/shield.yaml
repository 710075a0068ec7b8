# The QP shield with TRPO, with CPO and alone (the behaviour-cloned policy, no RL) at Experiment 1's radii.
# Each shielded policy is evaluated with the shield on and off, on the same episodes' seeds.
name: shield
description: TRPO and CPO with the shield, and the shield alone on the BC policy, at r = 0.10, 0.05, 0.03
base: cpo
set:
  # Appendix B: 200 episodes of 200 steps per iteration (200 iterations: the grid); t in [-0.1, 1.1]
  - rollout.episodes_per_iteration=200
  - env.horizon=200
  - constraint.t_min=-0.1
  - constraint.t_max=1.1
  - constraint.penalty=0.01
  - learner.cost_limit=0.25
grid:
  # shield_only trains no iteration: its policy is behaviour cloning's
  - preset: [trpo_shield, cpo_shield, shield_only]
    iterations: [200, 200, 0]
  - constraint.radius: [0.10, 0.05, 0.03]
seeds: [123, 1, 2]
eval_episodes: 500
