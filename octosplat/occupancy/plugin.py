"""Registers the occupancy components of the core distribution (none yet)."""
