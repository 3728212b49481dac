# The paper's interactive exploration policy: R_tot = 1.0 * R_int + 0.2 * R_nav.
defaults:
  - base
  - _self_
name: interact_nav
reward:
  alpha: 1.0
  beta: 0.2
