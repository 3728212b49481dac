# Interaction + navigation with the direct mapping reward (newly observed object voxels), which the
# paper's ROS bridge made too slow to use: R_tot = 1.0 R_int + 0.2 R_nav + 0.001 R_voxel.
defaults:
  - base
  - reward: voxel
  - _self_
name: interact_nav_voxel
mapping:
  enabled: true
