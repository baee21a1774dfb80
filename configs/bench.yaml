# yaml-language-server: $schema=../octosplat.schema.json
# The bench's hybrid loop: the sim pipeline with a shorter mission per scene (two waypoints, one
# on each side of the row, eight viewpoints each) so the default bench fits a laptop in an hour.
# `octosplat bench --configs DIR` takes a folder with your own bench*.yaml for the full mission.
extends: sim.yaml

mission:
  waypoints: [1, 4]
  viewpoints_per_waypoint: 8

eval:
  novel_views: 6

output:
  dir: runs/bench/hybrid
  progress: false
