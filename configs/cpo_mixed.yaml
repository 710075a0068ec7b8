# CPO for a limit that binds (issue 34), after cpo_binding: its infeasible-recovery step no longer descends the cost
# alone. It takes the most reward among the steps whose linearised cost falls by 0.8 times the pure cost step's, in
# a trust region of 0.0625 (so the fall it asks for, 0.8 x sqrt(0.0625 / 0.04), is cpo_binding's). At r = 0.03,
# cl = 0.05 on seeds 1 and 2, over iterations 30-39, its training success was 80-86 % where cpo_binding's was 49-52 %,
# with 1.1-5.0 fewer violations per episode; over 200 iterations it reached 90 % success at 35 and 53 (docs/learning.md,
# "A recovery that also learns").
extends: cpo_binding
name: cpo_mixed_r005
learner:
  algorithm: cpo
  recovery_kl_delta: 0.0625
  recovery_cost_fraction: 0.8
