"""Registers the robot components of the core distribution (none yet)."""
