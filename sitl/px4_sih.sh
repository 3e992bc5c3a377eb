#!/usr/bin/env bash
# Start PX4 SITL with the SIH quadrotor (no Gazebo). Run from anywhere; PX4_DIR points at a
# PX4-Autopilot checkout (v1.16). ofpilot connects with url = "udp://:14540".
set -euo pipefail
PX4_DIR=${PX4_DIR:-$HOME/PX4-Autopilot}
cd "$PX4_DIR"
exec make px4_sitl sihsim_quadx
