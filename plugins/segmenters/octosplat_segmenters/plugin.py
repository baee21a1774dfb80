"""Entry point of the segmenters plugin: registers its components with OctoSplat."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_segmenters(register):
    from octosplat_segmenters.color import ColorSegmenter
    from octosplat_segmenters.oracle import NoisyOracleSegmenter, OracleSegmenter
    from octosplat_segmenters.pixel_classifier import PixelClassifierSegmenter

    register(OracleSegmenter)
    register(NoisyOracleSegmenter)
    register(ColorSegmenter)
    register(PixelClassifierSegmenter)


@hookimpl
def octosplat_register_commands(subparsers):
    from octosplat_segmenters.train import add_commands

    add_commands(subparsers)
