"""File formats for other tools (pure libraries: numpy, Pillow and the format's own package only).

* :mod:`imap.io.ros`: an episode as a ROS 1 bag, a ROS 2 bag and panoptic_mapping's flat dataset.
"""
