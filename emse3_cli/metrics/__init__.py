"""Metrics of estimated trajectories and motions (pure numpy, no files).

- :mod:`.trajectory`: drift, RPE, ATE, the translation direction offset, timestamp association;
- :mod:`.kitti`: the KITTI odometry devkit's segment errors and curves;
- :mod:`.evaluate`: every trajectory figure of one estimate at once;
- :mod:`.motion`: motion errors, NEES and the chi-square quantiles;
- :mod:`.segments`: frames labelled from the estimated motion (the paper's Table I);
- :mod:`.leaderboard`: one row per sequence of a batch and their average.
"""
