# Interaction + navigation with open / close actions (beyond the paper): the agent can open cabinet
# doors, drawers, the oven and the fridge, so objects stored inside become reachable.
defaults:
  - base
  - _self_
name: interact_nav_openclose
env:
  open_close: true
reward:
  alpha: 1.0
  beta: 0.2
