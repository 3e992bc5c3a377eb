"""Subcommands of the ``ofpilot`` CLI; each module exposes ``register(subparsers)``."""
