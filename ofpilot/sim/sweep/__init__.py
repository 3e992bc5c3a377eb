"""``ofpilot sim sweep``: a grid or sampled search over settings, each point flown on a
protocol of worlds x seeds x conditions and scored as ``ofpilot sim table`` scores a flight."""

from ofpilot.sim.sweep.runner import SweepRun, run_sweep
from ofpilot.sim.sweep.spec import Flight, Point, Sweep, config_digest, expand_points, load_sweep

__all__ = [
    "Flight",
    "Point",
    "Sweep",
    "SweepRun",
    "config_digest",
    "expand_points",
    "load_sweep",
    "run_sweep",
]
