# @package _global_
# conf/interact_nav.yaml in the cluttered world (conf/clutter/world.yaml).
defaults:
  - /interact_nav
  - world
  - _self_
name: clutter_interact_nav
