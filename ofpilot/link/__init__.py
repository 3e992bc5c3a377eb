"""Autopilot link: PX4 (MAVSDK) and ArduPilot (pymavlink) behind one async interface."""
