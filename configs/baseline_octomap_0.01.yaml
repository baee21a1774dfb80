# yaml-language-server: $schema=../octosplat.schema.json
# The paper's baseline: semantic occupancy alone at 0.01 m (no Gaussian Splatting); fruit
# targets and the reconstruction come from the occupancy map's fruit voxels.
extends: sim.yaml

occupancy:
  resolution: 0.01

backbone: null

output:
  dir: runs/baseline_octomap_0.01
