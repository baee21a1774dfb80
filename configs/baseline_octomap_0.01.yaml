# yaml-language-server: $schema=../octosplat.schema.json
# The paper's baseline: semantic occupancy alone at 0.01 m (no Gaussian Splatting); fruit
# targets and the reconstruction come from the occupancy map's fruit voxels. Mapped on our
# semantic_voxels kernel (a semantic OctoMap's sensor model, several times faster than OctoMap);
# baseline_octomap_plugin_0.01.yaml runs the same loop on OctoMap itself, as the paper does.
extends: sim.yaml

occupancy:
  resolution: 0.01

backbone: null

output:
  dir: runs/baseline_octomap_0.01
