"""Registers the planning components of the core distribution (none yet)."""
