# interact_nav with masked actions: the policy samples from MaskedCategorical over action_mask, so
# an infeasible take / put / move is never executed, and PPO trains that masked distribution
# (no off-policy correction). Compared with interact_nav and interact_nav_masked_vtrace by
# scripts/compare_masking.py (docs/masked_ppo.md).
defaults:
  - interact_nav
  - _self_
name: interact_nav_masked
model:
  masked_actions: true
loss:
  mask_correction: none
