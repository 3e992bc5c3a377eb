"""Real flights: the daemon as users run it, against the fake autopilot, PX4 SIH or ArduCopter
SITL, judged from the autopilot's reported pose (``ofpilot sitl table``)."""
