# yaml-language-server: $schema=../octosplat.schema.json
# A whole greenhouse in one mission: the simulated greenhouse's six crop rows side by side,
# row_spacing (2 m) apart, mapped row after row, six base waypoints per row from that row's prior.
# The occupancy map (0.05 m) is one for the whole greenhouse; each row's splats are a submap of
# their own, saved to rows/row_K/ (gaussians.ply, backbone.ckpt) and dropped from memory when the
# robot leaves the row. metrics.json has a section per row and the totals; fruits.csv the row.
extends: base.yaml

scene:
  type: greenhouse
  rows: [1, 2, 3, 4, 5, 6]   # rows 1-4 bell pepper, 5-6 tomato; the first on y = 0, the rest at +y
  replica: 1
  seed: 0

mission:
  rows: [1, 2, 3, 4, 5, 6]   # the rows to map, in this order

output:
  dir: runs/greenhouse_6rows
