# emse3 calibration, rectified form: KITTI odometry sequences 04 to 12 (gray cameras 0 and 1).
# Values from the official calib.txt of these sequences (P0 / P1).
f: 707.0912           # focal length of the rectified pair, px (P0[0,0] = P0[1,1])
cx: 601.8873          # principal point x, px (P0[0,2])
cy: 183.1104          # principal point y, px (P0[1,2])
baseline: 0.5371507   # left-to-right optical centre distance, m: -P1[0,3] / P1[0,0] = 379.8145 / 707.0912
width: 1226           # image width, px
height: 370           # image height, px
rate_hz: 10           # frame rate, Hz (timestamps = frame / rate_hz when there is no times.txt)
