# CPO with the QP shield: the shield keeps executed actions inside the cylinder while CPO learns to need it less.
extends: cpo
name: cpo_shield_r005
shield:
  enabled: true
