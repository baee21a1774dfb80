"""Registers the gains components of the core distribution (none yet)."""
