# The README's main job: behaviour cloning on scripted demonstrations, then a few CPO iterations.
# Finishes in a few minutes on 2 cores; the paper's runs are `cpo` (300+ iterations of 200 episodes).
extends: cpo
name: quickstart
iterations: 10
checkpoint_every: 5
eval_episodes: 50
rollout:
  episodes_per_iteration: 40
  num_workers: 2
  envs_per_worker: 5
