"""The sgs backbone against the backbone conformance kit."""

from __future__ import annotations

from octosplat.splat.conformance import BackboneConformance


class TestSGSConformance(BackboneConformance):
    backbone_name = "sgs"
