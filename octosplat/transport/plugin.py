"""Registers the transport components of the core distribution (none yet)."""
