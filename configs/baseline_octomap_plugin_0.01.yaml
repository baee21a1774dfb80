# yaml-language-server: $schema=../octosplat.schema.json
# The paper's baseline on OctoMap itself: a semantic OctoMap at 0.01 m (pyoctomap's C++ OcTree for
# occupancy, the class log-odds beside it) and no Gaussian Splatting; fruit targets and the
# reconstruction come from the fruit voxels. The sensor model is the semantic one of
# baseline_octomap_0.01.yaml (psi 1.0, phi -0.1, class clamps 1e-4 / 0.9999) carried over to
# OctoMap's binary tree: hit = a first labelled hit's occupancy gain, miss = phi, clamps = the class
# clamps plus log 3 (OctoMapConfig.matched_to). baseline_octomap_0.01.yaml maps the same at 0.01 m
# on our semantic_voxels kernel, several times faster than OctoMap.
extends: sim.yaml

occupancy:
  type: octomap
  resolution: 0.01
  prob_hit: 0.601485484881319
  prob_miss: 0.47502081252106
  clamp_min: 0.00029994001199760083
  clamp_max: 0.9999666644442963

backbone: null

output:
  dir: runs/baseline_octomap_plugin_0.01
