# yaml-language-server: $schema=../octosplat.schema.json
# The real-greenhouse setup: eight potted bell-pepper plants in two rows of four (green, red and
# yellow fruit), with wind-induced sway and camera pose error. Runs embedded on the simulated
# pots; for the robot, point `transport` at the Zenoh bridge and use the `transport` executor.
extends: base.yaml

scene:
  type: greenhouse_pots
  replica: 1

segmenter:
  type: color

output:
  dir: runs/greenhouse
