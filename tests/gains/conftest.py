"""Gain tests reuse the occupancy tests' simulated scans (tests/occupancy/occupancy_scenes.py)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "occupancy"))
