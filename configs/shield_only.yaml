# The shield alone: the behaviour-cloned policy, no RL updates, every action through the shield.
# `dexsafe train shield_only` then `dexsafe eval RUN_DIR` measures what the shield does by itself.
extends: cpo
name: shield_only_r005
iterations: 0
shield:
  enabled: true
