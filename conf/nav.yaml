# Navigation only (the original's `without_int`): no take/put actions, R_tot = 0.2 * R_nav.
defaults:
  - base
  - reward: nav
  - _self_
name: nav
env:
  interaction: false
