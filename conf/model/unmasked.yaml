# The paper's policy: sample from the full Categorical (an infeasible action is a wasted step).
masked_actions: false
