# @package _global_
# The cluttered world (not the paper's; docs/env.md "The cluttered world"): objects packed into
# touching clusters against the back of a few counters and of every sink and high shelf (small objects
# behind large ones, small objects inside upright bowls, pots and pans), 70 % of those that can lie
# stably upside down or on their side, and a take that turns the object half round in the hand so
# that its hidden side faces the camera while carried and after the put. Every object stays takeable
# from some reachable pose (checked at every reset). Object submaps at 1 cm: at the paper's 2 cm an
# object (5-20 cm) is a few voxels across and completeness, which counts a surface sample within one
# voxel of an observed one, cannot tell its hidden sides from its seen ones (docs/results.md,
# "Visibility ceilings").
env:
  placement: clutter
  lying_fraction: 0.7
  put_yaw: turned
mapping:
  mapper:
    object_voxel_size: 0.01
