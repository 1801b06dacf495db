"""Frames in and out: CAN log formats, the DBC codecs, and the bulk paths for both.

- :mod:`apest.io.frames`: :class:`~apest.io.frames.Frame` and the candump ``-l`` line;
- :mod:`apest.io.logformats`: every log format, read as frames or counted bad lines;
- :mod:`apest.io.codec`: DBC signals compiled into decoders and encoders;
- :mod:`apest.io.bulkcandump` and :mod:`apest.io.bulkdecode`: the same, as arrays,
  for the bulk replay (and the frame-to-message lookup ``apest inspect`` shares);
- :mod:`apest.io.atomic`: outputs checked before the work and written atomically.

Nothing here knows the estimator, the daemon or a replay.
"""
