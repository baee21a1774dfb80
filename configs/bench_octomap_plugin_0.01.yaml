# yaml-language-server: $schema=../octosplat.schema.json
# The bench's semantic-OctoMap baseline at 0.01 m on OctoMap itself (the paper's baseline; sensor
# model as baseline_octomap_plugin_0.01.yaml), same mission as bench.yaml.
extends: bench.yaml

occupancy:
  type: octomap
  resolution: 0.01
  prob_hit: 0.601485484881319
  prob_miss: 0.47502081252106
  clamp_min: 0.00029994001199760083
  clamp_max: 0.9999666644442963

backbone: null
