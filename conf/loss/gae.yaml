# PPO with GAE; the ratio is over the policy that sampled (masked or not).
mask_correction: none
