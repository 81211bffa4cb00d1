# emse3 calibration, rectified form: KITTI odometry sequences 00, 01, 02 (gray cameras 0 and 1).
# Values from the official calib.txt of these sequences (P0 / P1). Use with
#   emse3 run <sequences/XX> --calib configs/calib_kitti_00-02.yaml
# only when the sequence folder lacks its own calib.txt; the three KITTI groups differ.
f: 718.856            # focal length of the rectified pair, px (P0[0,0] = P0[1,1])
cx: 607.1928          # principal point x, px (P0[0,2])
cy: 185.2157          # principal point y, px (P0[1,2])
baseline: 0.5371657   # left-to-right optical centre distance, m: -P1[0,3] / P1[0,0] = 386.1448 / 718.856
width: 1241           # image width, px
height: 376           # image height, px
rate_hz: 10           # frame rate, Hz (timestamps = frame / rate_hz when there is no times.txt)
