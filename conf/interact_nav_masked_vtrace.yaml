# interact_nav with masked actions and the V-trace correction: actions are still sampled from the
# masked policy π_mask, but the loss trains the unmasked policy π with V-trace targets and
# advantages (ρ = min(ρ̄, π/π_mask), c = min(c̄, π/π_mask)) and the PPO ratio π_θ / π_old_mask.
# See docs/masked_ppo.md.
defaults:
  - interact_nav
  - model: masked
  - loss: vtrace
  - _self_
name: interact_nav_masked_vtrace
