"""Registers the splat components of the core distribution (none yet)."""
