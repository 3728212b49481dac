# @package _global_
# Issue 23: the original's put receptacles — one per AI2-THOR receptacle, a counter run's tops one
# (envs/thor.py l. 136-143; docs/env.md).
env:
  put_receptacles: counter_run
