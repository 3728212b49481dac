# Interaction + navigation + the direct mapping reward (newly observed object voxels; runs the
# per-object mapping in every env): R_tot = 1.0 R_int + 0.2 R_nav + 0.001 R_voxel.
alpha: 1.0
beta: 0.2
voxel_gain: 0.001
