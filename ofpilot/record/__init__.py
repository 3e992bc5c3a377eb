"""Recorder: everything to MCAP; log review tools."""
