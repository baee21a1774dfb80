# yaml-language-server: $schema=../octosplat.schema.json
# The bench's semantic-occupancy baseline at 0.015 m, same mission as bench.yaml.
extends: bench.yaml

occupancy:
  resolution: 0.015

backbone: null
