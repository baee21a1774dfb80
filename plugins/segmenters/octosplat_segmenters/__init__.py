"""Segmenters for OctoSplat: oracle, noisy oracle, colour thresholds and a learned pixel classifier."""
