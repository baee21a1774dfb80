# yaml-language-server: $schema=../octosplat.schema.json
# The embedded simulated greenhouse: one crop row (4-5 plants), six base waypoints, depth and
# segmentation noise together (the paper's hardest condition). The README's main job.
extends: base.yaml

scene:
  type: greenhouse
  row: 1                     # rows 1-4 bell pepper, 5-6 tomato
  replica: 1                 # 1-5: randomised plant orientations
  seed: 0

output:
  dir: runs/sim
