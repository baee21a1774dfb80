# yaml-language-server: $schema=../octosplat.schema.json
# The bench's hybrid loop: the sim pipeline with a shorter mission per scene (all six waypoints,
# both sides of the row, four viewpoints each) so the default bench fits a laptop in an hour.
# `octosplat bench --configs DIR` takes a folder with your own bench*.yaml for the full mission.
extends: sim.yaml

mission:
  viewpoints_per_waypoint: 4

eval:
  novel_views: 6

output:
  dir: runs/bench/hybrid
  progress: false
