# @package _global_
# conf/nav.yaml in the cluttered world (conf/clutter/world.yaml).
defaults:
  - /nav
  - world
  - _self_
name: clutter_nav
