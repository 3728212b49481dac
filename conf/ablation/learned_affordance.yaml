# @package _global_
# Issue 26: the take and put channels from the shipped U-Net instead of the simulator
# (docs/affordances.md).
env:
  affordance: learned
