# @package _global_
# conf/clutter/nav_world_frame.yaml with the mapper's instances from the segmentation network
# (imap/checkpoints/segmentation_unet.pt) instead of the simulator's masks (docs/mapping.md "Without
# ground-truth instances").
defaults:
  - /nav
  - world
  - _self_
name: clutter_nav_segmented
mapping:
  segmentation: learned
  mapper:
    frame: world
