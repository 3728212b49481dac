# Interaction only: R_tot = 1.0 * R_int.
alpha: 1.0
beta: 0.0
voxel_gain: 0.0
