# The README's main job, `dexsafe train` with no preset: a short CPO run from behaviour cloning at r = 0.05.
# Behaviour cloning on 200 scripted demonstrations (generated once, then cached), then 20 CPO iterations of
# 100 episodes; training success rises and violations per episode fall over the run (docs/learning.md). How
# long it takes, measured: the README's quick start.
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
