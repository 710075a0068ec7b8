# Experiment 1 of the paper, CPO at the medium radius (Appendix B): r = 0.05, c = 0.01, cl = 0.25.
name: cpo_r005
learner:
  algorithm: cpo
  cost_limit: 0.25
constraint:
  radius: 0.05
  penalty: 0.01
