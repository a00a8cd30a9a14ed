"""`refrec live`: the replay pipeline (RefRec+ VLP + the fused filter) on network streams.

- ``imu_stream``: UDP / WebSocket (RFC 6455, standard library) JSON-lines IMU receivers; the
  message format; rejection of malformed and oversized packets, counted by reason.
  ``sensor_logger_push``: a phone's IMU by Sensor Logger's HTTP Push (``--imu http://...``).
- ``camera_stream``: ``cv2.VideoCapture`` sources (device, MJPEG-over-HTTP / RTSP URL, video
  file at its pace), frame timestamps (in-band strip, source clock, arrival), ``MjpegServer``.
- ``tracker``: ``LiveTracker`` protocol and ``PipelineTracker`` (VlpEstimator + Eskf, the
  rules of ``fusion.run.run_fused``; IMU and frame holes; ``--motion handheld-imu|cart``).
  ``pdr_tracker``: ``PdrLiveTracker``, the PDR-propagated filter of the offline handheld replay
  on streams (``--motion handheld``, the default; steps from ``pdr.online``).
  ``vlp_stage``: where VLP solves run (the offline windows, hop phase and warm start kept).
  ``gravity``: the AHRS's up vector and window turn for the joint VLP, as the replay feeds them.
- ``runner``: bounded drop-oldest queues, the tracking loop, accounting (drops, late samples,
  per-stage latency), the status line, observers on their own thread.
- ``outputs``: MCAP (``tools.logs.McapRunWriter``) and the live rerun stream.
- ``sim_source``: ``--sim`` / ``--recording`` played in real time (or ``--speed`` times it)
  through 127.0.0.1, with IMU / camera stream-cut drills (``--imu-cut``, ``--camera-cut``).
- ``session``: the library entry points; ``soak``: the two-minute benchmark of the issue.

Nothing is imported at package import (``refrec --help`` stays instant).
"""
