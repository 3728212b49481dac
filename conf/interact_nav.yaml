# The paper's interactive exploration policy: R_tot = 1.0 * R_int + 0.2 * R_nav.
defaults:
  - base
  - reward: interact_nav
  - _self_
name: interact_nav
