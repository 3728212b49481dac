# The paper's reward: R_tot = 1.0 * R_int + 0.2 * R_nav.
alpha: 1.0
beta: 0.2
voxel_gain: 0.0
