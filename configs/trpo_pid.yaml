# TRPO with the PID Lagrangian of Stooke, Achiam and Abbeel (2020): lambda = K_P e + K_I sum(e) + K_D rise, from
# e = J_C - cl; the gains are learner.pid_kp, pid_ki, pid_kd (per cost unit: docs/learning.md).
extends: cpo
name: trpo_pid_r005
learner:
  algorithm: trpo_pid
