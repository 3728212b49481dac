# @package _global_
# The original's reach: AI2-THOR's visibilityDistance of 1.0 m (imap: 1.5 m).
env:
  reach: 1.0
