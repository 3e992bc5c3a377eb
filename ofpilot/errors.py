"""Exceptions that cross module boundaries."""

from __future__ import annotations


class OfpilotError(Exception):
    """Base of every error ofpilot raises on purpose."""


class ConfigError(OfpilotError, ValueError):
    """The configuration is invalid; the message names every offending field."""
