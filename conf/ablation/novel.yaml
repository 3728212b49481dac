# @package _global_
# Not the paper's: affordance channels only for what still pays (conf/interact_nav_novel.yaml).
env:
  affordance_novel: true
