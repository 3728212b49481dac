# @package _global_
# Issue 10: legacy, but the first put onto each receptacle pays R_int.
env:
  enclosed_fraction: null
  affordance_in_reach: true
  reward_puts: true
