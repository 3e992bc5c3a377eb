"""The daemon: camera -> flow worker -> guidance -> setpoint streamer -> autopilot."""
