"""Starting points for new plugins: ``octosplat new-plugin backbone NAME`` writes a
pip-installable distribution from the templates in ``templates/`` (package data).

Nothing here imports torch: scaffolding only reads templates and the registry's names.
"""

from octosplat.scaffold.backbone_plugin import (
    BackbonePluginNames,
    backbone_plugin_names,
    new_backbone_plugin,
    render_backbone_plugin,
    validate_backbone_name,
)

__all__ = [
    "BackbonePluginNames",
    "backbone_plugin_names",
    "new_backbone_plugin",
    "render_backbone_plugin",
    "validate_backbone_name",
]
