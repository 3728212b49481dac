# With model: masked, train the unmasked policy π from masked samples: V-trace targets and
# advantages, PPO ratio π_θ / π_old_mask (docs/masked_ppo.md).
mask_correction: vtrace
rho_bar: 1.0
c_bar: 1.0
