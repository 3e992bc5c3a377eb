"""ofpilot: optical-flow obstacle avoidance for small multirotors."""

__version__ = "0.1.0"
