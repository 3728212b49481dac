# @package _global_
# Issue 23: the original's movement — snap to the reached 0.25 m cell after move_ahead
# (envs/thor.py l. 355-361; docs/env.md).
env:
  movement: grid
