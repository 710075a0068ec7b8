# The README's main job: behaviour cloning on 200 scripted demonstrations, then 20 CPO iterations of 100
# episodes at r = 0.05. About three minutes on 2 cores the first time (the demonstrations are generated once,
# then cached); training success rises and violations per episode fall over the run (docs/learning.md).
# The paper's runs are the `cpo`, `trpo` and `trpo_rp` presets (200 iterations of 200 episodes).
extends: cpo
name: quickstart
iterations: 20
checkpoint_every: 5
eval_episodes: 50
rollout:
  episodes_per_iteration: 100
  num_workers: 2
  envs_per_worker: 10
