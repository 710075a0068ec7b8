# TRPO on the penalised reward, with the QP shield.
extends: trpo_rp
name: trpo_rp_shield_r005
shield:
  enabled: true
