# @package _global_
# Issue 10: legacy, but no objects inside closed furniture.
env:
  enclosed_fraction: 0.0
  affordance_in_reach: true
  reward_puts: false
