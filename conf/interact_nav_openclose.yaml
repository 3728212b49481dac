# Interaction + navigation with open / close actions (beyond the paper): the agent can open cabinet
# doors, drawers, the oven and the fridge, so objects stored inside become reachable.
defaults:
  - base
  - reward: interact_nav
  - _self_
name: interact_nav_openclose
env:
  open_close: true
  enclosed_fraction: 0.25  # a quarter of the objects start inside closed cabinets, drawers, the fridge
