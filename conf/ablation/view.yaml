# @package _global_
# Issue 10: legacy, but affordance channels over the whole view.
env:
  enclosed_fraction: null
  affordance_in_reach: false
  reward_puts: false
