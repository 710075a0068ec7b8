# TRPO (cost ignored by the learner) with the QP shield: safety from the shield alone during training.
extends: trpo
name: trpo_shield_r005
shield:
  enabled: true
