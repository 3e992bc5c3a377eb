#!/usr/bin/env bash
# Start ArduCopter SITL on TCP 5760 without MAVProxy. ARDUPILOT_DIR points at an ardupilot
# checkout. ofpilot connects with url = "tcp://127.0.0.1:5760", autopilot = "ardupilot".
set -euo pipefail
ARDUPILOT_DIR=${ARDUPILOT_DIR:-$HOME/ardupilot}
cd "$ARDUPILOT_DIR"
exec Tools/autotest/sim_vehicle.py -v ArduCopter --no-mavproxy -w
