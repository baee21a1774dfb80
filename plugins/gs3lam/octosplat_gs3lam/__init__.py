"""GS3LAM-style feature + decoder semantic backbone for OctoSplat."""
