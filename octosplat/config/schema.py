"""JSON Schema of the pipeline config, for editors (YAML language server modeline) and CI."""

from __future__ import annotations

from typing import Any

from octosplat.config.pipeline import build_pipeline_model
from octosplat.plugins import Registry


def pipeline_schema(registry: Registry | None = None) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of pipeline configs for the installed plugins.

    Put ``# yaml-language-server: $schema=octosplat.schema.json`` at the top of a pipeline YAML
    after ``octosplat config schema --out octosplat.schema.json`` to get completion and checks.
    """
    schema = build_pipeline_model(registry).model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema.setdefault("title", "OctoSplat pipeline")
    return schema
