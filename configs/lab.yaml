# yaml-language-server: $schema=../octosplat.schema.json
# The laboratory setup: four synthetic plants 0.5 m apart bearing bell peppers and limes.
# Runs embedded on the simulated lab; for the real lab set `scene` and `transport` to the live
# robot and `segmenter` to your model.
extends: base.yaml

scene:
  type: lab
  replica: 1

segmenter:
  type: color                # colour-threshold segmentation of the RGB image

output:
  dir: runs/lab
