# emse3 batch manifest: the sequences of one batch, each with its own calibration, ground truth
# and config overrides. Use: emse3 batch configs/batch_example.yaml --out emse3_batch
# Relative paths are relative to this file (here: the shared clips beside the checkout).
emse3_batch: 1                 # schema version (optional; 1 is the only one)

defaults:                      # optional, for every sequence; each key optional
  config: run.yaml             # run config YAML (keys of configs/run.yaml)
  fast: false                  # true: tracked corners (KLT), as emse3 run --fast
  selector: em-refine          # em-refine | em | ransac | ransac-refine | pnp
  overrides: {}                # run config keys over the config (nested: matcher: {...})

sequences:                     # required, at least one; rows of the leaderboard in this order
  - path: ../../shared/data/kitti_odometry/sequences/06   # required: a folder emse3 run reads
    name: kitti_06             # optional: the sub-folder DIR/<name>/ (default: the folder name)
    # gt: ../../shared/data/kitti_odometry/poses/06.txt   # optional: found here anyway
  - path: ../../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0001_sync
    name: kitti_raw_0001       # no ground truth: the table leaves its error columns empty
  - path: ../../shared/data/euroc/V1_01_easy_first95
    name: euroc_v1_01
    calib: calib_euroc.yaml    # optional: an emse3 calibration YAML replacing the dataset's
                               # (this one is EuRoC's own, rectified by emse3 from sensor.yaml)
    overrides:                 # optional: merged over defaults.overrides
      seed: 1
