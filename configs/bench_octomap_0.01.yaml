# yaml-language-server: $schema=../octosplat.schema.json
# The bench's semantic-occupancy baseline at 0.01 m on our semantic_voxels kernel, same mission as
# bench.yaml (bench_octomap_plugin_0.01.yaml: the same on OctoMap itself, the paper's baseline).
extends: bench.yaml

occupancy:
  resolution: 0.01

backbone: null
