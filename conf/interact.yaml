# Interaction only: R_tot = 1.0 * R_int.
defaults:
  - base
  - reward: interact
  - _self_
name: interact
