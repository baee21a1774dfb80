"""Entry point of the segmenters plugin: registers its components with OctoSplat.

Components are registered by name and import path, so listing plugins and building the CLI
import neither the segmenters nor torch; each is imported when a config or run needs it.
"""

from octosplat import hookimpl


@hookimpl
def octosplat_register_segmenters(register):
    """Register the oracle, noisy-oracle, colour, pixel-classifier and ONNX-model segmenters."""
    register("octosplat_segmenters.oracle:OracleSegmenter", name="oracle")
    register("octosplat_segmenters.oracle:NoisyOracleSegmenter", name="noisy_oracle")
    register("octosplat_segmenters.color:ColorSegmenter", name="color")
    register("octosplat_segmenters.pixel_classifier:PixelClassifierSegmenter", name="pixel_classifier")
    register("octosplat_segmenters.onnx_model:OnnxSegmenter", name="onnx")


@hookimpl
def octosplat_register_commands(subparsers):
    """Add ``octosplat segmenter train``."""
    from octosplat_segmenters.commands import add_commands

    add_commands(subparsers)
