name: seed=2
seed: 2
iterations: 200
checkpoint_every: 10
eval_episodes: 100
constraint:
  radius: 0.03
  t_min: -0.1
  t_max: 1.1
  penalty: 0.01
  axial: normalized
  far_end: initial_ball
  active: until_lift
  lift_height: 0.04
env:
  horizon: 200
  nonfinite_action: raise
  plant_scale: 0.0
  plant_delay: 0
  plant_seed: 0
learner:
  algorithm: trpo
  gamma: 0.995
  cost_gamma: 0.995
  gae_lambda: 0.97
  cost_gae_lambda: 0.97
  kl_delta: 0.01
  cg_iters: 10
  cg_damping: 0.0001
  line_search_steps: 15
  line_search_decay: 0.8
  line_search_cost_tol: 0.1
  cost_limit: 0.05
  cost_limit_margin: 0.0
  cost_limit_margin_sigmas: 0.0
  cost_gradient_folds: 0
  cost_gradient_min_scale: 0.01
  cost_prediction_window: 0
  cost_prediction_min_scale: 0.05
  recovery_kl_delta: null
  recovery_cost_fraction: 1.0
  line_search_max_ratio: 0.0
  cost_estimate: undiscounted
  cost_adv_whiten: false
  reward_penalty: 1.0
  lambda_init: 0.0
  lagrangian_lr: 10.0
  pid_kp: 10.0
  pid_ki: 1.0
  pid_kd: 10.0
  pid_smoothing: 0.9
  lambda_max: 100.0
  fvp_subsample: 0.2
  policy_hidden:
  - 32
  - 32
  value_hidden:
  - 128
  - 128
  init_log_std: -0.5
  obs_clip: 10.0
  value_lr: 0.001
  value_epochs: 2
  value_minibatch: 512
  num_threads: 1
bc:
  enabled: true
  epochs: 5
  batch_size: 32
  lr: 0.001
  std_source: residuals
  min_std: 0.02
  max_std: 1.0
demos:
  source: expert
  episodes: 200
  seed: 0
  action_noise: 0.0
shield:
  enabled: false
  learner_action: proposed
  learner_cost: violation
  sides: 16
  margin: 0.005
  solver: closed_form
  joints: chain
  predict: dynamics
  horizons:
  - 1
  - 2
  - 3
  - 6
  qpsolvers_solver: osqp
  weights:
  - 1.0
  - 1.0
  - 1.0
  hinge_weights:
  - 1.0
  - 1.0
  - 1.0
  wrist_weights:
  - 1.0
  - 1.0
  hard_horizons: 3
  soft_penalty: 30.0
  backend: compiled
  refresh_every: 10
  refresh_angle: null
  relinearize: 1
  relinearize_tol: 0.05
  relinearize_recovery: never
  lead_time: 0.0
  barrier_gamma: 0.4
  knows_delay: true
  osqp_eps: 1.0e-05
rollout:
  episodes_per_iteration: 200
  num_workers: 2
  envs_per_worker: 8
  worker_cpus: 1.0
  timeout_s: 1800.0
  start_timeout_s: 120.0
  task_timeout_s: 120.0
  max_worker_failures: 10
