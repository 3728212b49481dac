# @package _global_
# conf/clutter/nav.yaml with object submaps in the world frame: the simulator's masks mapped as the
# segmentation's are (conf/clutter/nav_segmented.yaml), the baseline of docs/mapping.md "Without
# ground-truth instances".
defaults:
  - /nav
  - world
  - _self_
name: clutter_nav_world_frame
mapping:
  mapper:
    frame: world
