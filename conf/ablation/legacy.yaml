# @package _global_
# Issue 10: imap before 2026-12-15 — objects inside closed furniture (the scene's 0.25), affordance
# channels limited to reach, no put reward. Use: imap-train conf/interact_nav.yaml +ablation=legacy
env:
  enclosed_fraction: null
  affordance_in_reach: true
  reward_puts: false
