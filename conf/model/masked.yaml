# Sample from MaskedCategorical over action_mask: an infeasible take / put / move is never executed.
masked_actions: true
