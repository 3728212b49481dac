# interact_nav (the paper's setting) with affordance channels that mark only what still earns
# interaction reward in the episode: objects not yet taken, receptacle surfaces not yet put onto.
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
