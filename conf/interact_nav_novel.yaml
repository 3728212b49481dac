# interact_nav (the paper's setting) with a take affordance channel that marks only the objects not
# yet taken in the episode (the put channel is unchanged).
# The policy has no memory and the paper's channels look the same before and after a take, so the
# paper-setting agent takes a put object again at once (~3 takes per distinct object measured on the
# coverage protocol). Not the paper's setting: reported beside conf/interact_nav.yaml in
# docs/results.md.
defaults:
  - interact_nav
  - _self_
name: interact_nav_novel
env:
  affordance_novel: true
