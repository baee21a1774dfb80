"""Pipeline configuration: layered YAML, validation against the installed plugins, JSON Schema."""

from octosplat.config.pipeline import build_pipeline_model, dump_config, load_config

__all__ = ["build_pipeline_model", "dump_config", "load_config"]
