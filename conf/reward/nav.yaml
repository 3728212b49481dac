# Navigation only (the original's `without_int`): R_tot = 0.2 * R_nav.
alpha: 0.0
beta: 0.2
voxel_gain: 0.0
