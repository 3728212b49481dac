# interact_nav with masked actions: the policy samples from MaskedCategorical over action_mask, so
# an infeasible take / put / move is never executed, and PPO trains that masked distribution
# (no off-policy correction). Compared with interact_nav and interact_nav_masked_vtrace by
# scripts/compare_masking.py (docs/masked_ppo.md). The same as `conf/interact_nav.yaml +model=masked
# +loss=gae` but for the name (`+`: interact_nav has no model or loss group in its defaults list).
defaults:
  - interact_nav
  - model: masked
  - loss: gae
  - _self_
name: interact_nav_masked
