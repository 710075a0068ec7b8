# Seconds, not minutes: for CI and for checking an installation. Short episodes, few of them.
extends: cpo
name: smoke
iterations: 2
checkpoint_every: 1
eval_episodes: 4
env:
  horizon: 20
rollout:
  episodes_per_iteration: 8
  num_workers: 2
  envs_per_worker: 2
  timeout_s: 120
demos:
  episodes: 3
