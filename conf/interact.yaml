# Interaction only: R_tot = 1.0 * R_int.
defaults:
  - base
  - _self_
name: interact
reward:
  alpha: 1.0
  beta: 0.0
