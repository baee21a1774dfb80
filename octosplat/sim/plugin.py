"""Registers the sim components of the core distribution (none yet)."""
