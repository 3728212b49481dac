# @package _global_
# conf/interact.yaml in the cluttered world (conf/clutter/world.yaml).
defaults:
  - /interact
  - world
  - _self_
name: clutter_interact
