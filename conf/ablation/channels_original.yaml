# @package _global_
# Issue 23: the original's affordance channels — take includes the held object, put marks whole
# receptacles that are not pickupable (envs/thor.py l. 231-236; docs/env.md).
env:
  affordance_channels: original
