# emse3 run: default configuration (RunConfig, emse3_cli/run_config.py). The defaults in code are
# these values; an omitted key keeps its default; unknown keys are errors.
# Units: m, rad, px, s. Use: emse3 run SEQUENCE --config configs/run.yaml
# Per-frame quantities refer to one frame-to-frame step of the sequence.

selector: em-refine          # motion selector: em-refine | em | ransac | ransac-refine | pnp
fallback_selector: pnp       # tried on the same landmarks when the selector fails its checks
                             # (null: bridge at once)
hypotheses: 293              # 1, 6-point HEIV hypotheses per frame (eq. 19: p = 0.99, eps = 0.5)
adaptive_hypotheses: true    # em-refine / ransac-refine: fit clean_hypotheses / w^6 hypotheses
                             # (w: the last frame's inlier share), between min_hypotheses and hypotheses
clean_hypotheses: 32         # 1, outlier-free hypotheses expected among them
min_hypotheses: 64           # 1, the adaptive count's floor
hypothesis_k: 6              # 1, landmarks per minimal set
seed: 0                      # 1, seed of the numpy Generator (and of OpenCV's RNG for pnp)
bias_correction: false       # subtract the second-order triangulation bias (stereo.py)
disparity_offset_px: 0.0     # px, added to every measured disparity before triangulation;
                             # with estimate_disparity_offset: the start value and prior centre
estimate_disparity_offset: true  # self-calibrate the offset online from the image-space chi2
                             # of the inlier quads (offset.OffsetEstimator); no ground truth used
disparity_offset_step_px: 0.2      # px, margin: only landmarks whose disparity at (offset - this)
                             # clears the bounds below inform the offset
disparity_offset_prior_sigma_px: 0.5  # px, sigma of the Gaussian prior on the offset
disparity_offset_max_px: 5.0       # px, sanity bound of the estimate (+- this; not a clamp in use)
disparity_offset_min_disparity_px: 0.0  # px, only landmarks with a larger disparity inform it
disparity_offset_max_depth_baselines: null  # baselines, only landmarks nearer than this many
                             # baselines (disparity > f / this) inform the offset; null: all
disparity_offset_max_chi2_dof: 1.0  # 1, frames whose inlier refit cost per degree of freedom
                             # is larger (noise model violated) do not inform it
disparity_offset_lookahead_frames: 0  # frames: a first pass over frames 0 .. this-1 estimates
                             # the offset before chaining; they are chained with it (0: online;
                             # 20 meets 0.1 px by frame 20 on rendered clips, off: docs/choices.md)
disparity_offset_segment_frames: 0  # frames per segment of the offset sigma's between-segment
                             # variance (what one constant cannot know; 10 on real rigs);
                             # 0: statistical sigma only
disparity_sigma_px: 0.5      # px, sigma of a systematic disparity error beyond the per-feature
                             # noise (calibration, rectification), added to eq. 16 as x_r variance:
                             # a far point's covariance grows along its ray by z^2 sigma / (f b), so
                             # it informs rotation by its bearing (offset.add_disparity_variance)
disparity_sigma_from_offset: true  # also add the self-calibrated offset's own variance to that term
max_depth_m: null            # m, drop landmarks farther than this at t-1 or t; null keeps all
max_depth_baselines: null    # baselines, drop landmarks farther than this many baselines (e.g. 40:
                             # ORB-SLAM2's close-point rule, 21.5 m on KITTI); null keeps all: the
                             # systematic term above makes a far point bearing (rotation) evidence
process_noise_trans_m: 0.3   # m, sigma of the process noise Sigma_Delta per axis, per frame
process_noise_rot_rad: 0.02  # rad, sigma of Sigma_Delta per rotation-vector axis, per frame
prior_trans_floor_m: 0.01    # m, sigma floor added to the prior's translation, per axis
prior_rot_floor_rad: 0.001   # rad, sigma floor added to the prior's rotation, per axis
min_landmarks: 12            # 1, fewer landmarks than this: the frame is bridged
min_inliers: 12              # 1, fewer inlier landmarks in the estimate: bridged
max_trans_m: 5.0             # m, longer frame-to-frame translations are rejected (bridged)
max_rot_rad: 0.5             # rad, larger frame-to-frame rotations are rejected (bridged)
bridge_cov_inflation: 10.0   # 1, a bridged motion's covariance = this x (last estimated
                             # motion's covariance + Sigma_Delta), then floored
bridge_min_sigma_trans_m: 0.5   # m, sigma floor of a bridged motion's translation, per axis
bridge_min_sigma_rot_rad: 0.05  # rad, sigma floor of a bridged motion's rotation, per axis
prefetch: true               # load + extract frame k+1 in a thread while frame k is estimated
predict_tracks: true         # klt: start each temporal track where the previous motion
                             # (constant velocity) puts the point, on klt_predicted_levels
max_bridged_share: 0.5       # 1, more bridged frames than this share (frame 0 aside): a loud
                             # warning and exit code 1 (emse3 run/compare --allow-bridged accept it)

matcher:                     # MatcherConfig, emse3_cli/matcher.py (METHOD.md section 1)
  detector: sift             # sift | orb (fast mode)
  n_features: 2000           # 1, features kept per image
  ratio: 0.8                 # 1, Lowe ratio test (both directions)
  max_descriptor_distance: null  # descriptor units (SIFT L2 / ORB Hamming bits); null = detector default
  epipolar_band_px: 2.0      # px, max |y_l - y_r| of a stereo match
  epipolar_mad_k: null       # 1, drop quads whose y_l - y_r is > k robust sigmas off the frame's median (3.5: opt-in, README); null = band only
  epipolar_floor_px: 0.25    # px, the gate never cuts closer than this
  min_disparity_px: 0.5      # px, smallest accepted disparity
  max_disparity_px: 300.0    # px, largest accepted disparity
  subpixel: true             # ZNCC + parabola + Gauss-Newton refinement of x_r
  subpixel_patch_radius_px: 4  # px, correlation patch (2h+1)^2
  subpixel_search_px: 2      # px, integer shifts searched
  subpixel_iterations: 3     # 1, Gauss-Newton steps
  subpixel_min_zncc: 0.5     # 1, minimum ZNCC of a stereo match
  feature_sigma_px: 0.3      # px, sigma of a median feature (eq. 18 normalisation)
  grammian_radius_px: 3      # px, Grammian window (2r+1)^2
  grammian_min_eig_ratio: 0.05  # 1, eigenvalue floor of G relative to the median strength
  max_temporal_motion_px: 300.0  # px, max image displacement of a temporal match; null = no gate
  sift_contrast_threshold: 0.04  # 1, OpenCV SIFT contrastThreshold
  sift_detect_scale: 1.0     # 1, sift: image resized by this before OpenCV's SIFT (which doubles
                             # it): 1 = OpenCV's own, 0.5 = no octave finer than the image
  orb_subpixel_radius_px: 2  # px, cornerSubPix half-window refining ORB keypoints (0: off)
  orb_fast_threshold: 20     # intensity levels, OpenCV ORB fastThreshold
  parallel_detect: true      # detect left and right in two threads
  stereo_search: descriptors  # sift/orb: right point by "descriptors" (detected on both
                             # images, mutual best) or "lk" (SIFT on the left only, LK along
                             # the row + ZNCC: 1.3x faster, KITTI 06 as accurate, EuRoC and
                             # the demo loop less; issue 11)
  stereo_gain_match: true    # left -> right LK (klt, "lk") tracks into the right image scaled
                             # to the left's mean and std (cameras with their own exposure)
  min_image_size_px: 16      # px, smaller images yield no features

window:                      # the sliding-window stereo bundle adjustment (pipeline/window.py,
                             # GTSAM; --window K sets frames; off by default, not resumable)
  frames: 0                  # 1, K frames refined jointly with their landmark tracks (0: off)
  motion_sigma_scale: 10.0   # 1, EM-SE(3)'s motion sigma x this in each between factor
  huber_k: 1.345             # 1, whitened stereo residual where Huber turns linear (null: off)
  landmark_prior_depths: 1.0 # 1, sigma of each landmark's weak prior, in its depths (a gauge)
  max_iterations: 3          # 1, solver iterations (iSAM2 updates) per frame
  solver: incremental        # incremental (IncrementalFixedLagSmoother) | batch (Batch..., LM)
  track_tol_px: 0.75         # px, a left point continues the track nearest within this

pnp:                         # the pnp selector (OpenCV solvePnPRansac on the same quads)
  method: magsac             # magsac (cv2.USAC_MAGSAC) | default (RANSAC + EPnP)
  threshold_px: 2.0          # px, reprojection threshold
  iterations: 2000           # 1, robust iterations at most
  confidence: 0.999          # 1, RANSAC confidence
  sigma_px: 0.5              # px, image noise for its covariance

# select: the selectors' own parameters (SelectConfig, emse3_cli/select/config.py: em, ransac,
# refine). They are owned by the selector code and keep its defaults unless given here, e.g.
#   select: {refine: {gate_chi2: 11.345}}
# or, to end em-refine / ransac-refine with HEIV at the fused points instead of the image-space
# bundle adjustment (select/bundle.py): select: {refine: {bundle_adjust: false}}
# config_resolved.yaml of every run lists all of them with their values.
