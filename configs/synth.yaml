# emse3 synth: the paper's synthetic experiment (METHOD.md section 6, Fig. 2 and 3).
# Keys are SynthConfig fields (emse3_cli/synth.py); the defaults in code are these values, and
# an omitted key keeps its default. Unknown keys are errors. Units: m, deg, px.
# Use: emse3 synth --config configs/synth.yaml --out DIR  (flags override these values)

camera:               # KITTI odometry sequences 00-02 (rectified, 1241 x 376)
  f: 718.856          # px
  cx: 607.1928        # px
  cy: 185.2157        # px
  baseline: 0.537     # m, right camera at +baseline along x
  width: 1241         # px
  height: 376         # px

volume:               # points at t-1, uniform in this box (left camera frame: x right, y down, z forward)
  x_m: [-20.0, 20.0]
  y_m: [-3.0, 3.0]
  z_m: [5.0, 60.0]
  min_disparity_px: 1.0   # kept only if visible in both images at t-1 and t with this disparity

motion:
  trans_max_m: [0.3, -0.15, 2.0]   # true T_prev_curr translation at the last trial, m
  rot_max_deg: [1.5, 4.0, 1.0]     # true rotation vector at the last trial (pitch, heading, roll), deg
  start_fraction: 0.25             # trial k of K moves by s = s0 + (1 - s0) k / (K - 1): accelerating
  outlier_trans_m: 2.0             # each outlier's own motion: translation uniform in [-a, a]^3 m
  outlier_rot_deg: 5.0             # ... and rotation vector uniform in [-a, a]^3 deg

pnp:                  # the OpenCV solvePnPRansac references (pnp-magsac, pnp-default)
  threshold_px: 2.0   # reprojection threshold, px (4 sigma)
  iterations: 2000
  confidence: 0.999
  refine_lm: true     # Levenberg-Marquardt refine on the inliers

timing:               # --timing: the Fig. 3 pair
  hypotheses: [50, 100, 200, 293, 500, 750, 1000]   # at landmarks_fixed landmarks
  landmarks: [50, 100, 200, 300, 500, 1000, 2000]   # at `hypotheses` hypotheses
  landmarks_fixed: 200
  outlier_ratio: 0.3
  trials: 5           # repetitions per point; the median is plotted
  trial: 25           # the motion of this trial index

pixel_sigma_px: 0.5   # Gaussian noise on x_l, y_l, x_r, y_r (px), also the triangulation's Sigma_l, Sigma_r
bias_correction: false  # stereo.triangulate(bias_correction=...)
ratios: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]   # outlier ratios
trials: 50            # k per ratio
landmarks: 200        # per trial, visible at t-1 and t
hypotheses: 293       # eq. 19 at p = 0.99, eps = 0.5
sample_size: 6        # landmarks per minimal set
seed: 2008
selectors: []         # empty: every registered selector plus oracle, pnp-magsac, pnp-default
workers: 0            # processes; 0: all cores
failure_pct: 10.0     # a trial fails when the translation error exceeds this, %
