# yaml-language-server: $schema=../octosplat.schema.json
# Shared base of every OctoSplat pipeline: the paper's Table II defaults, stated explicitly.
# Profiles (sim.yaml, lab.yaml, greenhouse.yaml) overlay this file with `extends: base.yaml`.

camera:                      # RGB-D camera on the arm's flange (640x480, as in the paper)
  width: 640
  height: 480
  hfov_deg: 60.0

segmenter:
  type: noisy_oracle         # object-level segmentation noise, P = 0.7 correct
  p_correct: 0.7

occupancy:                   # low-resolution semantic OctoMap for planning
  type: semantic_voxels
  resolution: 0.05           # delta S [m]
  max_range: 1.0             # max depth range for mapping [m]

backbone:                    # semantic Gaussian Splatting for the reconstruction
  type: sgs
  iterations: 60             # K_mapping
  max_range: 1.0
  mixins: [robust_mapping, background_pruning]   # the paper's contribution; [] = vanilla
  # lr.semantics stays SGS-SLAM's 2.5e-3. The authors' 0.02 lets background pruning remove ~70%
  # of the Gaussians (about 2x faster mapping) but, under label noise, costs recall: mean F1
  # -0.09 over rows 1, 2, 3, 5 (3 of 4 worse). Try it with --set backbone.lr.semantics=0.02.

gains:
  exploration: {type: uvc}         # unknown voxel count, frontier and row-prior views
  exploitation: {type: osamcep}    # occlusion- and semantic-aware entropy, fruit views

sampler:
  radius: 0.4                # viewpoint sphere around each fruit cluster [m]
  azimuths: 10               # N_phi
  elevations: 5              # N_theta
  top_k: 20                  # K viewpoints kept for the planning graph
  targets:
    eps: 0.02                # DBSCAN radius [m]
    min_samples: 10

planner:
  type: graph
  n_near: 4                  # neighbours per node in joint space
  k_exec: 4                  # viewpoints executed before replanning
  utility: sum               # the paper's rule. union (no double-counted overlap) gave mean F1
                             # +0.055 in 7 paired runs (5 better, 2 worse): suggestive, not conclusive

mission:
  viewpoints_per_waypoint: 12
  seed: 0

eval:
  threshold: 0.01            # precision/recall distance [m]
  phenotyping:               # DBSCAN as the paper (eps 0.02 m, min_samples 10); the fragment rule
    min_volume_fraction: 0.2 # calibrated on row 1 under combined noise, as the paper calibrates
  novel_views: 8
