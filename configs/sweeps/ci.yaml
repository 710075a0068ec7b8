# Two tiny trials for CI and for checking an installation or a cluster: the `smoke` preset's scale (20-step
# episodes, 8 per iteration, 2 demonstrations), 3 iterations, checkpoints at 2 and 3, 8 evaluation episodes.
# `dexsafe sweep ci` takes well under a minute.
name: ci
description: CPO and TRPO at the smoke preset's scale, 3 iterations each
base: smoke
set:
  - iterations=3
  - checkpoint_every=2
  - demos.episodes=2
grid:
  - learner.algorithm: [cpo, trpo]
seeds: [123]
eval_episodes: 8
