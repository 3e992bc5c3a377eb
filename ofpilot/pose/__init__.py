"""External pose in: motion capture (the ``motioncapture`` library) or a UDP JSON stream,
relayed to the autopilot's estimator as ODOMETRY / VISION_POSITION_ESTIMATE
(README "Motion-capture pose").

``ofpilot.pose.config`` is a leaf (loaded with every configuration); the relay and the
sources are imported where they are used.
"""
