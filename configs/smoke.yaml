# yaml-language-server: $schema=../octosplat.schema.json
# The whole loop, tiny: one waypoint, a few viewpoints at 160x120. For smoke tests (< 1 min).
extends: sim.yaml

camera:
  width: 160
  height: 120

backbone:
  iterations: 15
  downscale: 1

mission:
  waypoints: [0]
  viewpoints_per_waypoint: 4

eval:
  novel_views: 2

output:
  dir: runs/smoke
