# CPO with the QP shield: the shield keeps executed actions inside the cylinder while CPO learns to need it less.
extends: cpo
name: cpo_shield_r005
shield:
  enabled: true
  # The shield the reproduction's trials ran (the default until 2026-12-24), kept here so that its sweeps
  # (repro_shield, shield_learner_action, shield_near, shield) mean the same trials; the braking shield, the
  # default since (docs/shield.md, "A shield that brakes"), is configs/sweeps/shield_brake.yaml's.
  horizons: [1, 2, 3, 6, 9]
  barrier_gamma: null
  knows_delay: false
  relinearize_recovery: always
