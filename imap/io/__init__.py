"""File formats for other tools (pure libraries: numpy, Pillow and the format's own package only).

* :mod:`imap.io.ros`: an episode as a ROS 1 bag, a ROS 2 bag and panoptic_mapping's flat dataset.
* :mod:`imap.io.rerun`: an episode's map as a Rerun recording (``.rrd``): the writer
  (:class:`~imap.io.rerun.RerunSink`, :class:`~imap.io.rerun.MapRecorder`) and the reader
  (:func:`~imap.io.rerun.summarize_rrd`, :func:`~imap.io.rerun.readable_prefix` for a cut file).
"""
