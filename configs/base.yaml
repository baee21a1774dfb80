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
  lr:
    semantics: 0.02          # the paper authors' rate (SGS-SLAM: 2.5e-3). With robust mapping's
  # evidence-scaled semantic steps (robust_mapping.evidence_steps, on by default: plain Adam
  # normalises the paper's conf^2 weighting away, so one wrong low-confidence label made false
  # fruit), calibrated on row 1 on one fixed trajectory (docs/robustness.md): seg/none F1 0.614 ->
  # 0.666 (precision 0.761 -> 0.978), none/none 0.823 -> 0.816, Gaussians 316k -> 222k; plain Adam
  # at 0.02 gave 0.591. Checked on rows 2, 3, 5, 6 (fixed protocol, `octosplat bench --protocol
  # fixed`, paired against plain Adam at 2.5e-3 on the same frames): seg/none F1 +0.062 (95% t
  # interval +0.041 to +0.083, n = 4), precision +0.26 (+0.11 to +0.40). SGS-SLAM's
  # settings: --set backbone.lr.semantics=2.5e-3 and
  # backbone.mixins=[{type: robust_mapping, evidence_steps: false}, background_pruning].
  # background_pruning removes Gaussians whose class probabilities lie closer than
  # threshold 0.3 to background (L2 to the one-hot over sqrt 2, the same on every backbone). The
  # authors' rule, colour distance over sqrt 3 below 0.2 in SGS's semantic-colour space, selects on
  # row 1 the set a probability threshold of 0.19 selects (IoU 0.96); calibrated on row 1 under
  # seg/none on one fixed trajectory (docs/robustness.md): threshold 0.19 / 0.3 / 0.4 / 0.5 gave
  # F1 0.664 / 0.668 / 0.660 / 0.649 with 223k / 182k / 167k / 152k Gaussians (vanilla 378k).
  # Checked on rows 2, 3, 5, 6 (combined noise, paired against the colour rule on the same frames,
  # n = 4): F1 -0.002 (95% t interval -0.004 to -0.000), Gaussians -12.8% (-20.9% to -4.7%).
  # The authors' rule: mixins=[robust_mapping, {type: background_pruning,
  # distance: semantic_color, threshold: 0.2}].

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
